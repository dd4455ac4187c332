"""Lockstep speed of the whole stack against the in-process runner, in one run.

    .venv/bin/python bench/stack_speed.py [--repeats 3] [--scenario case4] [--rt-priority N]

``swarmvlm up`` (router, world, camera at 1 frame per second of sim time, drone and
robot agents, all separate processes over Zenoh on loopback) in lockstep, beside
``swarmvlm sim`` (one process, no camera) on the same scenario. The real-time factor is
simulated time over the world loop's wall time; the stack's start-up (process launch,
imports, connecting) is reported apart. ``--rt-priority N``: the stack as
``swarmvlm up --rt-priority N`` runs it (router, world and agents under ``SCHED_FIFO`` at
``N``, the camera at ``N - 1``).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.runtime import check_rt_priority  # noqa: E402
from sim.nodes.launcher import StackSpec, role_priority, run_stack  # noqa: E402
from sim.runner import run_scenario  # noqa: E402
from sim.scenarios import load_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenario", default="case4")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N")
    args = ap.parse_args()
    try:
        check_rt_priority(args.rt_priority)  # refuse before the first run, as swarmvlm up does
    except (ValueError, PermissionError) as exc:
        ap.error(str(exc))
    family = load_scenario(args.scenario).family
    rows: dict[str, list[float]] = {"sim": [], "up (no camera)": [], "up (camera 1 Hz)": []}
    same = {"up (no camera)": 0, "up (camera 1 Hz)": 0}
    startup: list[float] = []
    for _ in range(args.repeats):
        s = run_scenario(load_scenario(args.scenario))
        rows["sim"].append(s["realtime_factor"])
        for label, cam in (("up (no camera)", 0), ("up (camera 1 Hz)", 1)):
            spec = StackSpec(
                scenario=args.scenario, params=family, camera_hz=cam, rt_priority=args.rt_priority
            )
            u = run_stack(spec)
            assert u is not None
            rows[label].append(u["realtime_factor"])
            startup.append(u["stack_wall_time_s"] - u["wall_time_s"])
            same[label] += (
                u["drone_path_m"] == s["drone_path_m"] and u["robot_path_m"] == s["robot_path_m"]
            )
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    if args.rt_priority:
        print(
            f"the stack's router, world and agents under SCHED_FIFO {args.rt_priority}, "
            f"the camera at {role_priority('camera', args.rt_priority)}"
        )
    print(f"| {args.scenario}, lockstep | realtime factor (median) | min | max |")
    print("|---|---|---|---|")
    for label, xs in rows.items():
        print(f"| {label} | {statistics.median(xs):.1f} | {min(xs):.1f} | {max(xs):.1f} |")
    print(
        f"stack start-up and shutdown (median): {statistics.median(startup):.1f} s; "
        "stack paths identical to sim's: "
        + ", ".join(f"{label} {n} of {args.repeats}" for label, n in same.items())
    )


if __name__ == "__main__":
    main()
