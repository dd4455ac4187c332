"""Does retrieval find the right experience? Text alone against text plus structured features.

    .venv/bin/python bench/experience_quality.py [--seeds 20] [--db FILE]

For each family of the database and each of ``--seeds`` selection seeds (from 10,000: never
used by the build), the layout's true features are retrieved against the database two ways:
the MiniLM embedding of the description alone (``text``) and the shipped two-stage retrieval
(embedding plus scaled features, ``text+features``). A retrieval is *right* when it returns the
experience of the layout's own family and kind, where the database has that kind, else one of
the layout's own family. Prints the rate per family and in all, with 95% Wilson intervals.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from evaluation.experience import kind_of  # noqa: E402
from evaluation.experience_query import true_features  # noqa: E402
from evaluation.seeds import SELECTION  # noqa: E402
from evaluation.stats import wilson_interval  # noqa: E402
from evaluation.trials import _layout  # noqa: E402
from services.vlm_rag.embedder import Embedder  # noqa: E402
from services.vlm_rag.experience import (  # noqa: E402
    ExperienceDatabase,
    ExperienceIndex,
    default_experience_path,
    describe_features,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--db", type=Path, default=default_experience_path())
    args = ap.parse_args()
    db = ExperienceDatabase.load(args.db)
    embedder = Embedder.load()
    index = ExperienceIndex.build(db, embedder)
    emb = embedder.encode([e.description for e in db.experiences])
    kinds = {(e.family, e.kind) for e in db.experiences}
    families = sorted({e.family for e in db.experiences}, key=lambda f: (len(f), f))
    tally: dict[str, dict[str, list[int]]] = {"text": {}, "text+features": {}}
    for family in families:
        for seed in range(SELECTION.start, SELECTION.start + args.seeds):
            f = true_features(_layout(family, seed))
            vec = embedder.encode([describe_features(f)])[0]
            kind = kind_of(f)
            text_pick = db.experiences[int(np.argmin(np.sum((emb - vec) ** 2, axis=1)))]
            both_pick = db.experiences[
                [e.id for e in db.experiences].index(index.retrieve(f, vec).experience_ids[0])
            ]
            for name, pick in (("text", text_pick), ("text+features", both_pick)):
                if (family, kind) in kinds:
                    right = pick.family == family and pick.kind == kind
                else:
                    right = pick.family == family
                tally[name].setdefault(family, []).append(int(right))
    print(
        f"# bench/experience_quality.py  {dt.date.today()}  {platform.node()}  "
        f"{len(db.experiences)} experiences  selection seeds {SELECTION.start}-"
        f"{SELECTION.start + args.seeds - 1}"
    )
    print("| family | text | text+features |\n| --- | --- | --- |")
    for family in [*families, "all"]:
        cells = []
        for name in ("text", "text+features"):
            xs = sum(tally[name].values(), []) if family == "all" else tally[name][family]
            lo, hi = wilson_interval(sum(xs), len(xs))
            cells.append(f"{sum(xs)}/{len(xs)} = {sum(xs) / len(xs):.2f} [{lo:.2f}, {hi:.2f}]")
        print(f"| {family} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
