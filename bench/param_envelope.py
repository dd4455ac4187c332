"""Whether the parameter envelope (``shared.params.ENVELOPE``) is what the robot can track:
parameter sets at its corners against sets just outside it, each flown on the same layouts.

    .venv/bin/python bench/param_envelope.py [--seeds 5] [--workers 2]

Every set flies the six named layouts and ``--seeds`` seeded layouts of families III and VI
from the design range (seeds 0..N-1), headless, with the set pinned. Per set it prints whether
the envelope admits it, its natural frequency and damping ratio, and over its runs the success
and clean-success counts, the safety layer's interventions and the largest deviation. Sets
outside the envelope cannot be built as ``ImpedanceParams`` (that is the point), so this script
builds them past the check, for measurement only.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.params import ENVELOPE, ImpedanceParams  # noqa: E402

# name -> (m, k, d, f_coeff): the envelope's corners, then sets just past one of its limits
SETS: dict[str, tuple[float, float, float, float]] = {
    "Table I row III": (1.2, 3.5, 3.0, 0.45),
    "fast, light damping (w 5, zeta 0.3)": (0.4, 10.0, 1.2, 0.05),
    "slow, heavy damping (w 0.55, zeta 2)": (1.5, 0.45, 3.28, 0.45),
    "widest swing (w 2.2, zeta 1, f 1.0)": (1.0, 4.84, 4.4, 1.0),
    "ringing, wide (w 3, zeta 0.3, f 0.42)": (1.0, 9.0, 1.8, 0.42),
    "outside: zeta 0.1": (1.0, 5.0, 0.45, 0.45),
    "outside: w 10, zeta 0.3": (0.1, 10.0, 0.6, 0.05),
    "outside: zeta 4 (w 0.55)": (1.5, 0.45, 6.57, 0.45),
    "outside: w 20": (0.05, 20.0, 1.26, 0.45),
    "outside: swing (f 1.5 at row I)": (1.0, 5.0, 2.5, 1.5),
    "outside: trail (k 0.2)": (1.0, 0.2, 1.0, 0.45),
}


def unchecked(m: float, k: float, d: float, f_coeff: float) -> ImpedanceParams:
    """An ``ImpedanceParams`` built without its checks (measurement only)."""
    p = object.__new__(ImpedanceParams)
    for name, value in (("m", m), ("k", k), ("d", d), ("f_coeff", f_coeff)):
        object.__setattr__(p, name, value)
    return p


def _one(job: tuple[str, str, int | None]) -> dict[str, object]:
    from shared.params import ActiveParams
    from sim.runner import Runner
    from sim.scenarios import load_scenario

    label, scenario, seed = job
    params = unchecked(*SETS[label])
    summary = Runner(load_scenario(scenario, seed), ActiveParams("set", params, "tuned", 1)).run()
    return {
        "label": label,
        "success": summary.success,
        "clean": summary.clean_success,
        "interventions": summary.safety_interventions,
        "deviation": summary.max_deviation_m,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    layouts: list[tuple[str, int | None]] = [(f"case{i}", None) for i in range(1, 7)]
    layouts += [(fam, s) for fam in ("case3", "case6") for s in range(args.seeds)]
    jobs = [(label, sc, seed) for label in SETS for sc, seed in layouts]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(_one, jobs)
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print(f"{len(layouts)} layouts per set, {time.perf_counter() - t0:.0f} s")
    print("| set | in envelope | w_n rad/s | zeta | success | clean | interventions | max dev m |")
    print("|---|---|---|---|---|---|---|---|")
    for label, (m, k, d, f) in SETS.items():
        mine = [r for r in rows if r["label"] == label]
        why = ENVELOPE.violation(m, k, d, f)
        print(
            f"| {label} | {'yes' if why is None else 'no'} | {math.sqrt(k / m):.2f} | "
            f"{d / (2 * math.sqrt(k * m)):.2f} | {sum(bool(r['success']) for r in mine)}/"
            f"{len(mine)} | {sum(bool(r['clean']) for r in mine)}/{len(mine)} | "
            f"{sum(int(str(r['interventions'])) for r in mine)} | "
            f"{max(float(str(r['deviation'])) for r in mine):.2f} |"
        )


if __name__ == "__main__":
    main()
