"""Frames in, a case out: backend -> scene -> canonical description -> embedding -> search.

    perceiver = Perceiver.create(backend="detector")     # loads the backend, MiniLM and FAISS
    answer = perceiver.perceive([frame_rgb])              # frames (H, W, 3) uint8, oldest first
    answer.case_id, answer.params, answer.confident, answer.timings_ms

The HTTP service, ``swarmvlm perception-eval`` and the benchmarks all go through this one object,
so what is measured is what is served. :meth:`Perceiver.replace_database` swaps in a new case
database and its index atomically; a ``perceive`` already running finishes on the old one.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from services.vlm_rag.backends.base import FrameU8, PerceptionBackend, check_frames
from services.vlm_rag.backends.registry import make_backend
from services.vlm_rag.cases import CaseDatabase, Params
from services.vlm_rag.embedder import Embedder
from services.vlm_rag.experience import (
    PARAMS_FROM,
    Answer,
    ExperienceDatabase,
    ExperienceIndex,
    SceneFeatures,
    default_experience_path,
    describe_features,
    features_of_scene,
)
from services.vlm_rag.index import CaseIndex
from services.vlm_rag.retrieval import Decision, RetrievalRules, decide
from services.vlm_rag.scene import Scene, describe
from services.vlm_rag.settings import Settings

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Perception:
    case_id: str
    params: Params
    description: str
    scene: Scene
    decision: Decision
    backend: str
    frames: int
    # per stage [ms]: backend (network model), embed, search
    timings_ms: dict[str, float] = field(default_factory=dict)
    # the experiences the parameters came from (None: the case database's own row), and the
    # scene's features they were retrieved by
    experience: Answer | None = None
    features: SceneFeatures | None = None

    @property
    def confident(self) -> bool:
        return self.decision.confident

    @property
    def distance(self) -> float:
        return self.decision.distance


class Perceiver:
    def __init__(
        self,
        backend: PerceptionBackend,
        embedder: Embedder,
        db: CaseDatabase,
        rules: RetrievalRules,
        search_k: int = 16,
        experiences: ExperienceDatabase | None = None,
        blend: bool = False,
    ) -> None:
        self.backend = backend
        self.embedder = embedder
        self.rules = rules
        self.search_k = search_k
        self.blend = blend
        self._index = CaseIndex.build(db, embedder)
        self.experience_index = (
            None if experiences is None else ExperienceIndex.build(experiences, embedder)
        )
        self._swap = threading.Lock()
        # one model instance: describe calls run one at a time
        self._model_lock = threading.Lock()

    @classmethod
    def create(
        cls,
        backend: str | None = None,
        settings: Settings | None = None,
        db: CaseDatabase | None = None,
        embedder: Embedder | None = None,
        params_from: str | None = None,
    ) -> Perceiver:
        """A loaded perceiver from ``settings`` (default: the environment's), its backend
        replaced by ``backend`` if given, its database by ``db`` (default: the shipped one);
        ``params_from`` (default: the settings' ``params_from``) is ``experience`` (the
        parameters come from the experience database) or ``paper`` (Table I's rows)."""
        from services.vlm_rag.cases import default_cases_path

        s = settings or Settings()
        set_torch_threads(s.torch_threads)
        source = params_from or s.params_from
        if source not in PARAMS_FROM:
            raise ValueError(f"params_from must be experience or paper, got {source!r}")
        experiences = None
        if source == "experience":
            experiences = ExperienceDatabase.load(s.experience_path or default_experience_path())
        be = make_backend(backend or s.backend, s.calibration.camera(), s.backend_options)
        be.load()
        return cls(
            be,
            embedder or Embedder.load(cache_size=s.embed_cache_size),
            db or CaseDatabase.load(default_cases_path()),
            rules_from(s),
            s.search_k,
            experiences,
            s.experience_blend,
        )

    @property
    def index(self) -> CaseIndex:
        with self._swap:
            return self._index

    @property
    def db(self) -> CaseDatabase:
        return self.index.db

    def replace_database(self, db: CaseDatabase) -> None:
        """Build the index of ``db`` and make it the one searched from now on."""
        new = CaseIndex.build(db, self.embedder)
        with self._swap:
            self._index = new

    def set_rules(self, rules: RetrievalRules) -> None:
        self.rules = rules

    def perceive(
        self,
        frames: Sequence[FrameU8],
        route: tuple[Sequence[float], Sequence[float]] | None = None,
        frame_gap_s: float | None = None,
    ) -> Perception:
        """The case for ``frames`` (oldest first); ValueError for unusable frames.

        With an experience database, a confident answer's parameters are retrieved from it by
        the scene's features (``route``: the team's start and goal [m]; ``frame_gap_s``: the
        time from the first frame to the last [s], for movers' velocities); a fallback keeps
        the fallback case's row."""
        check_frames(frames)
        t0 = time.perf_counter()
        with self._model_lock:
            scene = self.backend.describe(list(frames))
        t1 = time.perf_counter()
        text = describe(scene)
        vector = self.embedder.encode([text])[0]
        t2 = time.perf_counter()
        index, rules = self.index, self.rules
        neighbours = index.search(vector, self.search_k)
        decision = decide(neighbours, scene, index.db, rules)
        case_id = decision.case_id
        try:
            params = index.db.get(case_id).params
        except KeyError:
            raise RuntimeError(f"the fallback case {case_id} is not in the case database") from None
        experience = features = None
        if self.experience_index is not None and decision.confident:
            features = features_of_scene(scene, route, frame_gap_s)
            query = self.embedder.encode([describe_features(features)])[0]
            experience = self.experience_index.retrieve(
                features, query, "blend" if self.blend else "nearest"
            )
            params = experience.params
        t3 = time.perf_counter()
        return Perception(
            case_id=case_id,
            params=params,
            description=text,
            scene=scene,
            decision=decision,
            backend=self.backend.name,
            frames=len(frames),
            timings_ms={
                "model": (t1 - t0) * 1e3,
                "embed": (t2 - t1) * 1e3,
                "search": (t3 - t2) * 1e3,
            },
            experience=experience,
            features=features,
        )

    def close(self) -> None:
        self.backend.close()


def rules_from(s: Settings) -> RetrievalRules:
    return RetrievalRules(
        max_distance=s.max_distance, min_margin=s.min_margin, fallback_case=s.fallback_case
    )


def set_torch_threads(n: int) -> None:
    """PyTorch's intra-op threads (0 leaves PyTorch's default)."""
    if n <= 0:
        return
    import torch

    torch.set_num_threads(n)


def summary(p: Perception) -> dict[str, Any]:
    """A JSON-able summary of an answer (for logs and the bridge)."""
    return {
        "case_id": p.case_id,
        "confident": p.confident,
        "distance": round(p.distance, 4),
        "nearest": p.decision.nearest_case_id,
        "counts": [p.scene.tall, p.scene.short, p.scene.moving],
    }
