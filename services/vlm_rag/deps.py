"""The routes' dependencies (``Annotated`` aliases) and the guards on what a request may send.

    def route(perceiver: PerceiverDep, settings: SettingsDep, metrics: MetricsDep) -> ...
    @router.put(..., dependencies=[Depends(require_admin)])

The settings, the state and the metrics are the app's own (``app.state``), so each app built by
:func:`~services.vlm_rag.app.create_app` serves its settings: a process reads its environment
once, through the cached :func:`services.vlm_rag.settings.get_settings`, when ``create_app`` is
given none. :data:`PerceiverDep` is the loaded pipeline, 503 while it is still loading.

The guards: a body is refused with 413 as soon as it grows past its route's limit (a declared
``Content-Length`` over it before reading): ``max_body_bytes`` for ``POST /v1/perceive``,
``max_case_body_bytes`` for ``PUT /v1/cases/{id}``, none at all for the routes that take no
body. The whole body must arrive within ``body_timeout_s`` (408 otherwise); a client that leaves
while sending it is :class:`~services.vlm_rag.errors.ClientClosedError`. A multipart body may
hold at most ``max_frames`` images, and case changes need the admin bearer token, checked before
their body is read. :class:`GuardedRoute`, the route class of every router, applies the guards that
come before FastAPI reads a body.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Coroutine
from typing import Annotated, Any

import anyio
from fastapi import Depends, Request, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.formparsers import MultiPartException
from starlette.requests import ClientDisconnect

from services.vlm_rag.errors import CLOSE, ApiError, ClientClosedError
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


def check_admin(settings: Settings, authorization: str | None, close: bool = False) -> None:
    """403 when case changes are disabled, 401 unless ``authorization`` is
    ``Bearer <admin token>`` (compared in constant time). ``close``: the body is still unread,
    so the answer closes the connection."""
    headers = CLOSE if close else None
    token = settings.admin_token.get_secret_value() if settings.admin_token is not None else ""
    if not token:
        raise ApiError(
            403,
            "changes_disabled",
            "case changes are disabled: set SWARMVLM_PERCEPTION_ADMIN_TOKEN",
            headers,
        )
    scheme, _, given = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(
        given.strip().encode(), token.encode()
    ):
        raise ApiError(401, "unauthorized", "a valid bearer token is required", headers)


def require_admin(
    settings: SettingsDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Case changes need ``Authorization: Bearer <admin token>``; without a configured token
    they are disabled (403). :class:`GuardedRoute` checks the same before reading the body."""
    check_admin(settings, f"Bearer {creds.credentials}" if creds is not None else None)


# --------------------------------------------------------------------------- the body
def declared_length(request: Request) -> int | None:
    """The request's ``Content-Length`` (None without one); 400 if it is not a number."""
    declared = request.headers.get("content-length")
    if declared is None:
        return None
    try:
        return int(declared)
    except ValueError:
        raise ApiError(400, "bad_content_length", "Content-Length is not a number") from None


async def read_body_limited(request: Request, limit: int, timeout_s: float | None = None) -> bytes:
    """The request body, refused with 413 as soon as it grows past ``limit`` bytes (a declared
    Content-Length over the limit is refused before reading), and with 408 if it has not
    arrived whole ``timeout_s`` after the reading began; :class:`ClientClosedError` if the client
    leaves first. Both refusals close the connection."""
    declared = declared_length(request)
    if declared is not None and declared > limit:
        raise ApiError(413, "body_too_large", f"the body is {declared} bytes, over {limit}", CLOSE)
    chunks: list[bytes] = []
    total = 0
    try:
        with anyio.fail_after(timeout_s):
            async for chunk in request.stream():
                total += len(chunk)
                if total > limit:
                    raise ApiError(
                        413, "body_too_large", f"the body is over the limit of {limit} bytes", CLOSE
                    )
                chunks.append(chunk)
    except TimeoutError:
        raise ApiError(
            408,
            "body_timeout",
            f"the body did not arrive within {timeout_s:g} s ({total} bytes came)",
            CLOSE,
        ) from None
    except ClientDisconnect:
        raise ClientClosedError(f"while sending its body ({total} bytes came)") from None
    return b"".join(chunks)


def replayed(request: Request, body: bytes) -> Request:
    """A request over the same scope whose body is ``body``, already read."""

    async def replay() -> dict[str, Any]:
        return {"type": "http.request", "body": body, "more_body": False}

    return Request(request.scope, replay)


class GuardedRoute(APIRoute):
    """A route whose guards run before FastAPI reads the body: the admin token of a route that
    depends on :func:`require_admin`; the body limit, ``max_case_body_bytes`` with the
    ``body_timeout_s`` deadline for a route with a body FastAPI parses; and no body at all for a
    route that takes none. A route that reads its own body (``POST /v1/perceive``, its body
    declared in ``openapi_extra``) applies its own limit."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        admin = any(d.dependency is require_admin for d in self.dependencies)
        parses_body = self.body_field is not None
        own_body = "requestBody" in (self.openapi_extra or {})

        async def guarded(request: Request) -> Response:
            settings: Settings = request.app.state.service.settings
            declared = declared_length(request)
            has_body = bool(declared) or "transfer-encoding" in request.headers
            if admin:
                check_admin(settings, request.headers.get("authorization"), close=has_body)
            if parses_body:
                body = await read_body_limited(
                    request, settings.max_case_body_bytes, settings.body_timeout_s
                )
                return await handler(replayed(request, body))
            if has_body and not own_body:
                raise ApiError(413, "body_too_large", f"{request.method} takes no body", CLOSE)
            return await handler(request)

        return guarded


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
    body = await read_body_limited(request, s.max_body_bytes, s.body_timeout_s)
    if not body:
        raise ApiError(400, "empty_body", "the request body is empty: send an image")
    if kind in SUPPORTED:
        return [(body, kind)]
    try:
        form = await replayed(request, body).form(max_files=s.max_frames + 1, max_fields=64)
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
