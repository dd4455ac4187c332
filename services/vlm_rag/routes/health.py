"""The operations routes: ``GET /healthz`` (the process is up), ``GET /readyz`` (the backend,
the embedder and the index are loaded; 503 until they are) and ``GET /metrics`` (Prometheus)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.vlm_rag.deps import GuardedRoute, MetricsDep, StateDep
from services.vlm_rag.schemas import Health, Ready

router = APIRouter(tags=["operations"], route_class=GuardedRoute)


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """The process is up."""
    return Health(status="ok")


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
def readyz(state: StateDep) -> Any:
    """The backend, the embedder and the index are loaded."""
    p = state.perceiver
    if p is None:
        body = Ready(ready=False, backend=state.settings.backend, error=state.error or "loading")
        return JSONResponse(body.model_dump(), status_code=503)
    return Ready(
        ready=True, backend=p.backend.name, cases=len(p.db.cases), descriptions=p.index.size
    )


@router.get("/metrics", response_class=Response)
def metrics_route(metrics: MetricsDep) -> Response:
    """Prometheus metrics."""
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
