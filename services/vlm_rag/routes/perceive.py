"""``POST /v1/perceive``: one or more top-down frames in, the case and its parameters out.

The frames come as the multipart file field ``image`` (repeated for several frames, oldest
first) or as the raw body (``image/png`` or ``image/jpeg``). Each must have the calibrated
camera's size, which is checked from the image headers before anything is decoded.

Then the request waits for one of ``max_in_flight`` slots (:mod:`services.vlm_rag.admission`):
past ``max_queue`` waiting, 503 ``overloaded`` with ``Retry-After`` at once (when the gate is
full as the request arrives, before its body is read, so a refusal costs next to nothing;
uvicorn discards the body and the connection stays usable). A request whose client has gone by
its turn is dropped, not computed. Decoding and the pipeline run on the thread pool, never on
the event loop; the answer carries the time of each stage (decode, model, embed, search, total;
the wait for a slot counts in total only), which the stage histogram also records.
"""

from __future__ import annotations

import math
import time
from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from services.vlm_rag.backends.base import BackendError
from services.vlm_rag.deps import (
    GuardedRoute,
    MetricsDep,
    PerceiverDep,
    SettingsDep,
    StateDep,
    frames_from_request,
)
from services.vlm_rag.errors import ApiError, ClientClosedError
from services.vlm_rag.images import ImageError, decode_image, probe_image
from services.vlm_rag.pipeline import Perception
from services.vlm_rag.schemas import PerceiveResponse
from services.vlm_rag.settings import Settings

router = APIRouter(tags=["perception"], route_class=GuardedRoute)

# the request body: the route reads it itself (multipart or raw), so it is declared here
_REQUEST_BODY: dict[str, Any] = {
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
}


def answer_of(p: Perception, decode_ms: float, total_ms: float) -> PerceiveResponse:
    """The response body of a perception, with the decode and total times added."""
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
        experience=None if p.experience is None else list(p.experience.experience_ids),
        experience_distance=None if p.experience is None else round(p.experience.distance, 4),
        blended=False if p.experience is None else p.experience.blended,
        features=p.features,
        timings_ms={
            "decode": round(decode_ms, 3),
            **{k: round(v, 3) for k, v in p.timings_ms.items()},
            "total": round(total_ms, 3),
        },
    )


def scene_context(
    request: Request,
) -> tuple[tuple[tuple[float, float], tuple[float, float]] | None, float | None]:
    """The optional query parameters that let the scene's features be measured: ``route``
    (``x0,y0,x1,y1``, the team's start and goal [m]) and ``frame_gap_s`` (the time from the
    first frame to the last [s]); ApiError 422 for a malformed one."""
    q = request.query_params
    route = None
    if "route" in q:
        try:
            xs = [float(v) for v in q["route"].split(",")]
        except ValueError:
            xs = []
        if len(xs) != 4 or not all(math.isfinite(x) and abs(x) < 1e4 for x in xs):
            raise ApiError(422, "bad_route", "route must be four finite numbers x0,y0,x1,y1 [m]")
        route = ((xs[0], xs[1]), (xs[2], xs[3]))
    gap = None
    if "frame_gap_s" in q:
        try:
            gap = float(q["frame_gap_s"])
        except ValueError:
            gap = math.nan
        if not 0.0 < gap <= 60.0:
            raise ApiError(422, "bad_frame_gap", "frame_gap_s must be a number in (0, 60] [s]")
    return route, gap


def check_sizes(parts: list[tuple[bytes, str | None]], settings: Settings) -> None:
    """Each frame's declared size against the calibrated camera's, from its header alone:
    ImageError for what is not an image, ApiError 422 ``wrong_image_size``."""
    cam = settings.calibration
    for i, (data, kind) in enumerate(parts):
        w, h = probe_image(data, kind, settings.max_pixels, f"image {i}")
        if (h, w) != (cam.height, cam.width):
            raise ApiError(
                422,
                "wrong_image_size",
                f"image {i} is {w}x{h}, the calibrated camera gives {cam.width}x{cam.height}",
            )


@router.post("/v1/perceive", response_model=PerceiveResponse, openapi_extra=_REQUEST_BODY)
async def perceive_route(
    request: Request,
    perceiver: PerceiverDep,
    settings: SettingsDep,
    metrics: MetricsDep,
    state: StateDep,
) -> PerceiveResponse:
    """The case and impedance parameters for one or more top-down frames."""
    t0 = time.perf_counter()
    state.admission.refuse_if_full()
    route, frame_gap_s = scene_context(request)
    parts = await frames_from_request(request, settings)
    try:
        await run_in_threadpool(check_sizes, parts, settings)
    except ImageError as exc:
        raise ApiError(exc.status, exc.code, str(exc)) from None
    before_wait = time.perf_counter() - t0

    def work() -> PerceiveResponse:
        t_start = time.perf_counter()
        cam = settings.calibration
        frames = []
        for i, (data, kind) in enumerate(parts):
            frame = decode_image(data, kind, settings.max_pixels, f"image {i}")
            if frame.shape[:2] != (cam.height, cam.width):
                raise ApiError(
                    422,
                    "wrong_image_size",
                    f"image {i} is {frame.shape[1]}x{frame.shape[0]}, the calibrated "
                    f"camera gives {cam.width}x{cam.height}",
                )
            frames.append(frame)
        decode_s = before_wait + time.perf_counter() - t_start
        result = perceiver.perceive(frames, route, frame_gap_s)
        total = (time.perf_counter() - t0) * 1e3
        answer = answer_of(result, decode_s * 1e3, total)
        for stage, ms in answer.timings_ms.items():
            metrics.stage.labels(stage, result.backend).observe(ms / 1e3)
        metrics.count_case(result.case_id, result.confident, result.backend)
        return answer

    async with state.admission.slot():
        if await request.is_disconnected():
            raise ClientClosedError("while its request waited (not computed)")
        try:
            return await run_in_threadpool(work)
        except ImageError as exc:
            raise ApiError(exc.status, exc.code, str(exc)) from None
        except BackendError as exc:
            raise ApiError(502, "backend_failed", str(exc)) from None
        except ValueError as exc:
            raise ApiError(422, "unusable_frames", str(exc)) from None
