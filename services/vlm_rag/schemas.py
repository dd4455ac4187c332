"""The request and response bodies of the perception service, as pydantic models.

These are the JSON shapes of the routes (and the component schemas of ``/openapi.json``); the
case bodies themselves (:class:`~services.vlm_rag.cases.Case`,
:class:`~services.vlm_rag.cases.CaseUpdate`) are the case database's own models.
"""

from __future__ import annotations

from pydantic import BaseModel

from services.vlm_rag.cases import Case, Params
from services.vlm_rag.experience import SceneFeatures
from services.vlm_rag.scene import Scene


class ErrorBody(BaseModel):
    code: str
    message: str


class ErrorResponse(BaseModel):
    error: ErrorBody


class PerceiveResponse(BaseModel):
    case_id: str
    params: Params
    # the text that was embedded (the canonical description of the scene)
    description: str
    scene: Scene
    # L2 distance to the nearest stored description
    distance: float
    confident: bool
    # the fallback case was returned because the answer is not confident
    fallback: bool
    # the case of the nearest description (differs from case_id on a fallback)
    nearest_case_id: str
    # why the answer is not confident ("" when it is)
    reason: str
    backend: str
    frames: int
    # per stage [ms]: decode, model, embed, search, total
    timings_ms: dict[str, float]
    # the experiences the parameters came from, nearest first (None: the case's Table I row)
    experience: list[str] | None = None
    # the distance to the nearest experience [scaled units] and whether the set is a blend
    experience_distance: float | None = None
    blended: bool = False
    # the scene's features the experience was retrieved by (docs/DESIGN.md, "Experiences")
    features: SceneFeatures | None = None


class CasesResponse(BaseModel):
    cases: list[Case]
    # earlier revisions of changed or deleted cases
    history: list[Case]


class Health(BaseModel):
    status: str


class Ready(BaseModel):
    ready: bool
    backend: str
    cases: int = 0
    descriptions: int = 0
    error: str = ""
