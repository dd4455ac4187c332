"""The labels of the out-of-distribution set: ``labels.json`` and its sha256 digest.

    python -m evaluation.ood.labels [--seed 20261223] [--frames-per-lighting 300]

draws the set's layouts (:func:`evaluation.ood.layout.build_set`, no rendering) and writes
``evaluation/ood/labels.json`` (the seed, the rules and, per request, its case, lighting,
frames, counts and each obstacle's kind, shape, height and centre; a mover's second centre too)
and ``evaluation/ood/labels.sha256``. The same seed gives the same bytes on any machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from evaluation.ood.layout import (
    DEFAULT_FRAMES_PER_LIGHTING,
    DEFAULT_SEED,
    FLAT_MAX_M,
    LIGHTINGS,
    MIN_SHIFT_M,
    PAIR_GAP_S,
    SHORT_M,
    TALL_M,
    Request,
    build_set,
)

HERE = Path(__file__).resolve().parent
LABELS_PATH = HERE / "labels.json"
DIGEST_PATH = HERE / "labels.sha256"
LABELS_VERSION = 1


def labels_text(requests: list[Request], seed: int) -> str:
    """The set's labels as JSON text, one request a line (what ``labels.json`` holds)."""
    head = {
        "set": "swarmvlm-ood",
        "version": LABELS_VERSION,
        "seed": seed,
        "requests_per_lighting": len(requests) // len(LIGHTINGS),
        "rules": {
            "tall_m": list(TALL_M),
            "short_m": list(SHORT_M),
            "flat_max_m": FLAT_MAX_M,
            "min_mover_shift_m": MIN_SHIFT_M,
            "pair_gap_s": PAIR_GAP_S,
        },
    }
    lines = [json.dumps(head, sort_keys=True)[:-1] + ', "requests": [']
    body = [json.dumps(r.label(), sort_keys=True, separators=(",", ":")) for r in requests]
    lines.append(",\n".join(body))
    lines.append("]}")
    return "\n".join(lines) + "\n"


def digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def write_labels(
    requests: list[Request], seed: int, path: Path = LABELS_PATH, digest_path: Path = DIGEST_PATH
) -> str:
    """Write the labels and their sha256 digest; returns the digest."""
    text = labels_text(requests, seed)
    path.write_text(text)
    d = digest(text)
    digest_path.write_text(f"{d}  {path.name}\n")
    return d


def committed_digest(digest_path: Path = DIGEST_PATH) -> str:
    return digest_path.read_text().split()[0]


def main(argv: list[str] | None = None) -> None:
    """``python -m evaluation.ood.labels [--seed S] [--frames-per-lighting N]``: regenerate
    ``labels.json`` and ``labels.sha256``."""
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--frames-per-lighting", type=int, default=DEFAULT_FRAMES_PER_LIGHTING)
    args = ap.parse_args(argv)
    requests = build_set(args.seed, args.frames_per_lighting)
    sys.stdout.write(write_labels(requests, args.seed) + "\n")


if __name__ == "__main__":
    main()
