"""The routes' dependencies (``Annotated`` aliases) and the guards on what a request may send.

    def route(perceiver: PerceiverDep, settings: SettingsDep, metrics: MetricsDep) -> ...
    @router.put(..., dependencies=[Depends(require_admin)])

The settings, the state and the metrics are the app's own (``app.state``), so each app built by
:func:`~services.vlm_rag.app.create_app` serves its settings: a process reads its environment
once, through the cached :func:`services.vlm_rag.settings.get_settings`, when ``create_app`` is
given none. :data:`PerceiverDep` is the loaded pipeline, 503 while it is still loading.

The guards: the body is refused with 413 as soon as it grows past ``max_body_bytes`` (a declared
``Content-Length`` over it before reading), a multipart body may hold at most ``max_frames``
images, and case changes need the admin bearer token.
"""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.formparsers import MultiPartException

from services.vlm_rag.errors import ApiError
from services.vlm_rag.images import SUPPORTED, media_type
from services.vlm_rag.metrics import Metrics
from services.vlm_rag.pipeline import Perceiver
from services.vlm_rag.settings import Settings
from services.vlm_rag.state import ServiceState


# ------------------------------------------------------------------------- the app's own
async def get_state(request: Request) -> ServiceState:
    return request.app.state.service  # type: ignore[no-any-return]


StateDep = Annotated[ServiceState, Depends(get_state)]


async def get_app_settings(state: StateDep) -> Settings:
    return state.settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics  # type: ignore[no-any-return]


MetricsDep = Annotated[Metrics, Depends(get_metrics)]


async def get_perceiver(state: StateDep) -> Perceiver:
    """The loaded pipeline; 503 ``not_ready`` while the lifespan is still loading it."""
    return state.require()


PerceiverDep = Annotated[Perceiver, Depends(get_perceiver)]


# ---------------------------------------------------------------------------------- auth
_bearer = HTTPBearer(auto_error=False)


def require_admin(
    settings: SettingsDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Case changes need ``Authorization: Bearer <admin token>``; without a configured token
    they are disabled (403)."""
    token = settings.admin_token.get_secret_value() if settings.admin_token is not None else ""
    if not token:
        raise ApiError(
            403,
            "changes_disabled",
            "case changes are disabled: set SWARMVLM_PERCEPTION_ADMIN_TOKEN",
        )
    if creds is None or not secrets.compare_digest(creds.credentials.encode(), token.encode()):
        raise ApiError(401, "unauthorized", "a valid bearer token is required")


# --------------------------------------------------------------------------- the body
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
