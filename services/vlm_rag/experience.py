"""Parameters chosen from experience: scenes described by structure, and the sets that won there.

    db = ExperienceDatabase.load(default_experience_path())
    index = ExperienceIndex.build(db, embedder)
    answer = index.retrieve(features_of(obstacles, route=(start, goal)))
    answer.params, answer.experience_ids, answer.distance

An *experience* is a kind of scene, described by :class:`SceneFeatures` (the counts of the
template, the narrowest gap between tall obstacles, how close a short obstacle sits to the
route, how tight a short obstacle is against a tall one, how fast the fastest mover goes and how
squarely it crosses the route), with the parameter set that flew best on layouts of that kind in
simulation and the evidence for it (trials, clean successes with a Wilson interval, the mean
score). ``swarmvlm experience build`` makes the database (``evaluation/experience.py``).

Features come from the floor positions of the obstacles (what the camera gives), their kind,
motion and, with two frames, velocity; sizes are nominal (:data:`TALL_RADIUS_M`,
:data:`SHORT_RADIUS_M`), so the true scene and the perceived one are measured alike. A feature
that needs the route (``short_offset_m``, ``mover_crossing``) or a velocity is *unknown*
(None) when the request lacks it, and retrieval then leaves it out.

Retrieval (docs/DESIGN.md, "Experiences") is two exact stages: FAISS ``IndexFlatL2`` over the
MiniLM embedding of the experience's description joined with the always-known features
(scaled), for the ``candidates`` nearest; then those are re-ranked by the distance over every
feature the query knows. ``mode="nearest"`` answers the nearest experience's set;
``mode="blend"`` a distance-weighted mean of the ``k`` nearest in the space
``(log m, log w_n, zeta, F)``, where sets with the same natural frequency and damping
ratio behave alike, so a mean of neighbours is a set between them; a blend outside the
envelope falls back to the nearest.

Pure numpy and pydantic; FAISS is imported by :meth:`ExperienceIndex.build`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from services.vlm_rag.cases import CaseError, Params, first_error
from services.vlm_rag.scene import describe_counts
from shared.files import atomic_write
from shared.params import ENVELOPE

# nominal footprint radii [m] of a tall and a short obstacle, for gaps between centres
TALL_RADIUS_M = 0.3
SHORT_RADIUS_M = 0.2
# what a distance feature is capped at [m]: farther is "open"
GAP_CAP_M = 3.0
OFFSET_CAP_M = 2.0
# the features, in vector order, and the scale each is divided by before distances
FEATURES: tuple[str, ...] = (
    "tall",
    "short",
    "moving",
    "tall_gap_m",
    "squeeze_m",
    "short_offset_m",
    "mover_speed_mps",
    "mover_crossing",
)
SCALES: dict[str, float] = {
    "tall": 1.0,
    "short": 1.0,
    "moving": 1.0,
    "tall_gap_m": 0.5,
    "squeeze_m": 0.5,
    "short_offset_m": 0.3,
    "mover_speed_mps": 0.2,
    "mover_crossing": 0.35,
}
# where a confident answer's parameters come from (``Settings.params_from``)
PARAMS_FROM: tuple[str, ...] = ("experience", "paper")
# the features FAISS's stage sees (every query has them)
ALWAYS: tuple[str, ...] = FEATURES[:5]


class SceneFeatures(BaseModel):
    """A scene as the experiences are indexed by; None where the request could not tell."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tall: int = Field(ge=0)
    short: int = Field(ge=0)
    moving: int = Field(ge=0)
    # narrowest gap between two tall obstacles [m], capped at GAP_CAP_M
    tall_gap_m: float = Field(ge=0.0)
    # tightest gap between a short obstacle and a tall one [m], capped at GAP_CAP_M
    squeeze_m: float = Field(ge=0.0)
    # nearest short obstacle's distance from the start-goal line [m], capped at OFFSET_CAP_M
    short_offset_m: float | None = Field(default=None, ge=0.0)
    # the fastest mover's speed [m/s] (0 with none moving)
    mover_speed_mps: float | None = Field(default=None, ge=0.0)
    # |sin| of the angle between the fastest mover's heading and the route [-]
    mover_crossing: float | None = Field(default=None, ge=0.0, le=1.0)

    def vector(self) -> tuple[np.ndarray, np.ndarray]:
        """(scaled values (F,), known mask (F,)) in :data:`FEATURES` order."""
        values = np.zeros(len(FEATURES), dtype=np.float32)
        known = np.zeros(len(FEATURES), dtype=bool)
        for i, name in enumerate(FEATURES):
            v = getattr(self, name)
            if v is not None:
                values[i], known[i] = float(v) / SCALES[name], True
        return values, known


@dataclass(frozen=True)
class SeenObstacle:
    """What feature extraction needs of one obstacle."""

    kind: Literal["tall", "short"]
    xy: tuple[float, float]
    moving: bool = False
    # its velocity [m/s] when two frames gave one
    velocity: tuple[float, float] | None = None


def _gaps(a: np.ndarray, b: np.ndarray, same: bool) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    if same:
        d = d[np.triu_indices(len(a), 1)]
    out: np.ndarray = d.ravel()
    return out


def features_of(
    obstacles: Sequence[SeenObstacle],
    route: tuple[Sequence[float], Sequence[float]] | None = None,
) -> SceneFeatures:
    """The features of a scene of ``obstacles``; ``route`` (start, goal) [m] when known."""
    tall = np.array([o.xy for o in obstacles if o.kind == "tall"], dtype=float).reshape(-1, 2)
    short = np.array([o.xy for o in obstacles if o.kind == "short"], dtype=float).reshape(-1, 2)
    tt = _gaps(tall, tall, True) - 2 * TALL_RADIUS_M
    st = _gaps(short, tall, False) - TALL_RADIUS_M - SHORT_RADIUS_M
    tall_gap = float(np.clip(tt.min(), 0.0, GAP_CAP_M)) if len(tt) else GAP_CAP_M
    squeeze = float(np.clip(st.min(), 0.0, GAP_CAP_M)) if len(st) else GAP_CAP_M
    movers = [o for o in obstacles if o.moving]
    offset: float | None = None
    direction: np.ndarray | None = None
    if route is not None:
        a, b = np.asarray(route[0], dtype=float)[:2], np.asarray(route[1], dtype=float)[:2]
        ab = b - a
        length = float(np.linalg.norm(ab))
        direction = ab / length if length > 1e-9 else np.array([1.0, 0.0])
        offset = OFFSET_CAP_M
        if len(short):
            t = np.clip(((short - a) @ ab) / max(length**2, 1e-12), 0.0, 1.0)
            d = np.linalg.norm(short - (a + t[:, None] * ab), axis=1)
            offset = float(np.clip(d.min(), 0.0, OFFSET_CAP_M))
    speed: float | None = 0.0
    crossing: float | None = 0.0
    if movers:
        known = [np.asarray(o.velocity, dtype=float) for o in movers if o.velocity is not None]
        if not known:
            speed = crossing = None
        else:
            fastest = max(known, key=lambda v: float(np.linalg.norm(v)))
            speed = float(np.linalg.norm(fastest))
            if direction is None or speed < 1e-9:
                crossing = None
            else:
                crossing = abs(float(direction[0] * fastest[1] - direction[1] * fastest[0])) / speed
    if direction is None:
        crossing = None if movers else 0.0
    return SceneFeatures(
        tall=len(tall),
        short=len(short),
        moving=len(movers),
        tall_gap_m=round(tall_gap, 3),
        squeeze_m=round(squeeze, 3),
        short_offset_m=None if offset is None else round(offset, 3),
        mover_speed_mps=None if speed is None else round(speed, 3),
        mover_crossing=None if crossing is None else round(min(crossing, 1.0), 3),
    )


def describe_features(f: SceneFeatures) -> str:
    """The experience's description: the template's counts, then its measures in words."""
    text = describe_counts(f.tall, f.short, f.moving)
    text += f" narrowest gap between tall obstacles: {f.tall_gap_m:.1f} m."
    text += f" tightest gap beside a short obstacle: {f.squeeze_m:.1f} m."
    return text


class Evidence(BaseModel):
    """What the experience's set did in simulation on the layouts it was chosen on."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    trials: int = Field(ge=1)
    clean: int = Field(ge=0)
    success: int = Field(ge=0)
    clean_wilson95: tuple[float, float]
    score: float
    # the design seeds it was flown on (first, last) and what was searched
    seeds: tuple[int, int]
    candidates: int = Field(ge=1)


class Experience(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str = Field(pattern=r"^[A-Za-z0-9_.:-]{1,64}$")
    family: str
    kind: str
    features: SceneFeatures
    description: str
    params: Params
    evidence: Evidence


class ExperienceDatabase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: Literal[1] = 1
    # how it was built: command, date, seeds, trials and minutes
    built: dict[str, Any] = Field(default_factory=dict)
    experiences: list[Experience] = Field(min_length=1)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ExperienceDatabase:
        p = Path(path)
        try:
            return cls.model_validate_json(p.read_bytes())
        except FileNotFoundError:
            raise CaseError(f"{p}: no such experience database") from None
        except ValueError as exc:
            raise CaseError(f"{p}: {first_error(exc)}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        text = json.dumps(self.model_dump(mode="json"), indent=1) + "\n"
        return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def default_experience_path() -> Path:
    """The experience database shipped with the project."""
    return Path(__file__).resolve().parent / "data" / "experiences.json"


@dataclass(frozen=True)
class Answer:
    """A retrieval: the set to fly, where it came from and how far the nearest was."""

    params: Params
    # the experiences used, nearest first (one for "nearest")
    experience_ids: tuple[str, ...]
    # the re-ranked distance of the nearest experience [-, scaled units]
    distance: float
    blended: bool

    @property
    def label(self) -> str:
        return ("blend:" if self.blended else "") + "+".join(self.experience_ids)


def _to_space(p: Params) -> np.ndarray:
    w_n = math.sqrt(p.k / p.m)
    zeta = p.d / (2.0 * math.sqrt(p.k * p.m))
    return np.array([math.log(p.m), math.log(w_n), zeta, p.f_coeff])


def _from_space(x: np.ndarray) -> Params | None:
    m = math.exp(float(x[0]))
    w_n = math.exp(float(x[1]))
    k = m * w_n**2
    d = 2.0 * float(x[2]) * math.sqrt(k * m)
    f = float(np.clip(x[3], 0.0, 1.0))
    if ENVELOPE.violation(m, k, d, f) is not None:
        return None
    try:
        return Params(m=round(m, 4), k=round(k, 4), d=round(d, 4), f_coeff=round(f, 4))
    except ValueError:
        return None


class ExperienceIndex:
    """The experiences searched exactly: FAISS over embedding + known features, then re-rank."""

    def __init__(
        self, db: ExperienceDatabase, vectors: np.ndarray, faiss_index: Any, text_weight: float
    ) -> None:
        self.db = db
        self._features = np.stack([e.features.vector()[0] for e in db.experiences])
        self._known = np.stack([e.features.vector()[1] for e in db.experiences])
        self._vectors = vectors
        self.faiss_index = faiss_index
        self.text_weight = text_weight
        self._always = np.array([FEATURES.index(n) for n in ALWAYS])

    @classmethod
    def build(
        cls, db: ExperienceDatabase, embedder: Any, text_weight: float = 1.0
    ) -> ExperienceIndex:
        """``embedder.encode(texts)`` gives unit MiniLM vectors (N, 384)."""
        emb = embedder.encode([e.description for e in db.experiences])
        return cls.from_embeddings(db, emb, text_weight)

    @classmethod
    def from_embeddings(
        cls, db: ExperienceDatabase, embeddings: np.ndarray, text_weight: float = 1.0
    ) -> ExperienceIndex:
        """The index of ``db`` with its descriptions' embeddings (N, 384) given."""
        import faiss

        emb = np.asarray(embeddings, np.float32)
        feats = np.stack([e.features.vector()[0] for e in db.experiences])
        always = [FEATURES.index(n) for n in ALWAYS]
        vectors = np.ascontiguousarray(np.hstack([text_weight * emb, feats[:, always]]))
        index = faiss.IndexFlatL2(vectors.shape[1])
        index.add(vectors)
        return cls(db, vectors, index, text_weight)

    def query_vector(self, features: SceneFeatures, embedding: np.ndarray) -> np.ndarray:
        values, _ = features.vector()
        head = self.text_weight * np.asarray(embedding, np.float32).reshape(-1)
        return np.concatenate([head, values[self._always]]).astype(np.float32)[None, :]

    def retrieve(
        self,
        features: SceneFeatures,
        embedding: np.ndarray,
        mode: Literal["nearest", "blend"] = "nearest",
        k: int = 3,
        candidates: int = 32,
    ) -> Answer:
        """The set for a scene with ``features`` whose description embeds to ``embedding``."""
        n = len(self.db.experiences)
        q = self.query_vector(features, embedding)
        _, idx = self.faiss_index.search(q, min(max(candidates, k), n))
        rows = idx[0][idx[0] >= 0]
        values, known = features.vector()
        both = self._known[rows] & known[None, :]
        diff = np.where(both, self._features[rows] - values[None, :], 0.0)
        text = self._vectors[rows, : -len(ALWAYS)] - q[0, : -len(ALWAYS)]
        dist = np.sqrt(np.sum(diff**2, axis=1) + np.sum(text**2, axis=1))
        order = np.argsort(dist, kind="stable")
        nearest = self.db.experiences[int(rows[order[0]])]
        if mode == "nearest" or n == 1:
            return Answer(nearest.params, (nearest.id,), float(dist[order[0]]), False)
        top = order[: min(k, len(order))]
        w = 1.0 / (dist[top] + 1e-3)
        space = np.stack([_to_space(self.db.experiences[int(rows[i])].params) for i in top])
        blended = _from_space((w[:, None] * space).sum(axis=0) / w.sum())
        ids = tuple(self.db.experiences[int(rows[i])].id for i in top)
        if blended is None:
            return Answer(nearest.params, (nearest.id,), float(dist[order[0]]), False)
        return Answer(blended, ids, float(dist[order[0]]), True)


def features_of_scene(
    scene: Any,
    route: tuple[Sequence[float], Sequence[float]] | None = None,
    frame_gap_s: float | None = None,
) -> SceneFeatures:
    """The features of a perceived :class:`~services.vlm_rag.scene.Scene`: floor positions and
    kinds as seen; a moving obstacle's velocity is its shift over the frames divided by the
    time they span (``frame_gap_s``, first to last), when both are known."""
    seen = []
    for o in scene.obstacles:
        velocity = None
        if o.moving and o.shift_m is not None and frame_gap_s is not None and frame_gap_s > 0:
            velocity = (o.shift_m[0] / frame_gap_s, o.shift_m[1] / frame_gap_s)
        seen.append(SeenObstacle(o.kind, tuple(o.floor_m), bool(o.moving), velocity))
    return features_of(seen, route)
