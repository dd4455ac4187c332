"""The perception backends by name, and the functions that build them.

    backend_names()                                   # ['detector', 'openai', 'vlm']
    backend = make_backend("detector", calibration, {"threads": 1})
    register_backend("mine", build_mine)              # a BackendFactory of your own

The built-in backends are registered when this module is imported, each by a factory that
imports its module only when a backend of that name is built: naming the backends, or building
the detector, never imports transformers, and the backend modules import torch themselves, in
``load``. Each backend module imports :mod:`services.vlm_rag.backends.base` (the interface)
and nothing here, so the import graph has no cycle.
"""

from __future__ import annotations

from services.vlm_rag.backends.base import BackendFactory, PerceptionBackend
from shared.camera_model import CameraCalibration

_FACTORIES: dict[str, BackendFactory] = {}


def register_backend(name: str, factory: BackendFactory) -> None:
    """Make ``name`` buildable by :func:`make_backend` (a later registration replaces it)."""
    _FACTORIES[name] = factory


def backend_names() -> list[str]:
    """The names :func:`make_backend` accepts, sorted."""
    return sorted(_FACTORIES)


def make_backend(
    name: str, calibration: CameraCalibration, options: dict[str, object] | None = None
) -> PerceptionBackend:
    """The backend called ``name``, built from the camera calibration and its options
    (backend-specific settings such as a model directory or a server URL)."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown perception backend {name!r}; choose one of {', '.join(backend_names())}"
        ) from None
    return factory(calibration, dict(options or {}))


# ------------------------------------------------------------------ the built-in backends
def _detector(calibration: CameraCalibration, options: dict[str, object]) -> PerceptionBackend:
    from services.vlm_rag.backends import detector

    return detector.build(calibration, options)


def _vlm(calibration: CameraCalibration, options: dict[str, object]) -> PerceptionBackend:
    from services.vlm_rag.backends import vlm

    return vlm.build(calibration, options)


def _openai(calibration: CameraCalibration, options: dict[str, object]) -> PerceptionBackend:
    from services.vlm_rag.backends import openai_compat

    return openai_compat.build(calibration, options)


register_backend("detector", _detector)
register_backend("vlm", _vlm)
register_backend("openai", _openai)
