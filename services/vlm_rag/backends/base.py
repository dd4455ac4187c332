"""The one interface every scene backend implements, and the types the backends share.

    backend = make_backend("detector", calibration, options)   # backends/registry.py
    backend.load()                              # heavy: weights, model, client
    scene = backend.describe([frame_rgb])       # frames (H, W, 3) uint8, oldest first

A backend turns one or more top-down frames of the same view, in time order, into a
:class:`~services.vlm_rag.scene.Scene`. With one frame, ``moving`` is None (motion unknown);
with two or more, each obstacle says whether it moved. Backends never embed or retrieve: the
service renders the scene with :func:`~services.vlm_rag.scene.describe` and searches the index.

This module imports no backend: the table of backends by name, and the functions that build
them, are in :mod:`services.vlm_rag.backends.registry`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from services.vlm_rag.scene import Scene
from shared.camera_model import CameraCalibration

FrameU8 = NDArray[np.uint8]


class BackendError(RuntimeError):
    """A backend could not describe the frames (a model failed, a server did not answer)."""


@runtime_checkable
class PerceptionBackend(Protocol):
    """Frames in, a scene out."""

    # the name the service reports in its answers and metrics ("detector", "vlm", "openai")
    name: str

    def load(self) -> None:
        """Load what the backend needs (weights, a model, a client); called once, at start-up."""

    def describe(self, frames: Sequence[FrameU8]) -> Scene:
        """The scene in ``frames`` ((H, W, 3) uint8 RGB each, oldest first, at least one)."""
        ...

    def close(self) -> None:
        """Release what ``load`` took."""


# builds a backend from the camera calibration and its options (backend-specific settings)
BackendFactory = Callable[[CameraCalibration, dict[str, object]], PerceptionBackend]


def check_frames(frames: Sequence[FrameU8]) -> None:
    """ValueError unless ``frames`` is a non-empty list of same-sized (H, W, 3) uint8 images."""
    if not frames:
        raise ValueError("at least one frame is needed")
    shape = frames[0].shape
    for i, f in enumerate(frames):
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"frame {i}: expected (H, W, 3) uint8 RGB, got {f.dtype} {f.shape}")
        if f.shape != shape:
            raise ValueError(f"frame {i} is {f.shape}, frame 0 is {shape}: frames must match")
