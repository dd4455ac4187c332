"""Choosing a case from the nearest stored descriptions, and saying how sure the choice is.

    decision = decide(neighbours, scene, db, RetrievalRules())

Pure numpy-free logic over what the index returned. The nearest description's case is chosen;
the answer is *confident* unless one of three things holds:

1. ``distance`` (L2 between the embedding of the scene's description and the nearest stored
   one) is over ``max_distance``: the scene is unlike anything stored;
2. the nearest description of a *different* case is within ``min_margin`` of the nearest one:
   too close to call;
3. the chosen case's layout contradicts the counts in ``scene`` (for example two tall obstacles
   seen, a one-tall case retrieved).

When it is not confident, the configured fallback case is returned instead, and the decision
says so (``fallback``), with the case that was nearest and the reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from services.vlm_rag.cases import CaseDatabase
from services.vlm_rag.scene import Scene


@dataclass(frozen=True)
class RetrievalRules:
    # the largest L2 distance to the nearest stored description that still counts as a match;
    # a description in the template lies at ~0 from its stored twin, and stored descriptions of
    # different cases lie 0.029 or more apart (tests/test_service.py measures it)
    max_distance: float = 0.02
    # the nearest description of another case must be at least this much farther [L2]
    min_margin: float = 0.01
    # the case returned when the answer is not confident
    fallback_case: str = "III"


@dataclass(frozen=True)
class Decision:
    case_id: str
    # L2 distance to the nearest stored description
    distance: float
    confident: bool
    # the fallback case was returned instead of the nearest
    fallback: bool
    # the case of the nearest description
    nearest_case_id: str
    # the nearest description of another case, and its distance (None if there is none)
    runner_up_case_id: str | None
    runner_up_distance: float | None
    # why the answer is not confident ("" when it is)
    reason: str


def decide(
    neighbours: Sequence[tuple[str, float]],
    scene: Scene,
    db: CaseDatabase,
    rules: RetrievalRules,
) -> Decision:
    """The case for ``scene`` from ``neighbours``, ``(case_id, L2 distance)`` nearest first."""
    if not neighbours:
        raise ValueError("the index returned no neighbours")
    nearest_id, distance = neighbours[0]
    runner = next(((cid, d) for cid, d in neighbours[1:] if cid != nearest_id), None)
    reasons = []
    if distance > rules.max_distance:
        reasons.append(
            f"nearest description is {distance:.3f} away (limit {rules.max_distance:.3f})"
        )
    if runner is not None and runner[1] - distance < rules.min_margin:
        reasons.append(
            f"cases {nearest_id} and {runner[0]} are too close to call "
            f"({distance:.3f} vs {runner[1]:.3f})"
        )
    try:
        layout = db.get(nearest_id).layout
        if not layout.admits_scene(scene):
            reasons.append(
                f"case {nearest_id}'s layout contradicts the scene "
                f"(tall {scene.tall}, short {scene.short}, moving {scene.moving})"
            )
    except KeyError:
        reasons.append(f"case {nearest_id} is no longer in the database")
    confident = not reasons
    return Decision(
        case_id=nearest_id if confident else rules.fallback_case,
        distance=distance,
        confident=confident,
        fallback=not confident,
        nearest_case_id=nearest_id,
        runner_up_case_id=None if runner is None else runner[0],
        runner_up_distance=None if runner is None else runner[1],
        reason="; ".join(reasons),
    )
