"""The perception service: the FastAPI app over the VLM-RAG pipeline, and its lifespan.

    swarmvlm serve --backend detector --port 8080
    curl -s -F image=@docs/frames/case2_good.png http://127.0.0.1:8080/v1/perceive
    curl -s --data-binary @frame.png -H 'Content-Type: image/png' http://127.0.0.1:8080/v1/perceive

Routes (:mod:`services.vlm_rag.routes`):

- ``POST /v1/perceive``: one or more frames of the same view, oldest first, as the multipart file
  field ``image`` (repeated for several frames) or as the raw body (``image/png`` or
  ``image/jpeg``); the answer is the case, its parameters, the scene, the description that was
  embedded, the distance, whether it is confident, the backend and the time of each stage.
- ``GET /v1/cases``, ``GET /v1/cases/{id}``; ``PUT`` and ``DELETE /v1/cases/{id}`` with
  ``Authorization: Bearer <admin token>``: validated, the old revision kept, the file written
  atomically, the index rebuilt and swapped in without dropping requests in flight.
- ``GET /healthz`` (the process is up), ``GET /readyz`` (backend, embedder and index loaded),
  ``GET /metrics`` (Prometheus).

The backend, MiniLM and the index load in the lifespan, on a thread of their own, never at
import: the process answers ``/healthz`` at once and ``/readyz`` (and ``/v1/perceive``) with 503
until they are in. Every error is JSON ``{"error": {"code": ..., "message": ...}}``
(:mod:`services.vlm_rag.errors`); the service keeps serving.

Under load and abuse: every body has a limit and a deadline, the case routes check the token
before reading theirs, a frame's declared size is checked before it is decoded, perceive work is
bounded (``max_in_flight`` at work, ``max_queue`` waiting, 503 with ``Retry-After`` past them),
every metric label takes a bounded set of values, and the case history is bounded
(docs/SECURITY.md, "Limits").

The rest of the service: :mod:`~services.vlm_rag.deps` (the routes' dependencies and request
guards), :mod:`~services.vlm_rag.schemas` (the bodies), :mod:`~services.vlm_rag.state` (what is
loaded), :mod:`~services.vlm_rag.metrics` (Prometheus).
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services.vlm_rag.deps import frames_from_request, read_body_limited, require_admin
from services.vlm_rag.errors import ERROR_RESPONSES, ApiError, install_error_handlers
from services.vlm_rag.metrics import Metrics, MetricsMiddleware
from services.vlm_rag.routes import cases, health, perceive
from services.vlm_rag.schemas import (
    CasesResponse,
    ErrorBody,
    ErrorResponse,
    Health,
    PerceiveResponse,
    Ready,
)
from services.vlm_rag.settings import Settings, get_settings
from services.vlm_rag.state import PerceiverFactory, ServiceState, default_factory, load_database

# the service's names, importable from here; each is defined in one of the modules above
__all__ = [
    "ApiError",
    "CasesResponse",
    "ErrorBody",
    "ErrorResponse",
    "Health",
    "Metrics",
    "PerceiveResponse",
    "PerceiverFactory",
    "Ready",
    "ServiceState",
    "create_app",
    "default_factory",
    "frames_from_request",
    "lifespan",
    "load_database",
    "read_body_limited",
    "require_admin",
]

logger = logging.getLogger(__name__)

# how long shutting down waits for a load still running [s]
LOAD_WAIT_S = 30.0


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Load the pipeline on a thread of its own; on shutdown wait for it and release it."""
    state: ServiceState = app.state.service
    s = state.settings
    logger.info(
        "perception service: backend=%s cases=%s max_body=%d max_frames=%d max_in_flight=%d "
        "max_queue=%d torch_threads=%d",
        s.backend,
        s.cases_path,
        s.max_body_bytes,
        s.max_frames,
        s.max_in_flight,
        s.max_queue,
        s.torch_threads,
    )
    loader = threading.Thread(target=state.load, name="perception-load", daemon=True)
    loader.start()
    try:
        yield
    finally:
        await asyncio.get_running_loop().run_in_executor(None, state.loaded.wait, LOAD_WAIT_S)
        if state.perceiver is not None:
            state.perceiver.close()


def create_app(
    settings: Settings | None = None, perceiver_factory: PerceiverFactory | None = None
) -> FastAPI:
    """The service for ``settings`` (default: the environment's). ``perceiver_factory`` builds
    the pipeline from the settings and the case database (default: :meth:`Perceiver.create`)."""
    s = settings or get_settings()
    app = FastAPI(
        title="SwarmVLM perception",
        version="1.0.0",
        summary="Top-down frames in, a case and impedance parameters out.",
        lifespan=lifespan,
        responses=ERROR_RESPONSES,
    )
    state = ServiceState(s, perceiver_factory or default_factory)
    metrics = Metrics()
    metrics.watch(lambda: state.admission.running, lambda: state.admission.waiting)
    app.state.service = state
    app.state.metrics = metrics
    install_error_handlers(app)
    app.add_middleware(MetricsMiddleware)
    app.include_router(perceive.router)
    app.include_router(cases.router)
    app.include_router(health.router)
    return app
