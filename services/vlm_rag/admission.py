"""Backpressure for perceive: at most ``max_in_flight`` requests at work, ``max_queue`` waiting
in arrival order, and every request past those answered at once with 503 and ``Retry-After``.

    gate = Admission(max_in_flight=2, max_queue=8, retry_after_s=1)
    gate.refuse_if_full()            # ApiError 503 "overloaded" before any work on the request
    async with gate.slot():          # waits its turn, or ApiError 503 "overloaded" at once
        ...                          # decode and compute (on a worker thread)

A request's slot is handed straight to the oldest waiting one when it is done, so a request
that arrives later never overtakes one that waits. A waiter that is cancelled (its connection's
task ended) leaves the queue, or gives back the slot it was just handed. The gate lives on the
event loop: only ``running`` and ``waiting`` are read from other threads (the metrics).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from services.vlm_rag.errors import ApiError


class Admission:
    def __init__(self, max_in_flight: int, max_queue: int, retry_after_s: int = 1) -> None:
        if max_in_flight < 1 or max_queue < 0:
            raise ValueError("max_in_flight must be at least 1 and max_queue not negative")
        self.max_in_flight = max_in_flight
        self.max_queue = max_queue
        self.retry_after_s = retry_after_s
        self.running = 0
        self._waiting: deque[asyncio.Future[None]] = deque()

    @property
    def waiting(self) -> int:
        """Requests in the queue (one cancelled a moment ago may count until it has left)."""
        return len(self._waiting)

    def refuse_if_full(self) -> None:
        """ApiError 503 ``overloaded`` if a request arriving now could neither start nor wait."""
        if self.running >= self.max_in_flight and self.waiting >= self.max_queue:
            raise self.overloaded()

    def overloaded(self) -> ApiError:
        return ApiError(
            503,
            "overloaded",
            f"the service is at its limit ({self.max_in_flight} requests at work, "
            f"{self.max_queue} waiting): retry after {self.retry_after_s} s",
            {"Retry-After": str(self.retry_after_s)},
        )

    @asynccontextmanager
    async def slot(self) -> AsyncIterator[None]:
        """Hold one of the ``max_in_flight`` slots for the body of the ``async with``."""
        await self._acquire()
        try:
            yield
        finally:
            self._release()

    async def _acquire(self) -> None:
        if self.running < self.max_in_flight and not self.waiting:
            self.running += 1
            return
        if self.waiting >= self.max_queue:
            raise self.overloaded()
        turn: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiting.append(turn)
        try:
            await turn  # the slot is handed over with `running` unchanged
        except asyncio.CancelledError:
            if turn.done() and not turn.cancelled():
                self._release()  # handed a slot just as it was cancelled: pass it on
            else:
                self._forget(turn)
            raise

    def _forget(self, turn: asyncio.Future[None]) -> None:
        try:
            self._waiting.remove(turn)
        except ValueError:
            pass

    def _release(self) -> None:
        while self._waiting:
            turn = self._waiting.popleft()
            if not turn.done():
                turn.set_result(None)
                return
        self.running -= 1
