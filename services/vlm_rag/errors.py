"""The service's error type, its JSON error shape and the exception handlers that produce it.

Every error the service answers is ``{"error": {"code": ..., "message": ...}}``:

- :class:`ApiError`, raised by routes and dependencies, with its own status and code (a 401
  also carries ``WWW-Authenticate: Bearer``);
- Starlette's HTTP errors (unknown path 404 ``not_found``, wrong method 405
  ``method_not_allowed``, else ``http_error``);
- request validation, 422 ``invalid_request`` naming the first invalid field;
- a client that closed its connection before its answer (:class:`ClientClosedError`, or
  Starlette's ``ClientDisconnect`` while a body is read): one log line, and status 499
  (:data:`CLIENT_CLOSED`, nginx's "client closed request") in the metrics, never a 500;
- anything else, 500 ``internal_error``, logged with its traceback; the service keeps serving.

An answer given before the request's body was read whole (a refused token, a body too large or
too slow) says ``Connection: close``: uvicorn closes the connection instead of reading the rest.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from services.vlm_rag.schemas import ErrorResponse

logger = logging.getLogger(__name__)

# the status a request whose client has gone is counted under (no one receives it)
CLIENT_CLOSED = 499
# the header of an answer given before the body was read whole
CLOSE = {"Connection": "close"}


class ApiError(Exception):
    """An error answer: HTTP ``status``, a machine-readable ``code`` and a ``message``, with
    extra ``headers`` (``Retry-After``, ``Connection: close``)."""

    def __init__(
        self, status: int, code: str, message: str, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(message)
        self.status, self.code, self.message = status, code, message
        self.headers = dict(headers or {})


class ClientClosedError(Exception):
    """The client closed its connection before its answer; ``when`` says at which point."""

    def __init__(self, when: str) -> None:
        super().__init__(when)
        self.when = when


# the error answers every route may give, for the OpenAPI schema
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse},
    413: {"model": ErrorResponse},
    408: {"model": ErrorResponse},
    415: {"model": ErrorResponse},
    422: {"model": ErrorResponse},
    503: {"model": ErrorResponse},
}


def error_response(
    status: int, code: str, message: str, headers: dict[str, str] | None = None
) -> Any:
    """The JSON error answer."""
    return JSONResponse(
        {"error": {"code": code, "message": message}}, status_code=status, headers=headers
    )


async def api_error(request: Request, exc: ApiError) -> Any:
    headers = dict(exc.headers)
    if exc.status == 401:
        headers["WWW-Authenticate"] = "Bearer"
    return error_response(exc.status, exc.code, exc.message, headers or None)


async def client_closed(request: Request, exc: Exception) -> Any:
    """One line, no traceback: a client that leaves is not a fault of the service."""
    when = exc.when if isinstance(exc, ClientClosedError) else "while sending its body"
    logger.info("client closed the connection %s: %s %s", when, request.method, request.url.path)
    return error_response(
        CLIENT_CLOSED, "client_closed", f"the client closed the connection {when}"
    )


async def http_error(request: Request, exc: StarletteHTTPException) -> Any:
    code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
    return error_response(exc.status_code, code, str(exc.detail), getattr(exc, "headers", None))


async def validation_error(request: Request, exc: RequestValidationError) -> Any:
    first = exc.errors()[0] if exc.errors() else {}
    where = ".".join(str(x) for x in first.get("loc", ()))
    return error_response(422, "invalid_request", f"{where}: {first.get('msg', 'invalid request')}")


async def internal_error(request: Request, exc: Exception) -> Any:
    logger.exception("unhandled error on %s %s", request.method, request.url.path)
    return error_response(500, "internal_error", f"{type(exc).__name__}: the error is logged")


def install_error_handlers(app: FastAPI) -> None:
    """Answer every error of ``app`` in the JSON error shape."""
    app.add_exception_handler(ApiError, api_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, http_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(ClientClosedError, client_closed)
    app.add_exception_handler(ClientDisconnect, client_closed)
    app.add_exception_handler(Exception, internal_error)
