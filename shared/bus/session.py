"""The Zenoh session wrapper every process uses: :class:`Bus` (publish, the receive holders,
liveliness), :func:`open_session` and :func:`run_router`.

    with Bus(cfg, Keys(), "robot") as bus:
        bus.token("robot")
        clock = bus.latest(bus.keys.clock, Clock)
        tick = clock.wait(lambda c: c.tick > last, timeout=1.0)
        bus.publish(bus.keys.robot_cmd, command)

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
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel

import shared.bus.lockstep as lockstep
from shared import trace
from shared.bus.config import DEFAULT_CONNECT, DEFAULT_ROUTER_LISTEN, BusConfig
from shared.bus.holders import AliveSet, Latest, MessageQueue
from shared.bus.lockstep import DirectChannel, WorldInputs
from shared.bus.watch import RouterWatch
from shared.keys import Keys
from shared.messages import Decoder, encode

# the package's one logger, whichever of its modules logs
logger = logging.getLogger("shared.bus")
# bus events are marked for shared.trace (SWARMVLM_TRACE_DIR set at start-up)
_TRACE = trace.enabled()
# an error raised inside a user callback is logged at most once per key in this time [s]
CALLBACK_ERROR_PERIOD_S = 5.0

M = TypeVar("M", bound=BaseModel)


class BusError(RuntimeError):
    """The bus cannot do what was asked: no router, a bad Zenoh config, a closed bus."""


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
        # a client says when it loses its router and when it has it back
        self.router: RouterWatch | None = (
            RouterWatch(self._session, name) if cfg.mode == "client" else None
        )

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
                    # counts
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
        return lockstep.world_inputs(self, scan=scan, obstacles=obstacles, direct=direct)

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
        if self.router is not None:
            self.router.close()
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
