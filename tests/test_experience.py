"""Parameters chosen from experience (docs/DESIGN.md, "Experiences").

What these tests prove:

* ``features_of`` measures gaps, squeezes, offsets from the route and the fastest mover's
  speed and crossing angle by their closed forms, and leaves a feature unknown (None) when
  the route or a velocity is missing;
* the database round-trips through its file (written atomically), and a broken file is a
  clear :class:`CaseError`;
* retrieval is exact: the nearest experience by the two-stage distance (MiniLM embedding and
  scaled features; FAISS then re-rank) is the one a brute-force search finds, an unknown
  feature is left out, and a blend lies between its neighbours in ``(log m, log w_n, zeta, F)``
  inside the envelope;
* the robot adopts a set that comes twice in a row within 5% of the previous answer;
* ``swarmvlm experience build`` flies its trials, writes a database, and a second run with
  the same journal flies nothing more.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agents.robot.params_policy import ParamsPolicy, close_sets
from services.vlm_rag.cases import CaseError, Params
from services.vlm_rag.embedder import Embedder
from services.vlm_rag.experience import (
    FEATURES,
    SCALES,
    Evidence,
    Experience,
    ExperienceDatabase,
    ExperienceIndex,
    SceneFeatures,
    SeenObstacle,
    _to_space,
    describe_features,
    features_of,
)
from shared.params import ImpedanceParams


def feat(**kw: float) -> SceneFeatures:
    base = dict(tall=1, short=1, moving=0, tall_gap_m=3.0, squeeze_m=1.0, short_offset_m=0.5)
    base.update(kw)
    return SceneFeatures(mover_speed_mps=0.0, mover_crossing=0.0, **base)


def experience(eid: str, f: SceneFeatures, p: tuple[float, float, float, float]) -> Experience:
    return Experience(
        id=eid,
        family="case1",
        kind="k",
        features=f,
        description=describe_features(f),
        params=Params(m=p[0], k=p[1], d=p[2], f_coeff=p[3]),
        evidence=Evidence(
            trials=6,
            clean=5,
            success=6,
            clean_wilson95=(0.44, 0.97),
            score=11.0,
            seeds=(5000, 5005),
            candidates=9,
        ),
    )


@pytest.fixture(scope="module")
def embedder() -> Embedder:
    return Embedder.load()


# --- features --------------------------------------------------------------------------------


def test_features_are_their_closed_forms() -> None:
    obs = [
        SeenObstacle("tall", (0.0, 1.5)),
        SeenObstacle("tall", (2.0, 1.5)),
        SeenObstacle("short", (1.0, -0.4)),
        SeenObstacle("short", (3.0, 0.9), moving=True, velocity=(0.0, -0.5)),
    ]
    f = features_of(obs, ((-2.0, 0.0), (4.0, 0.0)))
    assert (f.tall, f.short, f.moving) == (2, 2, 1)
    assert f.tall_gap_m == pytest.approx(2.0 - 0.6)
    squeeze = math.hypot(1.0, 0.6) - 0.5  # the mover at (3, 0.9) to the tall one at (2, 1.5)
    assert f.squeeze_m == pytest.approx(squeeze, abs=1e-3)
    assert f.short_offset_m == pytest.approx(0.4)
    assert f.mover_speed_mps == pytest.approx(0.5)
    assert f.mover_crossing == pytest.approx(1.0)  # straight across the route


def test_what_the_request_cannot_tell_is_unknown() -> None:
    obs = [SeenObstacle("short", (1.0, 0.3), moving=True, velocity=None)]
    f = features_of(obs)
    assert f.short_offset_m is None and f.mover_speed_mps is None and f.mover_crossing is None
    values, known = f.vector()
    assert not known[FEATURES.index("short_offset_m")]
    assert known[FEATURES.index("short")] and values[FEATURES.index("short")] == 1.0
    still = features_of([SeenObstacle("short", (1.0, 0.3))])
    assert still.mover_speed_mps == 0.0 and still.mover_crossing == 0.0


# --- the database file ---------------------------------------------------------------------


def test_the_database_round_trips_and_a_broken_file_is_a_clear_error(tmp_path: Path) -> None:
    db = ExperienceDatabase(experiences=[experience("a", feat(), (1.0, 5.0, 2.5, 0.68))])
    path = db.save(tmp_path / "experiences.json")
    assert ExperienceDatabase.load(path) == db
    assert not list(tmp_path.glob("*.tmp*"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"experiences": []}')
    with pytest.raises(CaseError, match="bad.json"):
        ExperienceDatabase.load(bad)
    with pytest.raises(CaseError, match="no such experience database"):
        ExperienceDatabase.load(tmp_path / "missing.json")


# --- retrieval -------------------------------------------------------------------------------


def test_retrieval_is_the_exact_nearest_and_leaves_unknown_features_out(
    embedder: Embedder,
) -> None:
    rng = np.random.default_rng(0)
    exps = []
    for i in range(40):
        f = feat(
            tall=int(rng.integers(0, 4)),
            short=int(rng.integers(0, 4)),
            tall_gap_m=round(float(rng.uniform(0.2, 3.0)), 2),
            squeeze_m=round(float(rng.uniform(0.0, 3.0)), 2),
            short_offset_m=round(float(rng.uniform(0.0, 2.0)), 2),
        )
        exps.append(experience(f"e{i}", f, (1.0, 5.0, 2.5, round(0.01 * i, 2))))
    db = ExperienceDatabase(experiences=exps)
    index = ExperienceIndex.build(db, embedder)
    emb = embedder.encode([e.description for e in exps])
    for q in exps[:10]:
        f = q.features.model_copy(update={"short_offset_m": None})
        vec = embedder.encode([describe_features(f)])[0]
        # brute force over every experience, the offset left out
        best, best_d = None, math.inf
        for e, em in zip(exps, emb, strict=True):
            d2 = float(np.sum((em - vec) ** 2))
            for name in FEATURES:
                a, b = getattr(e.features, name), getattr(f, name)
                if a is not None and b is not None:
                    d2 += ((a - b) / SCALES[name]) ** 2
            if d2 < best_d - 1e-9:
                best, best_d = e.id, d2
        answer = index.retrieve(f, vec, candidates=len(exps))
        assert answer.experience_ids == (best,)
        assert answer.distance == pytest.approx(math.sqrt(best_d), abs=1e-4)


def test_a_blend_lies_between_its_neighbours_inside_the_envelope(embedder: Embedder) -> None:
    f = feat()
    exps = [
        experience("a", f, (1.0, 5.0, 2.5, 0.68)),
        experience("b", f.model_copy(update={"squeeze_m": 1.1}), (1.5, 3.0, 3.5, 0.35)),
    ]
    index = ExperienceIndex.build(ExperienceDatabase(experiences=exps), embedder)
    vec = embedder.encode([describe_features(f)])[0]
    answer = index.retrieve(f, vec, mode="blend", k=2)
    assert answer.blended and set(answer.experience_ids) == {"a", "b"}
    got = _to_space(answer.params)
    lo = np.minimum(_to_space(exps[0].params), _to_space(exps[1].params))
    hi = np.maximum(_to_space(exps[0].params), _to_space(exps[1].params))
    assert np.all(got >= lo - 1e-3) and np.all(got <= hi + 1e-3)
    ImpedanceParams(answer.params.m, answer.params.k, answer.params.d, answer.params.f_coeff)
    nearest = index.retrieve(f, vec)
    assert nearest.experience_ids == ("a",) and not nearest.blended


# --- adoption ---------------------------------------------------------------------------------


def test_a_set_within_five_percent_twice_in_a_row_is_adopted() -> None:
    a = ImpedanceParams(1.0, 5.0, 2.5, 0.68)
    near = ImpedanceParams(1.04, 5.1, 2.45, 0.69)
    far = ImpedanceParams(1.2, 5.0, 2.5, 0.68)
    assert close_sets(a, near) and not close_sets(a, far)
    policy = ParamsPolicy("III")
    assert policy.perception("I", True, a) is None
    adopted = policy.perception("I", True, near)
    assert adopted is not None and adopted.params == near and adopted.source == "perception"
    # within 5% of the set in use: nothing changes
    assert policy.perception("I", True, a) is None and policy.perception("I", True, a) is None
    # a set 20% away must come twice before it is adopted
    assert policy.perception("I", True, far) is None
    assert policy.perception("I", True, far) is not None


# --- the build ------------------------------------------------------------------------------


def test_a_build_writes_a_database_and_resumes_from_its_journal(tmp_path: Path) -> None:
    from evaluation.experience import BuildConfig, build

    cfg = BuildConfig(
        ("case5",),
        budget=6,
        kinds=1,
        trials=1,
        extra=0,
        journal=tmp_path / "journal.jsonl",
        out=tmp_path / "experiences.json",
    )
    db = build(cfg)
    assert [e.family for e in db.experiences] == ["case5"]
    assert db.experiences[0].evidence.trials == 1
    assert ExperienceDatabase.load(cfg.out) == db
    lines = cfg.journal.read_text().splitlines()
    assert len(lines) == 6
    again = build(cfg)
    assert len(cfg.journal.read_text().splitlines()) == 6  # nothing flown twice
    assert again.experiences[0].params == db.experiences[0].params
    with pytest.raises(ValueError, match="unknown family"):
        BuildConfig(("case9",))
