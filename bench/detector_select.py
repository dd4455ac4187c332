"""How the detector's defaults were chosen: exact-count accuracy on the held-out seeds 0-149 for
each test-time augmentation and score threshold, and the network's own time per frame.

    .venv/bin/python bench/detector_select.py [--thresholds 0.25,0.3,0.4,0.5]

The held-out frames are the 600 that ``swarmvlm train-detector --eval-frames 600`` scores
(layout seeds 0-149, cached under ``~/.cache/swarmvlm/detector``; rendered on first use). The
evaluation seeds of ``swarmvlm perception-eval`` (30000 and up in the model card) play no part.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    import torch

    from evaluation.detector.data import DataConfig, build_dataset
    from evaluation.detector.train import evaluate_dataset
    from services.vlm_rag.backends.detector import DEFAULT_WEIGHTS
    from services.vlm_rag.detector.model import TTA_MODES, load_net, predict

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thresholds", default="0.25,0.3,0.4,0.5")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ds = build_dataset(DataConfig(frames=600, seed_start=0), workers=2)
    net, _ = load_net(DEFAULT_WEIGHTS)
    net.eval()
    print(f"machine: {platform.platform()}, torch {torch.__version__}, {args.threads} threads")
    print(f"{len(ds)} held-out frames (seeds 0-149)")
    print()
    print("| tta | threshold | exact counts, good | exact counts, poor |")
    print("|---|---|---|---|")
    for tta in TTA_MODES:
        for thr in (float(t) for t in args.thresholds.split(",")):
            st = evaluate_dataset(net, ds, score_threshold=thr, tta=tta)
            print(
                f"| {tta} | {thr:.2f} | {st['good']['count_accuracy']:.3f} | "
                f"{st['poor']['count_accuracy']:.3f} |"
            )
    print()
    torch.set_num_threads(1)
    x = torch.rand(1, 3, 240, 320)
    print("| tta | network time per frame, 1 thread, p50 of 30 [ms] |")
    print("|---|---|")
    with torch.inference_mode():
        for tta in TTA_MODES:
            for _ in range(5):
                predict(net, x, tta)
            times = []
            for _ in range(30):
                t0 = time.perf_counter()
                predict(net, x, tta)
                times.append(time.perf_counter() - t0)
            print(f"| {tta} | {sorted(times)[15] * 1e3:.1f} |")


if __name__ == "__main__":
    main()
