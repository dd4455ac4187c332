"""Run the perception service under uvicorn: one process, one worker holding the model.

    swarmvlm serve --backend detector --host 127.0.0.1 --port 8080

SIGINT and SIGTERM stop it gracefully (uvicorn's own handlers): requests in flight finish, then
the lifespan releases the backend.
"""

from __future__ import annotations

import logging

from services.vlm_rag.settings import Settings

logger = logging.getLogger(__name__)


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
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        workers=1,
        log_config=None,
        log_level=settings.log_level,
        access_log=False,
        timeout_graceful_shutdown=2,
    )
    uvicorn.Server(config).run()
