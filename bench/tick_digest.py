"""A digest of every drone and robot tick of four in-process runs, to show that a change to
the agents' code left their behaviour bit for bit the same.

    cd <checkout> && <venv>/bin/python <this checkout>/bench/tick_digest.py

The code under test is the checkout the command is run from (its directory goes first on
``sys.path``), so one copy of this script compares two checkouts: run it in each and compare
the digests. It runs ``case4``, ``case2``, ``case6 --seed 3`` and ``case3 --seed 5`` through
``sim.runner`` and hashes the ``repr`` of every ``DroneAgent.tick`` and ``RobotAgent.tick``
result (numpy prints every float to its last digit) and of each run's summary as a plain dict
with sorted keys (its wall-clock fields left out), so a typed summary and a dict with the same
values hash the same.
"""

from __future__ import annotations

import hashlib
import os
import sys
from typing import Any

sys.path.insert(0, os.getcwd())

from agents.drone.agent import DroneAgent  # noqa: E402
from agents.robot.agent import RobotAgent  # noqa: E402
from sim.runner import run_scenario  # noqa: E402

try:  # scenario loading sits beside the generator; older checkouts kept it in sim.scenario
    from sim.scenarios import load_scenario  # noqa: E402
except ImportError:
    from sim.scenario import load_scenario  # type: ignore[no-redef]  # noqa: E402

RUNS = [("case4", None), ("case2", None), ("case6", 3), ("case3", 5)]
WALL_CLOCK = {"wall_time_s", "realtime_factor"}


def plain(summary: Any) -> dict[str, Any]:
    """A run's summary as a plain dict: a typed model's own dump, or the dict itself."""
    if hasattr(summary, "as_dict"):
        return dict(summary.as_dict())
    if hasattr(summary, "model_dump"):
        return dict(summary.model_dump())
    return dict(summary)


def main() -> None:
    digest = hashlib.sha256()
    ticks = 0

    def hashed(cls: Any) -> None:
        orig = cls.tick

        def tick(self: Any, *a: Any, **k: Any) -> Any:
            nonlocal ticks
            out = orig(self, *a, **k)
            digest.update(repr(out).encode())
            ticks += 1
            return out

        cls.tick = tick

    hashed(DroneAgent)
    hashed(RobotAgent)
    for name, seed in RUNS:
        summary = plain(run_scenario(load_scenario(name, seed=seed)))
        kept = {k: v for k, v in sorted(summary.items()) if k not in WALL_CLOCK}
        digest.update(repr(kept).encode())
        print(f"{name} seed {seed}: success {summary['success']}, {ticks} ticks so far")
    agent_file = sys.modules[RobotAgent.__module__].__file__ or "?"
    print(f"code: {os.path.dirname(os.path.dirname(os.path.dirname(agent_file)))}")
    print(f"digest of {ticks} agent ticks and {len(RUNS)} summaries: {digest.hexdigest()}")


if __name__ == "__main__":
    main()
