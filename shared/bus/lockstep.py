"""The lockstep protocol's side of the bus: what a lockstep loop waits for each tick, taken off
Zenoh's own channel by the waiting thread itself, and the world's tick unpacked into holders.

    world = bus.world_inputs(direct=True)          # an agent: its ticks, read directly
    while world.ticks.receive(stop):               # blocks until the next WorldTick is stored
        clock = world.clock.drain()[-1]
        ...
    answer = bus.latest(keys.robot_cmd, RobotCommand, direct=True)  # the world: an answer
    answer.channel.wait_until(lambda: answered(tick), give_up)      # the tick's barrier

A :class:`DirectChannel` skips the Python callback altogether: the loop decodes each message
itself, which saves a thread wake-up and a hand-over through a lock per message on the critical
path. :func:`world_inputs` is the one place the bus knows the world's messages (``WorldTick``
and its parts).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import zenoh
from pydantic import BaseModel

from shared import trace
from shared.bus.holders import Latest, MessageQueue
from shared.keys import Keys
from shared.messages import Clock, Decoder, LidarScan, ObstaclePoses, Pose, WorldTick

# the package's one logger, whichever of its modules logs
logger = logging.getLogger("shared.bus")
# bus events are marked for shared.trace (SWARMVLM_TRACE_DIR set at start-up)
_TRACE = trace.enabled()

M = TypeVar("M", bound=BaseModel)


class _Rechecks:
    """One daemon thread that wakes the :meth:`DirectChannel.wait_until` calls that have
    blocked for their ``recheck_s``, so that each re-checks its give-up condition (a deadline,
    a liveliness token, a stop event).

    Disarming only edits a dict, and so does arming while the thread has a wake-up ahead: a
    wait that ends in time costs no thread hand-over. The thread sleeps until the earliest
    re-check due (a lockstep loop arming a wait every tick wakes it about once per
    ``recheck_s``), and for good while nothing is armed."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        # armed waits: id of the channel -> (channel, its next wake-up [monotonic s], recheck_s)
        self._waits: dict[int, tuple[DirectChannel[Any], float, float]] = {}
        self._thread: threading.Thread | None = None
        self._idle = False

    def arm(self, channel: DirectChannel[Any], recheck_s: float) -> int:
        with self._cond:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="bus-recheck", daemon=True)
                self._thread.start()
            token = id(channel)
            self._waits[token] = (channel, time.monotonic() + recheck_s, recheck_s)
            if self._idle:
                self._cond.notify()
            return token

    def disarm(self, token: int) -> None:
        with self._cond:
            self._waits.pop(token, None)

    def _run(self) -> None:
        while True:
            due: list[DirectChannel[Any]] = []
            with self._cond:
                if not self._waits:
                    self._idle = True
                    self._cond.wait()
                    self._idle = False
                    continue
                now = time.monotonic()
                for token, (channel, when, recheck_s) in list(self._waits.items()):
                    if when <= now:
                        due.append(channel)
                        self._waits[token] = (channel, now + recheck_s, recheck_s)
                if not due:
                    self._cond.wait(min(when for _, when, _ in self._waits.values()) - now)
            for channel in due:  # outside the lock: a put
                channel.wake()


_RECHECKS = _Rechecks()


class DirectChannel(Generic[M]):
    """The messages of one key, taken off Zenoh's own channel by the thread that waits for
    them: no Python callback thread, no hand-over through a lock. This is how the lockstep
    loops take what they wait for each tick (an agent its ``WorldTick``, the world its
    agents' answers), each hand-over saved being a thread wake-up on the critical path.

    Each message is decoded (a bad one dropped and counted, as everywhere) and handed to
    ``sink`` on the reader's thread. Zenoh's channel keeps the newest ``capacity`` samples, so
    a slow reader never blocks Zenoh's own threads. An empty sample, put for this Zenoh session
    alone, is a wake-up (:meth:`wake`); nothing empty is ever a message.
    """

    CAPACITY = 64

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[M],
        sink: Callable[[M], None],
        capacity: int = CAPACITY,
    ) -> None:
        self._session, self._key, self._sink = session, key, sink
        self._decoder = Decoder(model, key)
        tail = key.rsplit("/", 1)[-1]
        self._rx, self._stored = f"rx {tail}", f"stored {tail}"  # trace marks
        self.subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        # the stop events that already have a thread to wake this reader when they are set
        self._watched: set[threading.Event] = set()

    def wake(self) -> None:
        """Make a :meth:`receive` or :meth:`wait_until` blocked on another thread look again
        (an empty sample, put for this Zenoh session only: nothing goes on the wire)."""
        try:
            self._session.put(self._key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session is closing: the reader returns by itself
            logger.debug("waking the reader of %s failed", self._key, exc_info=True)

    def _watch(self, stop: threading.Event) -> None:
        if stop in self._watched:
            return
        self._watched.add(stop)

        def wake_on_stop() -> None:
            stop.wait()
            self.wake()

        threading.Thread(target=wake_on_stop, name="bus-wake", daemon=True).start()

    def _take(self, sample: zenoh.Sample) -> bool:
        payload = sample.payload.to_bytes()
        if not payload:  # a wake-up
            return False
        if _TRACE:
            trace.mark(self._rx)
        msg = self._decoder(payload)
        if msg is None:
            return False
        self._sink(msg)
        if _TRACE:
            trace.mark(self._stored)
        return True

    def poll(self) -> bool:
        """Store the messages queued now, without waiting; True if there was one."""
        got = False
        try:
            while (sample := self.subscriber.try_recv()) is not None:
                got = self._take(sample) or got
        except zenoh.ZError:  # the bus is closing
            pass
        return got

    def receive(self, stop: threading.Event) -> bool:
        """Block until the next message is stored (True; any queued behind it are stored too,
        in order), or until ``stop`` is set or the bus closes (False)."""
        self._watch(stop)
        while not stop.is_set():
            try:
                got = self._take(self.subscriber.recv())
            except zenoh.ZError:  # the channel is closed: the bus is closing
                return False
            if self.poll() or got:
                return True
        return False

    def wait_until(
        self, done: Callable[[], bool], give_up: Callable[[], bool], recheck_s: float = 0.05
    ) -> bool:
        """Store what comes, in order, until ``done()`` holds (True), or until ``give_up()``
        holds (False). ``done`` is tested after each message, ``give_up`` before blocking and
        then at least every ``recheck_s`` seconds while no message comes; a closed bus gives up.
        """
        self.poll()
        if done():
            return True
        token = _RECHECKS.arm(self, recheck_s)
        try:
            while not give_up():
                try:
                    sample = self.subscriber.recv()
                except zenoh.ZError:
                    return False
                if self._take(sample) and done():
                    return True
            return False
        finally:
            _RECHECKS.disarm(token)


@dataclass(frozen=True)
class WorldInputs:
    """What the world tells a process each tick, in holders fed from either of the world's two
    ways of sending it: one key each (realtime, and before the first tick) or one
    :class:`~shared.messages.WorldTick` (lockstep). A tick's parts are stored before its clock
    is queued, so whoever wakes on the clock finds the rest in place.

    With ``ticks`` (``Bus.world_inputs(direct=True)``) lockstep ticks reach the holders only
    through ``ticks.receive()``, on the reader's own thread."""

    clock: MessageQueue[Clock]
    drone_pose: Latest[Pose]
    robot_pose: Latest[Pose]
    # None unless asked for
    scan: Latest[LidarScan] | None
    obstacles: Latest[ObstaclePoses] | None
    ticks: DirectChannel[WorldTick] | None = None


class _Declarer(Protocol):
    """What :func:`world_inputs` declares its holders through (a
    :class:`~shared.bus.session.Bus`)."""

    keys: Keys

    def queue(self, key: str, model: type[M]) -> MessageQueue[M]: ...

    def latest(self, key: str, model: type[M]) -> Latest[M]: ...

    def direct(self, key: str, model: type[M], sink: Callable[[M], None]) -> DirectChannel[M]: ...

    def _subscribe(
        self, key: str, model: type[M], sink: Callable[[M], None], what: str
    ) -> None: ...


def world_inputs(
    bus: _Declarer, *, scan: bool = False, obstacles: bool = False, direct: bool = False
) -> WorldInputs:
    """What :meth:`Bus.world_inputs <shared.bus.session.Bus.world_inputs>` returns, declared
    on ``bus``."""
    keys = bus.keys
    clock = bus.queue(keys.clock, Clock)
    drone_pose = bus.latest(keys.drone_pose, Pose)
    robot_pose = bus.latest(keys.robot_pose, Pose)
    scans = bus.latest(keys.robot_scan, LidarScan) if scan else None
    movers = bus.latest(keys.obstacles, ObstaclePoses) if obstacles else None

    def unpack(tick: WorldTick) -> None:
        drone_pose._put(tick.drone_pose)
        robot_pose._put(tick.robot_pose)
        if scans is not None and tick.scan is not None:
            scans._put(tick.scan)
        if movers is not None and tick.obstacles is not None:
            movers._put(tick.obstacles)
        clock._put(tick.clock)  # last: it wakes the reader

    ticks: DirectChannel[WorldTick] | None = None
    if direct:
        ticks = bus.direct(keys.world_tick, WorldTick, unpack)
    else:
        bus._subscribe(keys.world_tick, WorldTick, unpack, "unpacking a world tick")
    return WorldInputs(clock, drone_pose, robot_pose, scans, movers, ticks)
