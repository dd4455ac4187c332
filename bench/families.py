"""Success and clean-success rates over seeded layouts of every family.

    .venv/bin/python bench/families.py --seeds 100 --first-seed 20000 --workers 2 \
        --out runs/bench_families.json

Each seed of each family is one headless run with the family's oracle parameters;
rates are printed with 95% Wilson intervals, failures listed with their reason.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.stats import wilson_interval  # noqa: E402
from sim.scenarios import SCENARIO_NAMES  # noqa: E402


def _one(job: tuple[str, int]) -> dict[str, object]:
    from sim.runner import run_scenario
    from sim.scenarios.generate import generate

    name, seed = job
    summary = run_scenario(generate(name, seed))
    return {
        k: summary[k]
        for k in (
            "scenario",
            "seed",
            "success",
            "clean_success",
            "reason",
            "collisions",
            "safety_interventions",
            "min_clearance_m",
            "max_deviation_m",
            "drone_path_m",
            "robot_path_m",
            "sim_time_s",
            "wall_time_s",
        )
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=20_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--families", default=",".join(SCENARIO_NAMES))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    names = args.families.split(",")
    jobs = [(n, s) for n in names for s in range(args.first_seed, args.first_seed + args.seeds)]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(_one, jobs, chunksize=4)
    wall = time.perf_counter() - t0
    report: dict[str, object] = {
        "seeds": args.seeds,
        "first_seed": args.first_seed,
        "workers": args.workers,
        "wall_s": round(wall, 1),
        "machine": platform.platform(),
        "families": {},
    }
    print(f"{'family':8s} {'success':>22s} {'clean success':>22s}  failures")
    for n in names:
        fam = [r for r in rows if r["scenario"] == n]
        ok = sum(bool(r["success"]) for r in fam)
        clean = sum(bool(r["clean_success"]) for r in fam)
        lo, hi = wilson_interval(ok, len(fam))
        clo, chi = wilson_interval(clean, len(fam))
        fails = [
            (r["seed"], r["reason"], r["collisions"], r["safety_interventions"])
            for r in fam
            if not r["clean_success"]
        ]
        report["families"][n] = {
            "trials": len(fam),
            "success": ok,
            "clean_success": clean,  # type: ignore[index]
            "success_ci95": [round(lo, 3), round(hi, 3)],
            "clean_ci95": [round(clo, 3), round(chi, 3)],
            "not_clean": fails,
        }
        print(
            f"{n:8s} {ok:3d}/{len(fam)} [{lo:.3f}, {hi:.3f}]   {clean:3d}/{len(fam)} "
            f"[{clo:.3f}, {chi:.3f}]  {fails}"
        )
    print(f"wall {wall:.0f} s with {args.workers} workers")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"report": report, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
