"""Whether a client session still has its router: a small thread that asks the session every
``period_s`` which routers it is connected to, and says so once when the last one goes and once
when one comes back.

    watch = RouterWatch(session, "robot", on_change=lambda up: ...)
    watch.losses       # how many times the router was lost
    watch.connected    # whether one is there now

Zenoh clients reconnect by themselves; without this a lost router is silent until it returns.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

logger = logging.getLogger("shared.bus")

# how often the session is asked for its routers [s]
WATCH_PERIOD_S = 0.25


class RouterWatch:
    """Logs the loss of a client session's router and its return, once each; counts losses."""

    def __init__(
        self,
        session: Any,
        name: str,
        on_change: Callable[[bool], None] | None = None,
        period_s: float = WATCH_PERIOD_S,
    ) -> None:
        self._session = session
        self._name = name
        self._period_s = period_s
        self._callbacks: list[Callable[[bool], None]] = [on_change] if on_change else []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.connected = False
        self.connected = self.has_router()
        self.losses = 0
        self._thread = threading.Thread(target=self._run, name=f"{name}-router-watch", daemon=True)
        self._thread.start()

    def on_change(self, callback: Callable[[bool], None]) -> None:
        """Also call ``callback(connected)`` on each loss and each return (on the watch's
        thread: keep it short)."""
        with self._lock:
            self._callbacks.append(callback)

    def has_router(self) -> bool:
        """Whether the session has a router at this moment (asked now, not at the last
        period)."""
        try:
            return any(True for _ in self._session.info.routers_zid())
        except Exception:  # a closing session: say nothing, the owner is stopping
            return self.connected

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            now = self.has_router()
            if now == self.connected or self._stop.is_set():
                continue
            self.connected = now
            if now:
                logger.warning("%s: reconnected to the Zenoh router", self._name)
            else:
                self.losses += 1
                logger.error(
                    "%s: lost the Zenoh router; waiting for it to come back (loss %d)",
                    self._name,
                    self.losses,
                )
            with self._lock:
                callbacks = list(self._callbacks)
            for callback in callbacks:
                try:
                    callback(now)
                except Exception:
                    logger.exception("%s: a router-watch callback raised", self._name)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
