"""The Zenoh bus: the project's one Zenoh config helper and the session wrapper every process uses.

    swarmvlm router --listen tcp/0.0.0.0:7447                 # the machine that routes
    SWARMVLM_ZENOH_CONNECT=tcp/192.168.1.10:7447 swarmvlm robot

    cfg = bus_config(mode=None, connect=None, listen=None, config_file=None)  # flags over env
    with Bus(cfg, Keys(), "robot") as bus:
        bus.token("robot")
        clock = bus.latest(bus.keys.clock, Clock)
        tick = clock.wait(lambda c: c.tick > last, timeout=1.0)
        bus.publish(bus.keys.robot_cmd, command)

Zenoh callbacks only decode and store (``latest``, ``queue``); logic runs in the caller's own
loop. What a lockstep loop waits for each tick skips the callback altogether (a
:class:`DirectChannel`: ``world_inputs(direct=True)`` for the agents' ticks,
``latest(..., direct=True)`` for the world's answers): the loop takes it off Zenoh's own channel
and decodes it itself, which saves a thread wake-up and a hand-over through a lock per message on
the critical path.
Everything a :class:`Bus` declares is undeclared, and its session closed, by ``close()`` (a
session left open with a callback subscriber can hang Python at exit).

Facts about zenoh 1.10 this module relies on (checked on 1.10.2):

- The transport lease is ``transport/link/tx/lease`` [ms] (default 10000); keep-alives go out
  ``transport/link/tx/keep_alive`` (4) times per lease. A side advertises its lease to the other,
  so a client with a 2000 ms lease that freezes is dropped by its router, and its liveliness
  tokens vanish, about 2 s later. A graceful ``close()`` removes its tokens at once.
- A client that finds no router makes ``zenoh.open`` raise ``ZError`` ("Unable to connect to
  any of [...]"): at once with ``connect/timeout_ms`` 0 (the client default), or after that many
  milliseconds of retrying otherwise. With ``timeout_ms`` -1 and ``exit_on_failure`` false it
  would block for ever. So one attempt here is ``timeout_ms = connect_timeout_ms`` with
  ``exit_on_failure = true``, and :func:`open_session` makes ``connect_retries`` such attempts.
- Once open, a client whose router restarts reconnects by itself (a few seconds); its
  subscribers and tokens come back with it.
- Peers and routers do not fail on an unreachable ``connect`` endpoint: they retry in the
  background. A router that connects to its own listen endpoint logs CONNECTION_TO_SELF errors
  for ever, so :func:`run_router` never does.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Generic, Literal, TypeVar

import zenoh
from pydantic import BaseModel

from shared import trace
from shared.keys import Keys
from shared.messages import Clock, Decoder, LidarScan, ObstaclePoses, Pose, WorldTick, encode

logger = logging.getLogger(__name__)

Mode = Literal["client", "peer", "router"]
MODES: tuple[Mode, ...] = ("client", "peer", "router")
# where a client looks for its router, and where a router listens, unless told otherwise
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"
ENV_PREFIX = "SWARMVLM_ZENOH_"
# bus events are marked for shared.trace (SWARMVLM_TRACE_DIR set at start-up)
_TRACE = trace.enabled()
# an error raised inside a user callback is logged at most once per key in this time [s]
CALLBACK_ERROR_PERIOD_S = 5.0

# proto/host:port, host a name, an IPv4 address or a bracketed IPv6 address; Zenoh's
# ?metadata or #config may follow
_ENDPOINT = re.compile(
    r"(?P<proto>[a-z][a-z0-9+.-]*)/"
    r"(?P<host>\[[0-9A-Za-z:.%]+\]|[A-Za-z0-9_.-]+)"
    r":(?P<port>[0-9]{1,5})"
    r"(?P<rest>[?#].*)?"
)

M = TypeVar("M", bound=BaseModel)


class BusError(RuntimeError):
    """The bus cannot do what was asked: no router, a bad Zenoh config, a closed bus."""


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """The endpoint itself if it looks like ``proto/host:port``; ValueError otherwise."""
    match = _ENDPOINT.fullmatch(endpoint.strip()) if isinstance(endpoint, str) else None
    if match is None:
        raise ValueError(
            f"{what} {endpoint!r} does not look like proto/host:port "
            f"(for example {DEFAULT_CONNECT!r} or 'tcp/[::1]:7447')"
        )
    if int(match["port"]) > 65535:
        raise ValueError(f"{what} {endpoint!r}: port {match['port']} is above 65535")
    return endpoint.strip()


def _split_endpoints(values: Iterable[str]) -> tuple[str, ...]:
    """Endpoints from a list whose items may themselves be comma-separated."""
    return tuple(part.strip() for value in values for part in value.split(",") if part.strip())


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh network; the same for every process of the project."""

    # Zenoh's role for this process
    mode: Mode = "client"
    # endpoints to connect to (a client's router); when non-empty they replace config_file's
    connect: tuple[str, ...] = (DEFAULT_CONNECT,)
    # endpoints to listen on; when non-empty they replace config_file's
    listen: tuple[str, ...] = ()
    # a Zenoh JSON5 config file, applied first; the fields here go on top
    config_file: str | None = None
    # multicast scouting (off unless asked: the project names its endpoints)
    multicast: bool = False
    # transport lease [ms]: a frozen process is noticed about this long after it froze
    lease_ms: int = 2000
    # how many times a client tries to reach its router before giving up
    connect_retries: int = 40
    # pause between two attempts [s]
    retry_period_s: float = 0.25
    # how long one attempt may take [ms] ("connect/timeout_ms" of a client)
    connect_timeout_ms: int = 500
    # Zenoh's shared-memory transport between processes of one host. Off unless asked: the
    # project's messages are small, and with it on every process that meets a peer maps a
    # shared pool, about 40 MB of resident memory per agent (bench/agents_footprint.py)
    shared_memory: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for what, endpoints in (("connect", self.connect), ("listen", self.listen)):
            if isinstance(endpoints, str) or not isinstance(endpoints, tuple):
                raise ValueError(f"{what} must be a tuple of endpoints, got {endpoints!r}")
            for endpoint in endpoints:
                check_endpoint(endpoint, f"{what} endpoint")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ValueError(f"Zenoh config file {self.config_file!r} does not exist")
        if (
            self.mode == "client"
            and not self.connect
            and not self.multicast
            and self.config_file is None
        ):
            raise ValueError(
                "a client needs a router: give a connect endpoint, a config file, "
                "or turn multicast scouting on"
            )
        if self.lease_ms <= 0:
            raise ValueError(f"lease_ms must be positive, got {self.lease_ms}")
        if self.connect_retries < 1:
            raise ValueError(f"connect_retries must be at least 1, got {self.connect_retries}")
        if self.retry_period_s < 0:
            raise ValueError(f"retry_period_s must not be negative, got {self.retry_period_s}")
        if self.connect_timeout_ms <= 0:
            raise ValueError(f"connect_timeout_ms must be positive, got {self.connect_timeout_ms}")

    @classmethod
    def from_env(
        cls, prefix: str = ENV_PREFIX, environ: Mapping[str, str] | None = None
    ) -> BusConfig:
        """The config from ``<prefix>MODE``, ``CONNECT``, ``LISTEN`` (comma-separated),
        ``CONFIG`` (file), ``MULTICAST`` (0/1), ``SHM`` (0/1) and ``LEASE_MS``; the defaults
        for the rest.

        Empty variables count as unset. With ``CONFIG`` and no ``CONNECT``, the file's connect
        endpoints stand.
        """
        return _build(_env_fields(prefix, os.environ if environ is None else environ))

    def describe(self) -> str:
        """One line for the start-up log."""
        return (
            f"mode={self.mode} connect={','.join(self.connect) or '-'} "
            f"listen={','.join(self.listen) or '-'} config={self.config_file or '-'} "
            f"multicast={int(self.multicast)} shm={int(self.shared_memory)} "
            f"lease_ms={self.lease_ms}"
        )


def _parse_bool(name: str, value: str) -> bool:
    lowered = value.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{name} must be 0 or 1, got {value!r}")


def _env_fields(prefix: str, environ: Mapping[str, str]) -> dict[str, Any]:
    """The BusConfig fields the environment sets (and only those)."""
    fields: dict[str, Any] = {}

    def get(name: str) -> str | None:
        value = environ.get(prefix + name, "").strip()
        return value or None

    if (mode := get("MODE")) is not None:
        fields["mode"] = mode
    if (connect := get("CONNECT")) is not None:
        fields["connect"] = _split_endpoints([connect])
    if (listen := get("LISTEN")) is not None:
        fields["listen"] = _split_endpoints([listen])
    if (config := get("CONFIG")) is not None:
        fields["config_file"] = config
    if (multicast := get("MULTICAST")) is not None:
        fields["multicast"] = _parse_bool(prefix + "MULTICAST", multicast)
    if (shm := get("SHM")) is not None:
        fields["shared_memory"] = _parse_bool(prefix + "SHM", shm)
    if (lease := get("LEASE_MS")) is not None:
        try:
            fields["lease_ms"] = int(lease)
        except ValueError:
            raise ValueError(
                f"{prefix}LEASE_MS must be a whole number of milliseconds, got {lease!r}"
            ) from None
    return fields


def _build(fields: dict[str, Any]) -> BusConfig:
    # a config file's own connect endpoints stand unless some are given explicitly
    if fields.get("config_file") is not None and "connect" not in fields:
        fields = {**fields, "connect": ()}
    return BusConfig(**fields)


def bus_config(
    mode: str | None,
    connect: list[str] | None,
    listen: list[str] | None,
    config_file: str | None,
) -> BusConfig:
    """The config from a process's ``--mode/--connect/--listen/--zenoh-config`` flags, over
    :meth:`BusConfig.from_env`; ``None`` leaves the environment's value (or the default).

    Each ``connect``/``listen`` item may hold several comma-separated endpoints.
    """
    fields = _env_fields(ENV_PREFIX, os.environ)
    if mode is not None:
        fields["mode"] = mode
    if connect is not None:
        fields["connect"] = _split_endpoints(connect)
    if listen is not None:
        fields["listen"] = _split_endpoints(listen)
    if config_file is not None:
        fields["config_file"] = config_file
    return _build(fields)


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """The Zenoh config for ``cfg``: its file first, then its fields on top."""
    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise BusError(f"cannot read the Zenoh config file {cfg.config_file!r}: {exc}") from exc
    settings: list[tuple[str, Any]] = [
        ("mode", cfg.mode),
        ("scouting/multicast/enabled", cfg.multicast),
        ("transport/link/tx/lease", cfg.lease_ms),
        ("transport/shared_memory/enabled", cfg.shared_memory),
    ]
    if cfg.connect:
        settings.append(("connect/endpoints", list(cfg.connect)))
    if cfg.listen:
        settings.append(("listen/endpoints", list(cfg.listen)))
    if cfg.mode == "client":
        # one bounded attempt per zenoh.open; open_session does the retrying
        settings.append(("connect/timeout_ms", cfg.connect_timeout_ms))
        settings.append(("connect/exit_on_failure", True))
    for key, value in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise BusError(f"Zenoh rejects {key} = {value!r}: {exc}") from exc
    return conf


def open_session(cfg: BusConfig, name: str) -> zenoh.Session:
    """A Zenoh session for ``cfg``. A client retries ``connect_retries`` times for its router,
    logging each wait, then raises :class:`BusError`; peers and routers get one attempt."""
    attempts = cfg.connect_retries if cfg.mode == "client" else 1
    where = ", ".join(cfg.connect) or "the endpoints of its config or scouting"
    for attempt in range(1, attempts + 1):
        conf = zenoh_config(cfg)
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            if cfg.mode != "client":
                raise BusError(f"{name}: cannot open a Zenoh {cfg.mode} session: {exc}") from exc
            logger.warning(
                "%s: waiting for the Zenoh router at %s (attempt %d/%d)",
                name,
                where,
                attempt,
                attempts,
            )
            logger.debug("%s: zenoh.open: %s", name, exc)
            if attempt < attempts:
                time.sleep(cfg.retry_period_s)
            continue
        logger.info("%s: Zenoh session %s open (%s)", name, session.zid(), cfg.describe())
        return session
    raise BusError(
        f"{name}: no Zenoh router answered at {where} after {attempts} attempts; "
        "start one (swarmvlm router) or point --connect / SWARMVLM_ZENOH_CONNECT at it"
    )


class Latest(Generic[M]):
    """The newest message received on a key, its receipt time and how many have come.

    Filled by a Zenoh callback and read from any thread; or, with ``channel`` (``Bus.latest(...,
    direct=True)``), filled only when its reader takes the messages off the channel
    (``channel.poll()``, ``receive()``, ``wait_until()``) on its own thread.
    """

    def __init__(self) -> None:
        # the channel whose reader fills this holder, None when a callback does
        self.channel: DirectChannel[M] | None = None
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
    a slow reader never blocks Zenoh's own threads. An empty sample, put for this session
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
        (an empty sample, put for this session only: nothing goes on the wire)."""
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


class _ErrorLog:
    """Logs an exception from a callback at most once per key per period."""

    def __init__(self, period_s: float) -> None:
        self._period_s = period_s
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self.counts: collections.Counter[str] = collections.Counter()

    def exception(self, key: str, what: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[key] += 1
            if now - self._last.get(key, -float("inf")) < self._period_s:
                return
            self._last[key] = now
            count = self.counts[key]
        logger.exception("%s on %s raised (%d so far)", what, key, count)


class Bus:
    """One Zenoh session and everything declared on it; a context manager.

    ``publish`` declares one publisher per key and keeps it; ``latest``, ``queue`` and ``on``
    declare subscribers whose callbacks decode through a :class:`Decoder` (bad payloads are
    dropped and counted) and store or hand over the message.
    """

    def __init__(self, cfg: BusConfig, keys: Keys, name: str) -> None:
        self.cfg = cfg
        self.keys = keys
        self.name = name
        if _TRACE:
            trace.name_process(name)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        # subscribers and tokens, undeclared in reverse order on close
        self._declared: list[Any] = []
        self._errors = _ErrorLog(CALLBACK_ERROR_PERIOD_S)
        self._closed = False
        self._session = open_session(cfg, name)

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session (for the rare raw operation)."""
        return self._session

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BusError(f"{self.name}: the bus is closed")

    def publish(self, key: str, msg: BaseModel) -> None:
        """Put ``msg`` on ``key`` as JSON."""
        if _TRACE:
            trace.mark("put " + key.rsplit("/", 1)[-1])
        payload = encode(msg)
        with self._lock:
            self._check_open()
            publisher = self._publishers.get(key)
            if publisher is None:
                # BLOCK, not the default DROP: a lockstep tick or an emergency stop must
                # never be thrown away under congestion
                publisher = self._session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    # express: sent at once, never held back to be batched with what
                    # follows; a control loop's messages are small and latency is what
                    # counts (bench/bus_latency.py --compare-express)
                    express=True,
                )
                self._publishers[key] = publisher
            publisher.put(payload)
        if _TRACE:
            trace.mark("sent " + key.rsplit("/", 1)[-1])

    def _subscribe(self, key: str, model: type[M], sink: Callable[[M], None], what: str) -> None:
        decoder = Decoder(model, key)
        tail = key.rsplit("/", 1)[-1]

        def callback(sample: zenoh.Sample) -> None:
            # runs on a Zenoh thread: decode, hand over, never raise
            try:
                if sample.kind != zenoh.SampleKind.PUT:
                    return
                if _TRACE:
                    trace.mark("rx " + tail)
                msg = decoder(sample.payload.to_bytes())
                if msg is not None:
                    sink(msg)
                    if _TRACE:
                        trace.mark("stored " + tail)
            except Exception:
                self._errors.exception(key, what)

        with self._lock:
            self._check_open()
            self._declared.append(self._session.declare_subscriber(key, callback))

    def latest(self, key: str, model: type[M], *, direct: bool = False) -> Latest[M]:
        """The newest ``model`` message on ``key``, kept up to date by a callback; ``direct``:
        by whoever reads ``latest.channel`` (a :class:`DirectChannel`), on their own thread."""
        latest: Latest[M] = Latest()
        if direct:
            latest.channel = self.direct(key, model, latest._put)
        else:
            self._subscribe(key, model, latest._put, "storing the latest message")
        return latest

    def direct(self, key: str, model: type[M], sink: Callable[[M], None]) -> DirectChannel[M]:
        """A :class:`DirectChannel` on ``key``: its reader decodes each ``model`` message and
        hands it to ``sink`` on its own thread."""
        with self._lock:
            self._check_open()
            channel = DirectChannel(self._session, key, model, sink)
            self._declared.append(channel.subscriber)
        return channel

    def queue(self, key: str, model: type[M], maxsize: int = 1000) -> MessageQueue[M]:
        """Every ``model`` message on ``key``, in order (the oldest dropped when full)."""
        queue: MessageQueue[M] = MessageQueue(maxsize)
        self._subscribe(key, model, queue._put, "queueing a message")
        return queue

    def on(self, key: str, model: type[M], callback: Callable[[M], None]) -> None:
        """Call ``callback`` with each ``model`` message on ``key``, on a Zenoh thread.

        Keep it short and non-blocking; what it raises is logged, never passed to Zenoh.
        """
        self._subscribe(key, model, callback, f"callback {getattr(callback, '__name__', '?')}")

    def world_inputs(
        self, *, scan: bool = False, obstacles: bool = False, direct: bool = False
    ) -> WorldInputs:
        """The clock and both poses (and the robot's scan and the movers, if asked), from the
        world's own keys and from its lockstep ticks alike. ``direct``: lockstep ticks are
        taken by the reader's own loop (``inputs.ticks.receive(stop)``), not by a callback."""
        keys = self.keys
        clock = self.queue(keys.clock, Clock)
        drone_pose = self.latest(keys.drone_pose, Pose)
        robot_pose = self.latest(keys.robot_pose, Pose)
        scans = self.latest(keys.robot_scan, LidarScan) if scan else None
        movers = self.latest(keys.obstacles, ObstaclePoses) if obstacles else None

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
            ticks = self.direct(keys.world_tick, WorldTick, unpack)
        else:
            self._subscribe(keys.world_tick, WorldTick, unpack, "unpacking a world tick")
        return WorldInputs(clock, drone_pose, robot_pose, scans, movers, ticks)

    def token(self, role: str, ident: str = "1") -> None:
        """Declare this process alive as ``role/ident`` until the bus closes."""
        key = self.keys.alive(role, ident)
        with self._lock:
            self._check_open()
            self._declared.append(self._session.liveliness().declare_token(key))
        logger.debug("%s: liveliness token %s", self.name, key)

    def alive(self) -> AliveSet:
        """The fleet's liveliness tokens, those already present included."""
        alive_set = AliveSet(self.keys.alive_prefix)

        def callback(sample: zenoh.Sample) -> None:
            try:
                alive_set._update(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self._errors.exception(self.keys.alive_all, "tracking liveliness")

        with self._lock:
            self._check_open()
            self._declared.append(
                self._session.liveliness().declare_subscriber(
                    self.keys.alive_all, callback, history=True
                )
            )
        return alive_set

    def close(self) -> None:
        """Undeclare everything and close the session; a second call does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities: list[Any] = [*self._publishers.values(), *self._declared]
            self._publishers.clear()
            self._declared.clear()
        # outside the lock: a callback in flight may still publish (and then gets BusError)
        for entity in reversed(entities):
            try:
                entity.undeclare()
            except Exception:
                logger.debug("%s: undeclaring %r failed", self.name, entity, exc_info=True)
        try:
            self._session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks "-> None"
        except Exception:
            logger.warning("%s: closing the Zenoh session failed", self.name, exc_info=True)
        logger.debug("%s: bus closed", self.name)

    def __enter__(self) -> Bus:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def run_router(cfg: BusConfig, stop: threading.Event, ready: threading.Event | None = None) -> None:
    """Run a Zenoh router until ``stop`` is set.

    It listens on ``cfg.listen`` (``tcp/127.0.0.1:7447`` if empty) and connects only to
    endpoints of ``cfg.connect`` that are neither its own listen endpoints nor the clients'
    default (so the default config never makes it dial itself). ``ready`` is set once it listens.
    """
    # a config file's own listen endpoints stand unless some are given
    listen = cfg.listen or (() if cfg.config_file else (DEFAULT_ROUTER_LISTEN,))
    connect = tuple(e for e in cfg.connect if e not in listen and e != DEFAULT_CONNECT)
    router_cfg = dataclasses.replace(cfg, mode="router", listen=listen, connect=connect)
    # Zenoh's own log (refused TLS handshakes, denied keys) when RUST_LOG asks for it
    zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]  # stub lacks "-> None"
    session = open_session(router_cfg, "router")
    try:
        logger.info(
            "Zenoh router %s listening on %s%s",
            session.zid(),
            ", ".join(listen) or f"the endpoints of {cfg.config_file}",
            f", connecting to {', '.join(connect)}" if connect else "",
        )
        if ready is not None:
            ready.set()
        stop.wait()
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks "-> None"
        logger.info("Zenoh router stopped")
