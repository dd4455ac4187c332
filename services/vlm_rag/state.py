"""What the service loads at start-up, and how: the pipeline, its case database, the load error.

    state = ServiceState(settings, default_factory)
    state.load()          # on the lifespan's thread: case database, backend, MiniLM, index
    state.require()       # the pipeline, or ApiError 503 while it is still loading

The case database is copied from the packaged seed database on the first start
(:func:`load_database`); changes to it are ordered by ``db_lock``. ``admission`` bounds the
perceive requests at work and waiting (:mod:`services.vlm_rag.admission`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from services.vlm_rag.admission import Admission
from services.vlm_rag.cases import CaseDatabase
from services.vlm_rag.errors import ApiError
from services.vlm_rag.pipeline import Perceiver
from services.vlm_rag.settings import Settings

logger = logging.getLogger(__name__)

# builds the pipeline from the settings and the case database
PerceiverFactory = Callable[[Settings, CaseDatabase], Perceiver]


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


class ServiceState:
    """What the lifespan loads, and the lock that orders changes to the case database."""

    def __init__(self, settings: Settings, factory: PerceiverFactory = default_factory) -> None:
        self.settings = settings
        self.factory = factory
        self.perceiver: Perceiver | None = None
        self.error = ""
        self.loaded = threading.Event()
        self.db_lock = threading.Lock()
        self.admission = Admission(
            settings.max_in_flight, settings.max_queue, settings.retry_after_s
        )

    def load(self) -> None:
        """Load the case database and build the pipeline; a failure is kept in ``error``."""
        try:
            db = load_database(self.settings)
            self.perceiver = self.factory(self.settings, db)
            logger.info(
                "perception ready: backend %s, %d cases, %d descriptions",
                self.perceiver.backend.name,
                len(db.cases),
                self.perceiver.index.size,
            )
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            logger.exception("perception failed to load")
        finally:
            self.loaded.set()

    def require(self) -> Perceiver:
        """The loaded pipeline; ApiError 503 ``not_ready`` while it is still loading."""
        if self.perceiver is None:
            raise ApiError(
                503,
                "not_ready",
                f"the service is still loading ({self.error})"
                if self.error
                else "the service is still loading its model and index",
            )
        return self.perceiver
