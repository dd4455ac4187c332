"""The perception service: FastAPI over the VLM-RAG pipeline.

    swarmvlm serve --backend detector --port 8080
    curl -s -F image=@docs/frames/case2_good.png http://127.0.0.1:8080/v1/perceive
    curl -s --data-binary @frame.png -H 'Content-Type: image/png' http://127.0.0.1:8080/v1/perceive

Routes:

- ``POST /v1/perceive``: one or more frames of the same view, oldest first, as the multipart file
  field ``image`` (repeated for several frames) or as the raw body (``image/png`` or
  ``image/jpeg``); the answer is the case, its parameters, the scene, the description that was
  embedded, the distance, whether it is confident, the backend and the time of each stage.
- ``GET /v1/cases``, ``GET /v1/cases/{id}``; ``PUT`` and ``DELETE /v1/cases/{id}`` with
  ``Authorization: Bearer <admin token>``: validated, the old revision kept, the file written
  atomically, the index rebuilt and swapped in without dropping requests in flight.
- ``GET /healthz`` (the process is up), ``GET /readyz`` (backend, embedder and index loaded),
  ``GET /metrics`` (Prometheus).

The backend, MiniLM and the index load in the lifespan, on a thread of their own: the process
answers ``/healthz`` at once and ``/readyz`` (and ``/v1/perceive``) with 503 until they are in.
Every error is JSON ``{"error": {"code": ..., "message": ...}}``; the service keeps serving.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException

from services.vlm_rag.backends.base import BackendError
from services.vlm_rag.cases import Case, CaseDatabase, CaseError, CaseUpdate, Params
from services.vlm_rag.images import SUPPORTED, ImageError, decode_image, media_type
from services.vlm_rag.pipeline import Perceiver, Perception
from services.vlm_rag.scene import Scene
from services.vlm_rag.settings import Settings, get_settings

logger = logging.getLogger(__name__)

PerceiverFactory = Callable[[Settings, CaseDatabase], Perceiver]


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(message)
        self.status, self.code, self.message = status, code, message


# ------------------------------------------------------------------------------- models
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


# ------------------------------------------------------------------------------ state
class ServiceState:
    """What the lifespan loads, and the lock that orders changes to the case database."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.perceiver: Perceiver | None = None
        self.error = ""
        self.loaded = threading.Event()
        self.db_lock = threading.Lock()

    def require(self) -> Perceiver:
        if self.perceiver is None:
            raise ApiError(
                503,
                "not_ready",
                f"the service is still loading ({self.error})"
                if self.error
                else "the service is still loading its model and index",
            )
        return self.perceiver


def default_factory(settings: Settings, db: CaseDatabase) -> Perceiver:
    return Perceiver.create(settings=settings, db=db)


def load_database(settings: Settings) -> CaseDatabase:
    """The service's case database, copied from the seed database on first start."""
    path = settings.cases_path
    if not path.exists():
        db = CaseDatabase.load(settings.seed_cases_path)
        db.save(path)
        logger.info("case database %s created from %s", path, settings.seed_cases_path)
        return db
    return CaseDatabase.load(path)


# ----------------------------------------------------------------------------- metrics
class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "swarmvlm_http_requests",
            "HTTP requests by route, method, status and backend.",
            ["route", "method", "status", "backend"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "swarmvlm_http_request_seconds",
            "HTTP request latency by route, method and backend [s].",
            ["route", "method", "backend"],
            buckets=(0.005, 0.01, 0.02, 0.04, 0.06, 0.1, 0.2, 0.5, 1.0, 2.5, 5.0, 10.0),
            registry=self.registry,
        )
        self.stage = Histogram(
            "swarmvlm_perceive_stage_seconds",
            "Time of each perceive stage [s].",
            ["stage", "backend"],
            buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.5, 2.0, 10.0),
            registry=self.registry,
        )
        self.cases = Counter(
            "swarmvlm_perceive_cases",
            "Cases returned by perceive, and whether confident.",
            ["case_id", "confident", "backend"],
            registry=self.registry,
        )


# ------------------------------------------------------------------------------ helpers
def _error(status: int, code: str, message: str, headers: dict[str, str] | None = None) -> Any:
    return JSONResponse(
        {"error": {"code": code, "message": message}}, status_code=status, headers=headers
    )


async def read_body_limited(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it grows past ``limit`` bytes (a declared
    Content-Length over the limit is refused before reading)."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            if int(declared) > limit:
                raise ApiError(413, "body_too_large", f"the body is {declared} bytes, over {limit}")
        except ValueError:
            raise ApiError(400, "bad_content_length", "Content-Length is not a number") from None
    chunks: list[bytes] = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise ApiError(413, "body_too_large", f"the body is over the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def frames_from_request(request: Request, s: Settings) -> list[tuple[bytes, str | None]]:
    """The image parts of a perceive request, ``(bytes, content type)`` each, in order."""
    kind = media_type(request.headers.get("content-type"))
    if kind != "multipart/form-data" and kind not in SUPPORTED:
        raise ApiError(
            415,
            "unsupported_media_type",
            f"Content-Type {kind or '(none)'!r}: send multipart/form-data with file field "
            "'image', or the raw image as image/png or image/jpeg",
        )
    body = await read_body_limited(request, s.max_body_bytes)
    if not body:
        raise ApiError(400, "empty_body", "the request body is empty: send an image")
    if kind in SUPPORTED:
        return [(body, kind)]

    async def replay() -> dict[str, Any]:
        return {"type": "http.request", "body": body, "more_body": False}

    replayed = Request(request.scope, replay)
    try:
        form = await replayed.form(max_files=s.max_frames + 1, max_fields=64)
    except MultiPartException as exc:
        raise ApiError(400, "bad_multipart", f"malformed multipart body: {exc.message}") from None
    except (ValueError, KeyError, AssertionError) as exc:
        raise ApiError(400, "bad_multipart", f"malformed multipart body: {exc}") from None
    try:
        parts = form.getlist("image")
        out = []
        for part in parts:
            if isinstance(part, str):
                raise ApiError(400, "bad_multipart", "field 'image' must be a file, not text")
            out.append((await part.read(), part.content_type))
    finally:
        await form.close()
    if not out:
        raise ApiError(400, "no_image", "the multipart body has no file field 'image'")
    if len(out) > s.max_frames:
        raise ApiError(
            422, "too_many_frames", f"{len(out)} frames sent, at most {s.max_frames} allowed"
        )
    return out


def _answer(p: Perception, decode_ms: float, total_ms: float) -> PerceiveResponse:
    d = p.decision
    return PerceiveResponse(
        case_id=p.case_id,
        params=p.params,
        description=p.description,
        scene=p.scene,
        distance=d.distance,
        confident=d.confident,
        fallback=d.fallback,
        nearest_case_id=d.nearest_case_id,
        reason=d.reason,
        backend=p.backend,
        frames=p.frames,
        timings_ms={
            "decode": round(decode_ms, 3),
            **{k: round(v, 3) for k, v in p.timings_ms.items()},
            "total": round(total_ms, 3),
        },
    )


_bearer = HTTPBearer(auto_error=False)


def require_admin(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Case changes need ``Authorization: Bearer <admin token>``; without a configured token
    they are disabled (403)."""
    s: Settings = request.app.state.service.settings
    token = s.admin_token.get_secret_value() if s.admin_token is not None else ""
    if not token:
        raise ApiError(
            403,
            "changes_disabled",
            "case changes are disabled: set SWARMVLM_PERCEPTION_ADMIN_TOKEN",
        )
    if creds is None or not secrets.compare_digest(creds.credentials.encode(), token.encode()):
        raise ApiError(401, "unauthorized", "a valid bearer token is required")


# ----------------------------------------------------------------------------- the app
def create_app(
    settings: Settings | None = None, perceiver_factory: PerceiverFactory | None = None
) -> FastAPI:
    """The service for ``settings`` (default: the environment's). ``perceiver_factory`` builds
    the pipeline from the settings and the case database (default: :meth:`Perceiver.create`)."""
    s = settings or get_settings()
    factory = perceiver_factory or default_factory
    state = ServiceState(s)
    metrics = Metrics()

    def load() -> None:
        try:
            db = load_database(s)
            state.perceiver = factory(s, db)
            logger.info(
                "perception ready: backend %s, %d cases, %d descriptions",
                state.perceiver.backend.name,
                len(db.cases),
                state.perceiver.index.size,
            )
        except Exception as exc:
            state.error = f"{type(exc).__name__}: {exc}"
            logger.exception("perception failed to load")
        finally:
            state.loaded.set()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        logger.info(
            "perception service: backend=%s cases=%s max_body=%d max_frames=%d",
            s.backend,
            s.cases_path,
            s.max_body_bytes,
            s.max_frames,
        )
        loader = threading.Thread(target=load, name="perception-load", daemon=True)
        loader.start()
        try:
            yield
        finally:
            await asyncio.get_running_loop().run_in_executor(None, state.loaded.wait, 30.0)
            if state.perceiver is not None:
                state.perceiver.close()

    app = FastAPI(
        title="SwarmVLM perception",
        version="1.0.0",
        summary="Top-down frames in, a case and impedance parameters out.",
        lifespan=lifespan,
        responses={
            400: {"model": ErrorResponse},
            413: {"model": ErrorResponse},
            415: {"model": ErrorResponse},
            422: {"model": ErrorResponse},
            503: {"model": ErrorResponse},
        },
    )
    app.state.service = state
    app.state.metrics = metrics

    # ------------------------------------------------------------------ errors
    @app.exception_handler(ApiError)
    async def api_error(request: Request, exc: ApiError) -> Any:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return _error(exc.status, exc.code, exc.message, headers)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Any:
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return _error(exc.status_code, code, str(exc.detail), getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> Any:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(x) for x in first.get("loc", ()))
        return _error(422, "invalid_request", f"{where}: {first.get('msg', 'invalid request')}")

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> Any:
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        return _error(500, "internal_error", f"{type(exc).__name__}: the error is logged")

    # ----------------------------------------------------------------- metrics
    @app.middleware("http")
    async def record(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Any:
        t0 = time.perf_counter()
        status = 500
        try:
            response = await call_next(request)
            status = response.status_code
            return response
        finally:
            route = request.scope.get("route")
            path = getattr(route, "path", "unmatched")
            backend = state.perceiver.backend.name if state.perceiver is not None else s.backend
            metrics.requests.labels(path, request.method, str(status), backend).inc()
            metrics.latency.labels(path, request.method, backend).observe(time.perf_counter() - t0)

    # -------------------------------------------------------------- perception
    perceive = APIRouter(tags=["perception"])

    @perceive.post(
        "/v1/perceive",
        response_model=PerceiveResponse,
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {
                    "multipart/form-data": {
                        "schema": {
                            "type": "object",
                            "required": ["image"],
                            "properties": {
                                "image": {
                                    "type": "array",
                                    "items": {"type": "string", "format": "binary"},
                                    "description": "frames of the same view, oldest first",
                                }
                            },
                        }
                    },
                    "image/png": {"schema": {"type": "string", "format": "binary"}},
                    "image/jpeg": {"schema": {"type": "string", "format": "binary"}},
                },
            }
        },
    )
    async def perceive_route(request: Request) -> PerceiveResponse:
        """The case and impedance parameters for one or more top-down frames."""
        t0 = time.perf_counter()
        perceiver = state.require()
        parts = await frames_from_request(request, s)

        def work() -> PerceiveResponse:
            cam = s.calibration
            frames = []
            for i, (data, kind) in enumerate(parts):
                frame = decode_image(data, kind, s.max_pixels, f"image {i}")
                if frame.shape[:2] != (cam.height, cam.width):
                    raise ApiError(
                        422,
                        "wrong_image_size",
                        f"image {i} is {frame.shape[1]}x{frame.shape[0]}, the calibrated "
                        f"camera gives {cam.width}x{cam.height}",
                    )
                frames.append(frame)
            t1 = time.perf_counter()
            result = perceiver.perceive(frames)
            total = (time.perf_counter() - t0) * 1e3
            answer = _answer(result, (t1 - t0) * 1e3, total)
            for stage, ms in answer.timings_ms.items():
                metrics.stage.labels(stage, result.backend).observe(ms / 1e3)
            metrics.cases.labels(
                result.case_id, str(result.confident).lower(), result.backend
            ).inc()
            return answer

        try:
            return await run_in_threadpool(work)
        except ImageError as exc:
            raise ApiError(exc.status, exc.code, str(exc)) from None
        except BackendError as exc:
            raise ApiError(502, "backend_failed", str(exc)) from None
        except ValueError as exc:
            raise ApiError(422, "unusable_frames", str(exc)) from None

    # ------------------------------------------------------------------- cases
    cases = APIRouter(tags=["cases"])

    @cases.get("/v1/cases", response_model=CasesResponse)
    def list_cases() -> CasesResponse:
        """Every stored case and the earlier revisions."""
        db = state.require().db
        return CasesResponse(cases=db.cases, history=db.history)

    @cases.get("/v1/cases/{case_id}", response_model=Case)
    def get_case(case_id: str) -> Case:
        try:
            return state.require().db.get(case_id)
        except KeyError:
            raise ApiError(404, "unknown_case", f"no case {case_id!r}") from None

    def _commit(change: Callable[[CaseDatabase], CaseDatabase]) -> CaseDatabase:
        perceiver = state.require()
        with state.db_lock:
            new = change(perceiver.db)
            new.save(s.cases_path)  # atomic: temp file, fsync, rename
            perceiver.replace_database(new)
            return new

    @cases.put("/v1/cases/{case_id}", response_model=Case, dependencies=[Depends(require_admin)])
    def put_case(case_id: str, update: CaseUpdate) -> Case:
        """Create or replace a case; the replaced revision is kept in the history."""

        def change(db: CaseDatabase) -> CaseDatabase:
            return db.upsert(case_id, update)

        try:
            return _commit(change).get(case_id)
        except CaseError as exc:
            raise ApiError(422, "invalid_case", str(exc)) from None

    @cases.delete(
        "/v1/cases/{case_id}",
        status_code=204,
        response_class=Response,
        dependencies=[Depends(require_admin)],
    )
    def delete_case(case_id: str) -> Response:
        """Delete a case (kept in the history); the fallback case cannot be deleted."""

        def change(db: CaseDatabase) -> CaseDatabase:
            return db.delete(case_id, frozenset({s.fallback_case}))

        try:
            _commit(change)
        except KeyError:
            raise ApiError(404, "unknown_case", f"no case {case_id!r}") from None
        except CaseError as exc:
            raise ApiError(409, "case_protected", str(exc)) from None
        return Response(status_code=204)

    # -------------------------------------------------------------------- ops
    ops = APIRouter(tags=["operations"])

    @ops.get("/healthz", response_model=Health)
    def healthz() -> Health:
        """The process is up."""
        return Health(status="ok")

    @ops.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
    def readyz() -> Any:
        """The backend, the embedder and the index are loaded."""
        p = state.perceiver
        if p is None:
            body = Ready(ready=False, backend=s.backend, error=state.error or "loading")
            return JSONResponse(body.model_dump(), status_code=503)
        return Ready(
            ready=True, backend=p.backend.name, cases=len(p.db.cases), descriptions=p.index.size
        )

    @ops.get("/metrics", response_class=Response)
    def metrics_route() -> Response:
        """Prometheus metrics."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.include_router(perceive)
    app.include_router(cases)
    app.include_router(ops)
    return app
