"""The paper's four runs replicated, beside the paper's figures, and the runner's speed.

    .venv/bin/python bench/replicas.py [--repeats 3]

For each replica (case1..case4, oracle parameters, headless, no camera frames) it
prints the drone and robot path lengths, the robot's largest deviation from the
drone's path, clearances and the outcome next to SwarmVLM's Tables II and III, and
the real-time factor (simulated over wall-clock seconds; median of ``--repeats``).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.runner import run_scenario  # noqa: E402
from sim.scenarios import load_scenario  # noqa: E402

# SwarmVLM Table II (deviation) and Table III (drone / robot trajectory length)
PAPER = {
    "case1": (0.45, 4.272, 5.593),
    "case2": (0.45, 4.492, 5.822),
    "case3": (0.45, 4.684, 5.634),
    "case4": (0.43, 4.672, 5.710),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenarios", default="case1,case2,case3,case4,case5,case6")
    args = ap.parse_args()
    print(
        f"machine: {platform.platform()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    )
    print(
        "| scenario | clean | drone m (paper) | robot m (paper) | robot/drone | max dev m "
        "(paper) | min clearance m | realtime x (median, min) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    factors: list[float] = []
    for name in args.scenarios.split(","):
        sc = load_scenario(name)
        runs = [run_scenario(sc) for _ in range(args.repeats)]
        s = runs[0]
        rtf = [r["realtime_factor"] for r in runs]
        factors += rtf
        dev_p, drone_p, robot_p = PAPER.get(name, (None, None, None))

        def par(x: object) -> str:
            return f" ({x})" if x is not None else ""

        print(
            f"| {name} | {s['clean_success']} | {s['drone_path_m']:.3f}{par(drone_p)} | "
            f"{s['robot_path_m']:.3f}{par(robot_p)} | "
            f"{s['robot_path_m'] / s['drone_path_m']:.3f} | "
            f"{s['max_deviation_m']:.3f}{par(dev_p)} | {s['min_clearance_m']:.3f} | "
            f"{statistics.median(rtf):.1f}, {min(rtf):.1f} |"
        )
    print(
        f"realtime factor over all runs: median {statistics.median(factors):.1f}x, "
        f"min {min(factors):.1f}x"
    )


if __name__ == "__main__":
    main()
