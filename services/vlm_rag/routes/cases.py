"""``/v1/cases``: read the case database; change it with the admin token.

``GET /v1/cases`` lists every case and the earlier revisions, ``GET /v1/cases/{case_id}`` one
case. ``PUT`` creates or replaces a case and ``DELETE`` removes one (never the fallback case);
both need ``Authorization: Bearer <admin token>``, checked before the body is read, and a
``PUT`` body is at most ``max_case_body_bytes``. A change is validated, the old revision is
kept in the history (at most ``history_per_case`` revisions of each case and ``max_history``
in all; at most ``max_cases`` cases), the file is written atomically and the index is rebuilt
and swapped in without dropping requests in flight; changes are applied one at a time.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter, Depends, Response

from services.vlm_rag.cases import Case, CaseDatabase, CaseError, CaseUpdate
from services.vlm_rag.deps import GuardedRoute, PerceiverDep, StateDep, require_admin
from services.vlm_rag.errors import ApiError
from services.vlm_rag.schemas import CasesResponse
from services.vlm_rag.settings import case_bounds
from services.vlm_rag.state import ServiceState

router = APIRouter(tags=["cases"], route_class=GuardedRoute)


def unknown(case_id: str) -> ApiError:
    shown = case_id if len(case_id) <= 64 else case_id[:64] + "..."
    return ApiError(404, "unknown_case", f"no case {shown!r}")


def commit(state: ServiceState, change: Callable[[CaseDatabase], CaseDatabase]) -> CaseDatabase:
    """Apply ``change`` to the database, save it and swap it (and its index) into the pipeline."""
    perceiver = state.require()
    with state.db_lock:
        new = change(perceiver.db)
        new.save(state.settings.cases_path)  # atomic: temp file, fsync, rename
        perceiver.replace_database(new)
        return new


@router.get("/v1/cases", response_model=CasesResponse)
def list_cases(perceiver: PerceiverDep) -> CasesResponse:
    """Every stored case and the earlier revisions."""
    db = perceiver.db
    return CasesResponse(cases=db.cases, history=db.history)


@router.get("/v1/cases/{case_id}", response_model=Case)
def get_case(case_id: str, perceiver: PerceiverDep) -> Case:
    try:
        return perceiver.db.get(case_id)
    except KeyError:
        raise unknown(case_id) from None


# the token is checked (401) before the body is read, the body validated (422) before readiness
# is checked (503): the route depends on the state, not the pipeline
@router.put("/v1/cases/{case_id}", response_model=Case, dependencies=[Depends(require_admin)])
def put_case(case_id: str, update: CaseUpdate, state: StateDep) -> Case:
    """Create or replace a case; the replaced revision is kept in the history."""

    def change(db: CaseDatabase) -> CaseDatabase:
        return db.upsert(case_id, update, case_bounds(state.settings))

    try:
        return commit(state, change).get(case_id)
    except CaseError as exc:
        raise ApiError(422, "invalid_case", str(exc)) from None


@router.delete(
    "/v1/cases/{case_id}",
    status_code=204,
    response_class=Response,
    dependencies=[Depends(require_admin)],
)
def delete_case(case_id: str, state: StateDep) -> Response:
    """Delete a case (kept in the history); the fallback case cannot be deleted."""

    s = state.settings

    def change(db: CaseDatabase) -> CaseDatabase:
        return db.delete(case_id, frozenset({s.fallback_case}), case_bounds(s))

    try:
        commit(state, change)
    except KeyError:
        raise unknown(case_id) from None
    except CaseError as exc:
        raise ApiError(409, "case_protected", str(exc)) from None
    return Response(status_code=204)
