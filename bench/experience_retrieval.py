"""Cost of retrieval: a synthetic experience database of 10,000 against the six-row case search.

    .venv/bin/python bench/experience_retrieval.py [--experiences 10000] [--queries 2000]

Both searches take an already-embedded query (the embedding is the same MiniLM call for both
and is measured by bench/perception_latency.py). The experience search is
``ExperienceIndex.retrieve`` (FAISS ``IndexFlatL2`` over 384 + 5 dimensions, then the re-rank
of its candidates over every known feature); the baseline is ``CaseIndex.search`` plus
``decide`` over the shipped six-case database, in the same process and run. The synthetic
experiences have random unit embeddings and random features (the cost does not depend on
what they hold). Prints p50 and p99 per request [ms] and the ratio, with machine and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from services.vlm_rag.cases import CaseDatabase, Params, default_cases_path  # noqa: E402
from services.vlm_rag.embedder import Embedder  # noqa: E402
from services.vlm_rag.experience import (  # noqa: E402
    Evidence,
    Experience,
    ExperienceDatabase,
    ExperienceIndex,
    SceneFeatures,
)
from services.vlm_rag.index import CaseIndex  # noqa: E402
from services.vlm_rag.retrieval import RetrievalRules, decide  # noqa: E402
from services.vlm_rag.scene import Scene, describe  # noqa: E402


def synthetic(n: int, rng: np.random.Generator) -> ExperienceDatabase:
    exps = []
    for i in range(n):
        f = SceneFeatures(
            tall=int(rng.integers(0, 5)),
            short=int(rng.integers(0, 6)),
            moving=int(rng.integers(0, 3)),
            tall_gap_m=round(float(rng.uniform(0, 3)), 3),
            squeeze_m=round(float(rng.uniform(0, 3)), 3),
            short_offset_m=round(float(rng.uniform(0, 2)), 3),
            mover_speed_mps=round(float(rng.uniform(0, 1)), 3),
            mover_crossing=round(float(rng.uniform(0, 1)), 3),
        )
        exps.append(
            Experience(
                id=f"x{i}",
                family="synthetic",
                kind="k",
                features=f,
                description="synthetic",
                params=Params(m=1.0, k=5.0, d=2.5, f_coeff=0.5),
                evidence=Evidence(
                    trials=1,
                    clean=1,
                    success=1,
                    clean_wilson95=(0.2, 1.0),
                    score=1.0,
                    seeds=(0, 0),
                    candidates=1,
                ),
            )
        )
    return ExperienceDatabase(experiences=exps)


def index_of(db: ExperienceDatabase, rng: np.random.Generator) -> ExperienceIndex:
    emb = rng.normal(size=(len(db.experiences), 384)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    return ExperienceIndex.from_embeddings(db, emb)


def timed(fn: object, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiences", type=int, default=10_000)
    ap.add_argument("--queries", type=int, default=2000)
    args = ap.parse_args()
    import faiss

    faiss.omp_set_num_threads(1)
    rng = np.random.default_rng(0)
    embedder = Embedder.load()
    cases = CaseDatabase.load(default_cases_path())
    case_index = CaseIndex.build(cases, embedder)
    scene = Scene(tall=1, short=1, moving=0)
    vec = embedder.encode([describe(scene)])[0]
    rules = RetrievalRules()
    big = index_of(synthetic(args.experiences, rng), rng)
    query = SceneFeatures(
        tall=1,
        short=2,
        moving=1,
        tall_gap_m=1.0,
        squeeze_m=0.5,
        short_offset_m=0.4,
        mover_speed_mps=0.5,
        mover_crossing=0.9,
    )

    def six() -> None:
        decide(case_index.search(vec, 16), scene, cases, rules)

    def ten_k() -> None:
        big.retrieve(query, vec)

    for fn in (six, ten_k):  # warm
        timed(fn, 50)
    a = timed(six, args.queries)
    b = timed(ten_k, args.queries)

    def p(xs: list[float], q: float) -> float:
        return float(np.quantile(xs, q))

    print(
        f"# bench/experience_retrieval.py  {dt.date.today()}  {platform.node()}  "
        f"{platform.processor() or platform.machine()}  {os.cpu_count()} CPUs  faiss 1 thread"
    )
    print(f"six-row case search + decide : p50 {p(a, 0.5):.3f} ms  p99 {p(a, 0.99):.3f} ms")
    print(
        f"{args.experiences} experiences retrieve: p50 {p(b, 0.5):.3f} ms  "
        f"p99 {p(b, 0.99):.3f} ms  mean {statistics.fmean(b):.3f} ms"
    )
    print(f"ratio (experiences / six rows), p50: {p(b, 0.5) / p(a, 0.5):.2f}x")
    print(f"target <= 2 ms per request: {'PASS' if p(b, 0.5) <= 2.0 else 'FAIL'}")


if __name__ == "__main__":
    main()
