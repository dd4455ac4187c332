"""The experience database queried from a layout's true scene (``--params oracle-experience``).

Retrieval from the truth, beside ``perceived`` (retrieval from what the camera shows), tells
retrieval's errors from perception's.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from services.vlm_rag.cases import Params
from services.vlm_rag.experience import (
    ExperienceDatabase,
    SceneFeatures,
    SeenObstacle,
    describe_features,
    features_of,
)


def true_features(scenario: Any) -> SceneFeatures:
    """The features of a layout as it is: true centres and kinds, movers' first-leg velocity."""
    movers = {m.obstacle: m for m in scenario.movers}
    seen = []
    for ob in scenario.obstacles2d():
        m = movers.get(ob.name)
        velocity = None
        if m is not None:
            a, b = np.asarray(m.path[0], dtype=float), np.asarray(m.path[1], dtype=float)
            d = b - a
            n = float(np.linalg.norm(d))
            velocity = tuple((m.speed * d / n).tolist()) if n > 1e-9 else (0.0, 0.0)
        xy = (float(ob.center_w[0]), float(ob.center_w[1]))
        if ob.kind == "tall":
            seen.append(SeenObstacle("tall", xy, m is not None, velocity))
        else:
            seen.append(SeenObstacle("short", xy, m is not None, velocity))
    start = (scenario.start.x, scenario.start.y)
    goal = (scenario.goal.x, scenario.goal.y)
    return features_of(seen, (start, goal))


@functools.lru_cache(maxsize=2)
def experience_index(path: str | None = None) -> Any:
    """The worker's experience index (MiniLM + FAISS), built on first use."""
    from services.vlm_rag.embedder import Embedder
    from services.vlm_rag.experience import ExperienceIndex, default_experience_path

    db = ExperienceDatabase.load(path or default_experience_path())
    embedder = Embedder.load()
    return ExperienceIndex.build(db, embedder), embedder


def oracle_experience(scenario: Any, path: str | None = None) -> tuple[str, Params]:
    """The set retrieval gives for the layout's true scene: (label, params)."""
    index, embedder = experience_index(path)
    f = true_features(scenario)
    vector = embedder.encode([describe_features(f)])[0]
    answer = index.retrieve(f, vector)
    return answer.label, answer.params
