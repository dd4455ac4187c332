"""Throughput of ``swarmvlm eval``: trials per minute with 2 workers against 1, in one run.

    .venv/bin/python bench/eval_throughput.py [--trials 40] [--scenario case4] [--params oracle]

The same trials (seeds 0..N-1 of one family) go through ``evaluation.trials.run_trials`` with one
worker (in this process) and then with two spawned workers; the wall time of each includes
the workers' start-up, as a user of ``eval`` waits for it. The rows must be identical (a
trial is deterministic), which the script checks.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.trials import run_trials, specs_for  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--scenario", default="case4")
    ap.add_argument("--params", default="oracle")
    args = ap.parse_args()
    specs = specs_for(args.scenario, args.trials, args.params)
    walls: dict[int, float] = {}
    rows: dict[int, list[dict[str, object]]] = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        rows[workers] = run_trials(specs, workers=workers)
        walls[workers] = time.perf_counter() - t0

    def strip(rs: list[dict[str, object]]) -> list[dict[str, object]]:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rs]

    same = strip(rows[1]) == strip(rows[2])
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print("| workers | trials | wall s | trials / min |")
    print("|---|---|---|---|")
    for w in (1, 2):
        print(f"| {w} | {args.trials} | {walls[w]:.1f} | {60 * args.trials / walls[w]:.1f} |")
    print(f"speed-up 2 vs 1 workers: {walls[1] / walls[2]:.2f}x; identical rows: {same}")


if __name__ == "__main__":
    main()
