"""Building the experience database: kinds of scene, and the set that flew best on each.

    swarmvlm experience build --families case1,case2,cross --budget 1300 --workers 2

For each family, the layouts of design seeds from :data:`SEED0` are drawn and described by
their true :class:`~services.vlm_rag.experience.SceneFeatures` (the same function perception's
scene goes through, on the layout's true centres). Scenes fall into *kinds* by four yes/no
questions (:func:`kind_of`: does anything move; is a short obstacle within 0.5 m of the route;
is a gap between tall obstacles under 1.0 m; is a short obstacle within 0.5 m of a tall one),
and the ``kinds`` most common kinds of a family become experiences. Each kind's first
``trials`` seeds fly every candidate: Table I's six rows and ``extra`` sets drawn (seeded)
inside the parameter envelope. The candidate with the best mean :func:`evaluation.tune.
trial_score` is the experience's set; its evidence is kept with it.

Every trial's row goes to a journal (JSON lines) as it finishes, so a stopped build resumes
where it was; ``budget`` caps the trials flown in all, earlier ones included. Everything here
runs on design seeds; ``eval`` and ``report --suite stress`` judge the result on held-out ones.
"""

from __future__ import annotations

import json
import logging
import statistics
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.experience_query import true_features
from evaluation.seeds import DESIGN
from evaluation.stats import wilson_interval
from evaluation.trials import ALL_FAMILIES, TrialSpec, _layout, run_trials
from services.vlm_rag.cases import Params
from services.vlm_rag.experience import (
    Evidence,
    Experience,
    ExperienceDatabase,
    SceneFeatures,
    describe_features,
)
from shared.params import ENVELOPE, TABLE_I

logger = logging.getLogger(__name__)

# the first design seed the build draws layouts from (apart from tune's search seeds)
SEED0 = DESIGN.start + 5000
# how many seeds are drawn per family to find its kinds
DRAWN = 60


def kind_of(f: SceneFeatures) -> str:
    """The kind of a scene: four yes/no questions, as ``m1-o0-g1-s0``."""
    moving = int(f.moving > 0)
    offset = int(f.short_offset_m is not None and f.short_offset_m < 0.5)
    gap = int(f.tall_gap_m < 1.0)
    squeeze = int(f.squeeze_m < 0.5)
    return f"m{moving}-o{offset}-g{gap}-s{squeeze}"


def candidates(extra: int, seed: int = 0) -> list[tuple[str, tuple[float, float, float, float]]]:
    """Table I's six rows, then ``extra`` sets drawn inside the envelope (seeded)."""
    out = [(f"table:{cid}", (p.m, p.k, p.d, p.f_coeff)) for cid, p in TABLE_I.items()]
    rng = np.random.default_rng([seed, 7])
    while len(out) < 6 + extra:
        m = float(np.exp(rng.uniform(np.log(0.5), np.log(3.0))))
        k = float(np.exp(rng.uniform(np.log(1.0), np.log(10.0))))
        d = float(np.exp(rng.uniform(np.log(1.0), np.log(8.0))))
        f = float(rng.uniform(0.0, 1.0))
        if ENVELOPE.violation(m, k, d, f) is None:
            out.append(
                (f"drawn:{len(out) - 5}", (round(m, 3), round(k, 3), round(d, 3), round(f, 3)))
            )
    return out


@dataclass(frozen=True)
class BuildConfig:
    families: tuple[str, ...]
    budget: int = 1300
    kinds: int = 2
    trials: int = 6
    extra: int = 3
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    journal: Path = field(default_factory=lambda: Path("runs/experience/journal.jsonl"))
    out: Path = field(default_factory=lambda: Path("runs/experience/experiences.json"))

    def __post_init__(self) -> None:
        for f in self.families:
            if f not in ALL_FAMILIES:
                raise ValueError(
                    f"unknown family {f!r}: expected some of {', '.join(ALL_FAMILIES)}"
                )
        if self.budget < 1 or self.kinds < 1 or self.trials < 1 or self.extra < 0:
            raise ValueError("budget, kinds and trials must be positive, extra non-negative")


def family_kinds(
    family: str, kinds: int, trials: int
) -> list[tuple[str, list[int], SceneFeatures]]:
    """The ``kinds`` most common kinds of a family's drawn layouts: (kind, seeds, mean features)."""
    by_kind: dict[str, list[tuple[int, SceneFeatures]]] = {}
    for seed in range(SEED0, SEED0 + DRAWN):
        f = true_features(_layout(family, seed))
        by_kind.setdefault(kind_of(f), []).append((seed, f))
    common = Counter({k: len(v) for k, v in by_kind.items()}).most_common(kinds)
    out = []
    for kind, _ in common:
        members = by_kind[kind][:trials]
        out.append((kind, [s for s, _ in members], mean_features([f for _, f in members])))
    return out


def mean_features(fs: list[SceneFeatures]) -> SceneFeatures:
    """The centre of a kind: counts rounded from the mean, measures the mean of the known."""

    def mean(name: str) -> float | None:
        xs = [getattr(f, name) for f in fs if getattr(f, name) is not None]
        return round(statistics.fmean(xs), 3) if xs else None

    return SceneFeatures(
        tall=round(statistics.fmean(f.tall for f in fs)),
        short=round(statistics.fmean(f.short for f in fs)),
        moving=round(statistics.fmean(f.moving for f in fs)),
        tall_gap_m=mean("tall_gap_m") or 0.0,
        squeeze_m=mean("squeeze_m") or 0.0,
        short_offset_m=mean("short_offset_m"),
        mover_speed_mps=mean("mover_speed_mps"),
        mover_crossing=mean("mover_crossing"),
    )


def _key(family: str, kind: str, cand: str, seed: int) -> str:
    return f"{family}|{kind}|{cand}|{seed}"


def _read_journal(path: Path) -> dict[str, dict[str, Any]]:
    done: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            done[rec["key"]] = rec["row"]
        except (ValueError, KeyError):
            logger.warning("journal %s: an unreadable line skipped", path)
    return done


def build(cfg: BuildConfig, progress: bool = False) -> ExperienceDatabase:
    """Fly what the journal lacks (within the budget) and write the database (atomic)."""
    from evaluation.tune import trial_score

    t0 = time.perf_counter()
    cfg.journal.parent.mkdir(parents=True, exist_ok=True)
    done = _read_journal(cfg.journal)
    cands = candidates(cfg.extra)
    plan: list[tuple[str, str, list[int], SceneFeatures]] = []
    for family in cfg.families:
        for kind, seeds, feats in family_kinds(family, cfg.kinds, cfg.trials):
            plan.append((family, kind, seeds, feats))
    todo: list[tuple[str, TrialSpec]] = []
    for family, kind, seeds, _ in plan:
        for name, p in cands:
            for seed in seeds:
                key = _key(family, kind, name, seed)
                if key not in done:
                    todo.append((key, TrialSpec(family, seed, params_mode=name, params_set=p)))
    room = max(cfg.budget - len(done), 0)
    if len(todo) > room:
        logger.warning("budget: %d trials left to fly, %d allowed; the rest wait", len(todo), room)
        todo = todo[:room]
    if todo:
        with cfg.journal.open("a") as fh:

            def keep(i: int, row: dict[str, Any]) -> None:
                key = todo[i][0]
                done[key] = row
                fh.write(json.dumps({"key": key, "row": row}, default=str) + "\n")
                fh.flush()

            run_trials(
                [s for _, s in todo],
                cfg.workers,
                cfg.executor,
                cfg.address,
                progress,
                "experience",
                on_row=keep,
            )
    experiences = []
    for family, kind, seeds, feats in plan:
        scored = []
        for name, p in cands:
            found = [done.get(_key(family, kind, name, s)) for s in seeds]
            rows = [r for r in found if r is not None]
            if len(rows) < len(found):
                continue
            scored.append((statistics.fmean(trial_score(r) for r in rows), name, p, rows))
        if len(scored) < len(cands):
            logger.warning(
                "%s %s: %d of %d candidates flown; not built", family, kind, len(scored), len(cands)
            )
            continue
        score, name, p, rows = max(scored, key=lambda x: x[0])
        clean = sum(bool(r["clean_success"]) for r in rows)
        lo, hi = wilson_interval(clean, len(rows))
        experiences.append(
            Experience(
                id=f"{family}.{kind}",
                family=family,
                kind=kind,
                features=feats,
                description=describe_features(feats),
                params=Params(m=p[0], k=p[1], d=p[2], f_coeff=p[3]),
                evidence=Evidence(
                    trials=len(rows),
                    clean=clean,
                    success=sum(bool(r["success"]) for r in rows),
                    clean_wilson95=(round(lo, 4), round(hi, 4)),
                    score=round(score, 4),
                    seeds=(min(seeds), max(seeds)),
                    candidates=len(cands),
                ),
            )
        )
    if not experiences:
        raise RuntimeError("no experience is complete yet: raise --budget and run again")
    db = ExperienceDatabase(
        built={
            "command": command_line(cfg),
            "date": datetime.now(UTC).replace(microsecond=0).isoformat(),
            "families": list(cfg.families),
            "trials_in_journal": len(done),
            "minutes_this_run": round((time.perf_counter() - t0) / 60.0, 2),
            "seeds": f"design {SEED0}-{SEED0 + DRAWN - 1}",
        },
        experiences=experiences,
    )
    db.save(cfg.out)
    return db


def command_line(cfg: BuildConfig) -> str:
    return (
        f"swarmvlm experience build --families {','.join(cfg.families)} --budget {cfg.budget}"
        f" --kinds {cfg.kinds} --trials {cfg.trials} --extra {cfg.extra}"
    )
