"""What a :class:`~shared.bus.session.Bus` stores received messages in, for the caller's own
loop to read: :class:`Latest` (the newest message on a key), :class:`MessageQueue` (every
message, in order) and :class:`AliveSet` (the liveliness tokens present).

    pose = bus.latest(bus.keys.robot_pose, Pose)       # a Latest, filled by a callback
    msg = pose.wait(lambda p: p.tick > last, timeout=1.0)

Zenoh callbacks only decode and store into these; logic runs in the caller's loop. A
:class:`Latest` made with ``direct=True`` is filled by its reader instead
(:class:`~shared.bus.lockstep.DirectChannel`, the lockstep loops' way).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Generic, Protocol, TypeVar

from pydantic import BaseModel

M = TypeVar("M", bound=BaseModel)


class Reader(Protocol):
    """What fills a direct :class:`Latest` on its reader's thread (a
    :class:`~shared.bus.lockstep.DirectChannel`)."""

    def poll(self) -> bool: ...

    def receive(self, stop: threading.Event) -> bool: ...

    def wait_until(
        self, done: Callable[[], bool], give_up: Callable[[], bool], recheck_s: float = 0.05
    ) -> bool: ...


class Latest(Generic[M]):
    """The newest message received on a key, its receipt time and how many have come.

    Filled by a Zenoh callback and read from any thread; or, with ``channel`` (``Bus.latest(...,
    direct=True)``), filled only when its reader takes the messages off the channel
    (``channel.poll()``, ``receive()``, ``wait_until()``) on its own thread.
    """

    def __init__(self) -> None:
        # the channel whose reader fills this holder, None when a callback does
        self.channel: Reader | None = None
        self._cond = threading.Condition()
        self._msg: M | None = None
        # time.monotonic() at receipt [s]
        self._received: float | None = None
        self._count = 0

    def _put(self, msg: M) -> None:
        with self._cond:
            self._msg = msg
            self._received = time.monotonic()
            self._count += 1
            self._cond.notify_all()

    def get(self) -> M | None:
        """The newest message, ``None`` before the first."""
        with self._cond:
            return self._msg

    def age(self) -> float | None:
        """Seconds since the newest message was received (monotonic), ``None`` before the first."""
        with self._cond:
            return None if self._received is None else time.monotonic() - self._received

    @property
    def count(self) -> int:
        """Messages received so far."""
        with self._cond:
            return self._count

    def wait(self, predicate: Callable[[M], bool] | None = None, *, timeout: float) -> M | None:
        """The newest message once it satisfies ``predicate`` (any message if ``None``), or
        ``None`` after ``timeout`` seconds. The message held now counts: to wait for a new one,
        say so in the predicate (``lambda c: c.tick > last``). Only the newest message is
        tested; one overtaken before this thread wakes is never seen (use a queue for that).
        """

        def ready() -> bool:
            return self._msg is not None and (predicate is None or predicate(self._msg))

        with self._cond:
            # ready() first: in lockstep the message is usually here already
            if ready() or self._cond.wait_for(ready, timeout):
                return self._msg
            return None


class MessageQueue(Generic[M]):
    """Messages in order of receipt, at most ``maxsize``; when full the oldest is dropped."""

    def __init__(self, maxsize: int = 1000) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        self._cond = threading.Condition()
        self._items: collections.deque[M] = collections.deque(maxlen=maxsize)
        self._dropped = 0

    def _put(self, msg: M) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self._dropped += 1
            self._items.append(msg)
            self._cond.notify()

    def get(self, timeout: float) -> M | None:
        """The oldest message, waiting up to ``timeout`` seconds for one; ``None`` if none came."""
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()

    def drain(self) -> list[M]:
        """Every message held, oldest first, without waiting."""
        if not self._items:  # the usual case, and a message that lands now is taken next time
            return []
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    @property
    def dropped(self) -> int:
        """Messages dropped because the queue was full."""
        with self._cond:
            return self._dropped

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class AliveSet:
    """The liveliness tokens present, as ``"role/ident"`` names."""

    def __init__(self, prefix: str) -> None:
        self._prefix = prefix.rstrip("/") + "/"
        self._cond = threading.Condition()
        self._present: set[str] = set()

    def _update(self, key: str, present: bool) -> None:
        name = key[len(self._prefix) :] if key.startswith(self._prefix) else key
        with self._cond:
            if present:
                self._present.add(name)
            else:
                self._present.discard(name)
            self._cond.notify_all()

    def present(self) -> set[str]:
        """The names present now (a copy)."""
        with self._cond:
            return set(self._present)

    def is_alive(self, role: str, ident: str = "1") -> bool:
        with self._cond:
            return f"{role}/{ident}" in self._present

    def wait_for(self, names: set[str], timeout: float) -> bool:
        """True once every name is present, False after ``timeout`` seconds."""
        with self._cond:
            return self._cond.wait_for(lambda: names <= self._present, timeout)

    def wait_gone(self, names: set[str], timeout: float) -> bool:
        """True once none of the names is present, False after ``timeout`` seconds."""
        with self._cond:
            return self._cond.wait_for(lambda: not (names & self._present), timeout)
