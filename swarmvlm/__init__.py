"""SwarmVLM: a drone leads ground robots through a cluttered warehouse (APF planning,
impedance links, VLM-RAG perception).

The Python API, for notebooks and scripts::

    import swarmvlm

    summary = swarmvlm.run_scenario("case2", seed=7, params="I")
    print(summary.success, summary.clean_success, round(summary.max_deviation_m, 3))

    scenario = swarmvlm.load_scenario("case6", seed=3)  # a random layout of family VI

``run_scenario`` returns a typed :class:`RunSummary`. The names load on first use, so
``import swarmvlm`` (and the command line's ``--help``) stays light: no PyBullet until a run.
"""

from __future__ import annotations

from importlib import metadata
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from shared.summary import RunSummary
    from sim.scenarios import Scenario, generate, load_scenario
    from swarmvlm.api import run_scenario


def _version() -> str:
    try:
        return metadata.version("swarmvlm")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


__version__ = _version()

_LAZY = {
    "run_scenario": ("swarmvlm.api", "run_scenario"),
    "load_scenario": ("sim.scenarios", "load_scenario"),
    "generate": ("sim.scenarios", "generate"),
    "Scenario": ("sim.scenarios", "Scenario"),
    "RunSummary": ("shared.summary", "RunSummary"),
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'swarmvlm' has no attribute {name!r}")
    import importlib

    module, attr = _LAZY[name]
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = ["RunSummary", "Scenario", "__version__", "generate", "load_scenario", "run_scenario"]
