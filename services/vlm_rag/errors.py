"""The service's error type, its JSON error shape and the exception handlers that produce it.

Every error the service answers is ``{"error": {"code": ..., "message": ...}}``:

- :class:`ApiError`, raised by routes and dependencies, with its own status and code (a 401
  also carries ``WWW-Authenticate: Bearer``);
- Starlette's HTTP errors (unknown path 404 ``not_found``, wrong method 405
  ``method_not_allowed``, else ``http_error``);
- request validation, 422 ``invalid_request`` naming the first invalid field;
- anything else, 500 ``internal_error``, logged with its traceback; the service keeps serving.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.vlm_rag.schemas import ErrorResponse

logger = logging.getLogger(__name__)


class ApiError(Exception):
    """An error answer: HTTP ``status``, a machine-readable ``code`` and a ``message``."""

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(message)
        self.status, self.code, self.message = status, code, message


# the error answers every route may give, for the OpenAPI schema
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse},
    413: {"model": ErrorResponse},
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
    headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
    return error_response(exc.status, exc.code, exc.message, headers)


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
    app.add_exception_handler(Exception, internal_error)
