"""The MAVLink connection: pymavlink's ``mavutil`` port, a reader thread, and commands.

The only module of the package that does I/O on the vehicle's link. The reader thread decodes
and stores what the vehicle says (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, COMMAND_ACK,
STATUSTEXT) in a :class:`VehicleState`; the vehicle's first autopilot heartbeat locks the
target system and component. Sending is serialised by a lock. :meth:`MavlinkLink.command`
sends a COMMAND_LONG and waits for its COMMAND_ACK, resending on a timeout (the confirmation
field counting up), and raises :class:`CommandRefusedError` (with the result's name and what
the vehicle said in STATUSTEXT) or :class:`CommandTimeoutError`. Positions are as the vehicle
sends them, in its local NED frame [m, m/s]; headings [rad] clockwise from north; receipt times
on the monotonic clock [s].
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink.protocol import (
    Codec,
    MavMessage,
    _enum_name,
    check_device,
    command_long_message,
    command_name,
    is_vehicle_heartbeat,
    mode_name,
    new_codec,
    result_name,
)
from shared.messages import Vec3

logger = logging.getLogger(__name__)


class MavlinkError(RuntimeError):
    """The MAVLink link cannot do what was asked: a bad device, no vehicle, a closed link."""


class CommandRefusedError(MavlinkError):
    """The vehicle answered a command with a COMMAND_ACK other than accepted."""

    def __init__(self, name: str, command: int, result: int, said: Sequence[str] = ()) -> None:
        self.name, self.command, self.result = name, command, result
        self.said = tuple(said)
        text = f"the vehicle refused {name} ({result_name(result)})"
        if self.said:
            text += ": " + "; ".join(self.said)
        super().__init__(text)


class CommandTimeoutError(MavlinkError):
    """No COMMAND_ACK came for a command, however often it was sent."""


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK as received."""

    # order among the link's events (acks and status texts)
    index: int
    # receipt [s, monotonic]
    at: float
    command: int
    result: int
    progress: int


@dataclass(frozen=True)
class VehicleState:
    """What the vehicle last told us; times on the monotonic clock [s]."""

    # target system and component (from the first autopilot heartbeat), None before it
    system: int | None = None
    component: int | None = None
    autopilot: int | None = None
    mav_type: int | None = None
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    # flight mode name (see mode_name)
    mode: str = "unknown"
    heartbeat_at: float | None = None
    heartbeats: int = 0
    # counts connections: up by one at the first heartbeat and at each after a loss
    epoch: int = 0
    # position (3,) [m; local NED], velocity (3,) [m/s; NED], as of position_at
    position_ned: Vec3 | None = None
    velocity_ned: Vec3 | None = None
    position_at: float | None = None
    positions: int = 0
    # heading [rad; clockwise from north] and its rate [rad/s], from ATTITUDE
    yaw_ned: float | None = None
    yaw_rate_ned: float | None = None
    # the vehicle's newest STATUSTEXT
    statustext: str | None = None

    def heartbeat_age(self, now: float) -> float | None:
        """Seconds since the vehicle's last heartbeat, None before the first."""
        return None if self.heartbeat_at is None else now - self.heartbeat_at


class MavlinkLink:
    """One MAVLink connection (pymavlink's ``mavutil``) and a reader thread that only decodes
    and stores what the vehicle says; a context manager.

    Sending is serialised by a lock, so commands may come from any thread. The codec is
    MAVLink 2 of the common dialect, fixed: pymavlink's switch of its global dialect on the
    first MAVLink 2 packet is turned off.
    """

    def __init__(
        self,
        device: str,
        *,
        source_system: int = 245,
        source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER,
        target_system: int | None = None,
        vehicle_timeout_s: float = 3.0,
    ) -> None:
        url, baud = check_device(device)
        self.device = device
        self.target_system = target_system
        self.vehicle_timeout_s = vehicle_timeout_s
        try:
            conn = mavutil.mavlink_connection(
                url, baud=baud, source_system=source_system, source_component=source_component
            )
        except ImportError as exc:  # a serial port without pyserial
            raise MavlinkError(f"MAVLink device {device!r} needs {exc.name or exc}") from exc
        except Exception as exc:  # OSError, serial errors: the device cannot be opened
            raise MavlinkError(f"cannot open MAVLink device {device!r}: {exc}") from exc
        conn.mav = new_codec(source_system, source_component, conn)
        conn.first_byte = False
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        self._conn = conn
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._state = VehicleState()
        self._acks: collections.deque[CommandAck] = collections.deque(maxlen=64)
        self._texts: collections.deque[tuple[int, str]] = collections.deque(maxlen=16)
        self._events = 0
        self.bad_packets = 0
        self.sent = 0
        self._closed = False
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="mavlink-reader", daemon=True)
        self._reader.start()
        logger.info(
            "MAVLink link open on %s (system %d/%d)", device, source_system, source_component
        )

    # ---------------------------------------------------------------- reading
    def _read(self) -> None:
        conn = self._conn
        errors = 0
        while not self._stop.is_set():
            try:
                msg = conn.recv_msg()
                if msg is None:
                    conn.select(0.05)
                    continue
                self._store(msg, time.monotonic())
            except Exception as exc:  # a broken port or packet must not kill the reader
                errors += 1
                log = logger.warning if errors == 1 else logger.debug
                log("MAVLink read on %s failed (%d so far): %s", self.device, errors, exc)
                self._stop.wait(0.1)

    def _store(self, msg: MavMessage, now: float) -> None:
        kind = str(msg.get_type())
        if kind == "BAD_DATA":
            self.bad_packets += 1
            return
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        with self._cond:
            s = self._state
            if kind == "HEARTBEAT":
                if s.system is None and self._is_target(msg, src[0]):
                    s = dataclasses.replace(s, system=src[0], component=src[1])
                    logger.info(
                        "vehicle found: system %d component %d, %s, %s",
                        src[0],
                        src[1],
                        _enum_name("MAV_AUTOPILOT", int(msg.autopilot)),
                        _enum_name("MAV_TYPE", int(msg.type)),
                    )
                if (s.system, s.component) != src:
                    return
                lost = s.heartbeat_at is None or now - s.heartbeat_at > self.vehicle_timeout_s
                base_mode, custom_mode = int(msg.base_mode), int(msg.custom_mode)
                autopilot = int(msg.autopilot)
                s = dataclasses.replace(
                    s,
                    autopilot=autopilot,
                    mav_type=int(msg.type),
                    armed=bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                    base_mode=base_mode,
                    custom_mode=custom_mode,
                    mode=mode_name(autopilot, base_mode, custom_mode),
                    heartbeat_at=now,
                    heartbeats=s.heartbeats + 1,
                    epoch=s.epoch + 1 if lost else s.epoch,
                )
            elif src[0] != s.system:
                return
            elif kind == "LOCAL_POSITION_NED":
                s = dataclasses.replace(
                    s,
                    position_ned=(float(msg.x), float(msg.y), float(msg.z)),
                    velocity_ned=(float(msg.vx), float(msg.vy), float(msg.vz)),
                    position_at=now,
                    positions=s.positions + 1,
                )
            elif kind == "ATTITUDE":
                s = dataclasses.replace(s, yaw_ned=float(msg.yaw), yaw_rate_ned=float(msg.yawspeed))
            elif kind == "COMMAND_ACK":
                ours = int(getattr(msg, "target_system", 0))
                if ours not in (0, self._conn.mav.srcSystem):
                    return
                self._events += 1
                self._acks.append(
                    CommandAck(
                        self._events, now, int(msg.command), int(msg.result), int(msg.progress)
                    )
                )
            elif kind == "STATUSTEXT":
                text = (
                    msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
                )
                text = str(text).rstrip("\x00").strip()
                self._events += 1
                self._texts.append((self._events, text))
                s = dataclasses.replace(s, statustext=text)
                severity = int(msg.severity)
                level = (
                    logging.WARNING if severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO
                )
                logger.log(level, "vehicle says: %s", text)
            else:
                return
            self._state = s
            self._cond.notify_all()

    def _is_target(self, msg: MavMessage, system: int) -> bool:
        if self.target_system is not None and system != self.target_system:
            return False
        return is_vehicle_heartbeat(int(msg.type), int(msg.autopilot))

    # ---------------------------------------------------------------- state
    def state(self) -> VehicleState:
        """A snapshot of what the vehicle last said."""
        with self._cond:
            return self._state

    def mark(self) -> int:
        """The index of the newest event (ack or status text) so far."""
        with self._cond:
            return self._events

    def ack_after(self, command: int, mark: int) -> CommandAck | None:
        """The newest ack for ``command`` received after ``mark``, None if none."""
        with self._cond:
            return self._newest_ack(command, mark)

    def _newest_ack(self, command: int, mark: int) -> CommandAck | None:
        for ack in reversed(self._acks):
            if ack.index <= mark:
                return None
            if ack.command == command:
                return ack
        return None

    def wait_ack(self, command: int, mark: int, timeout: float) -> CommandAck | None:
        """The first ack for ``command`` received after ``mark``, waiting up to ``timeout``."""

        def first() -> CommandAck | None:
            return next((a for a in self._acks if a.index > mark and a.command == command), None)

        with self._cond:
            self._cond.wait_for(lambda: first() is not None or self._closed, timeout)
            return first()

    def texts_after(self, mark: int) -> list[str]:
        """The vehicle's status texts received after ``mark``, oldest first."""
        with self._cond:
            return [text for index, text in self._texts if index > mark]

    def wait_position(self, seen: int, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a position beyond the ``seen``-th; True if one came."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._state.positions > seen or self._closed, max(0.0, timeout)
            )

    # ---------------------------------------------------------------- sending
    @property
    def codec(self) -> Codec:
        return self._conn.mav

    def send(self, msg: MavMessage) -> None:
        """Send one message (any thread)."""
        with self._send_lock:
            if self._closed:
                raise MavlinkError(f"the MAVLink link on {self.device} is closed")
            self._conn.mav.send(msg)
            self.sent += 1

    def send_command(self, command: int, params: Sequence[float], confirmation: int = 0) -> int:
        """Send COMMAND_LONG to the vehicle; the event mark to look for its ack after."""
        s = self.state()
        if s.system is None or s.component is None:
            raise MavlinkError(f"no vehicle heartbeat yet: cannot send {command_name(command)}")
        mark = self.mark()
        self.send(
            command_long_message(
                self.codec,
                system=s.system,
                component=s.component,
                command=command,
                params=params,
                confirmation=confirmation,
            )
        )
        return mark

    def command(
        self, name: str, command: int, params: Sequence[float], *, timeout_s: float, tries: int
    ) -> CommandAck:
        """Send a command and wait for its ack: resent (confirmation counting up) after each
        ``timeout_s`` without one, ``tries`` times in all; an IN_PROGRESS ack restarts the
        wait. The accepting ack; :class:`CommandRefusedError` or :class:`CommandTimeoutError`
        otherwise."""
        for attempt in range(tries):
            mark = self.send_command(command, params, confirmation=attempt)
            first = mark
            while (ack := self.wait_ack(command, mark, timeout_s)) is not None:
                if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    mark = ack.index
                    continue
                if ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                    logger.info("vehicle accepted %s", name)
                    return ack
                raise CommandRefusedError(name, command, ack.result, self.texts_after(first))
            if self._closed:
                raise MavlinkError(f"the MAVLink link on {self.device} closed during {name}")
            logger.warning(
                "no COMMAND_ACK for %s within %.2f s (try %d)", name, timeout_s, attempt + 1
            )
        raise CommandTimeoutError(
            f"the vehicle did not acknowledge {name} ({command_name(command)}): "
            f"no COMMAND_ACK after {tries} tries of {timeout_s:g} s"
        )

    # ---------------------------------------------------------------- closing
    def close(self) -> None:
        """Stop the reader and close the port; a second call does nothing."""
        with self._send_lock, self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._stop.set()
        self._reader.join(2.0)
        try:
            self._conn.close()
        except Exception:
            logger.debug("closing the MAVLink device %s failed", self.device, exc_info=True)
        logger.info("MAVLink link on %s closed", self.device)

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
