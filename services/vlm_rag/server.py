"""Run the perception service under uvicorn: one process, one worker holding the model.

    swarmvlm serve --backend detector --host 127.0.0.1 --port 8080

SIGINT and SIGTERM stop it gracefully (uvicorn's own handlers): requests in flight finish, then
the lifespan releases the backend.

uvicorn's own guards (:func:`uvicorn_config`): at most ``max_connections`` connections or
requests at once (``limit_concurrency``; past it uvicorn answers a plain-text 503 itself), an
idle keep-alive connection is closed after ``keep_alive_s`` (``timeout_keep_alive``), and a
request head (request line and headers) larger than ``max_header_bytes`` is refused with 400
(``h11_max_incomplete_event_size``). The service's own limits are in the app
(docs/SECURITY.md, "Limits").
"""

from __future__ import annotations

import logging
from typing import Any

from services.vlm_rag.settings import Settings

logger = logging.getLogger(__name__)


def uvicorn_config(settings: Settings, app: Any) -> Any:
    """The ``uvicorn.Config`` that serves ``app`` with ``settings``."""
    import uvicorn

    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        workers=1,
        log_config=None,
        log_level=settings.log_level,
        access_log=False,
        timeout_graceful_shutdown=2,
        limit_concurrency=settings.max_connections,
        timeout_keep_alive=settings.keep_alive_s,
        h11_max_incomplete_event_size=settings.max_header_bytes,
    )


def serve(settings: Settings) -> None:
    """Serve ``settings`` until stopped."""
    import uvicorn

    from services.vlm_rag.app import create_app

    logger.info(
        "perception service on http://%s:%d (backend %s, cases %s, calibration %s)",
        settings.host,
        settings.port,
        settings.backend,
        settings.cases_path,
        settings.calibration.model_dump(),
    )
    uvicorn.Server(uvicorn_config(settings, create_app(settings))).run()
