"""Shared helpers of the MAVLink tests (test_mavlink_frames, test_mavlink, test_mavlink_node).

A pymavlink endpoint that plays the vehicle on UDP loopback (:class:`FakeVehicle`): it sends
heartbeats, positions and attitudes, answers commands as told, and decodes every byte the
adapter sends; the setpoint the tests send, the NED targets it must become on the wire, and
bounded waits.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink import TYPE_MASK_POS_VEL_YAW
from shared.messages import DronePlan, DroneSetpoint

# every bounded wait in the MAVLink tests [s]
WAIT_S = 5.0
PX4 = mavlink2.MAV_AUTOPILOT_PX4
ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
TARGET = "SET_POSITION_TARGET_LOCAL_NED"
# what the adapter may ever send
ADAPTER_SENDS = {"HEARTBEAT", TARGET, "COMMAND_LONG"}


def _f32(x: float) -> float:
    """``x`` as MAVLink carries it (float32)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _until(predicate: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@dataclass(frozen=True)
class Received:
    # receipt [s, monotonic]
    at: float
    msg: Any


class FakeVehicle:
    """A pymavlink endpoint playing a PX4 or ArduCopter autopilot on a UDP socket of its own.

    It sends to ``peer`` (or, with none, to whoever sends to it first) heartbeats, positions
    and attitudes, and answers each COMMAND_LONG as ``results`` says (accepted by default),
    with a STATUSTEXT first where ``texts`` has one. Every datagram it receives is decoded
    strictly (no robust parsing): anything that fails, or bytes left over, land in ``errors``.
    """

    def __init__(
        self,
        peer: tuple[str, int] | None,
        *,
        autopilot: int = PX4,
        heartbeat_hz: float = 5.0,
        position_hz: float = 25.0,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.port = int(self.sock.getsockname()[1])
        self.peer = peer
        self.autopilot = autopilot
        self.tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = False
        self.lock = threading.Lock()
        self.received: list[Received] = []
        self.errors: list[str] = []
        self.armed = False
        self.custom_mode = (3 << 16) if autopilot == PX4 else 5  # POSCTL / LOITER
        # [m; NED], [m/s; NED], [rad], [rad/s]
        self.position = (1.5, -2.25, -1.0)
        self.velocity = (0.25, 0.5, -0.125)
        self.yaw, self.yawspeed = 0.5, 0.125
        self.results: dict[int, int] = {}
        self.texts: dict[int, str] = {}
        self.in_progress: set[int] = set()
        self.unanswered: set[int] = set()
        self.beating = True
        self._periods = (1.0 / heartbeat_hz, 1.0 / position_hz)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="fake-vehicle", daemon=True)
        self._thread.start()

    # what it received
    def of(self, kind: str) -> list[Received]:
        with self.lock:
            return [r for r in self.received if r.msg.get_type() == kind]

    def commands(self, command: int) -> list[Any]:
        return [r.msg for r in self.of("COMMAND_LONG") if r.msg.command == command]

    def targets_since(self, t: float) -> list[Any]:
        return [r.msg for r in self.of(TARGET) if r.at >= t]

    def last_target(self) -> Any:
        targets = self.of(TARGET)
        return targets[-1].msg if targets else None

    # the loop
    def _loop(self) -> None:
        next_beat = next_position = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError, ConnectionRefusedError):
                data = b""
            if data:
                if self.peer is None:
                    self.peer = addr
                self._decode(data)
            now = time.monotonic()
            if now >= next_beat:
                next_beat += self._periods[0]
                if self.beating:
                    self._send(self._heartbeat())
            if now >= next_position:
                next_position += self._periods[1]
                ms = int(now * 1000) & 0xFFFFFFFF
                self._send(self.tx.local_position_ned_encode(ms, *self.position, *self.velocity))
                self._send(self.tx.attitude_encode(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yawspeed))

    def _heartbeat(self) -> Any:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        return self.tx.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            self.autopilot,
            base,
            self.custom_mode,
            mavlink2.MAV_STATE_ACTIVE,
        )

    def _send(self, msg: Any) -> None:
        if self.peer is not None:
            with contextlib.suppress(OSError):
                self.sock.sendto(msg.pack(self.tx), self.peer)

    def _decode(self, data: bytes) -> None:
        try:
            msgs = self.rx.parse_buffer(data) or []
        except Exception as exc:
            self.errors.append(f"{type(exc).__name__}: {exc}")
            return
        if self.rx.buf_len():
            self.errors.append(f"{self.rx.buf_len()} bytes left undecoded")
        now = time.monotonic()
        for msg in msgs:
            with self.lock:
                self.received.append(Received(now, msg))
            if msg.get_type() == "COMMAND_LONG":
                self._answer(msg)

    def _answer(self, msg: Any) -> None:
        cmd = int(msg.command)
        if cmd in self.unanswered:
            return
        result = self.results.get(cmd, mavlink2.MAV_RESULT_ACCEPTED)
        if cmd in self.texts:
            self._send(
                self.tx.statustext_encode(mavlink2.MAV_SEVERITY_CRITICAL, self.texts[cmd].encode())
            )
        if cmd in self.in_progress:
            self._send(self._ack(msg, mavlink2.MAV_RESULT_IN_PROGRESS))
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            px4 = self.autopilot == PX4
            if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 > 0.5
            elif cmd == mavlink2.MAV_CMD_DO_SET_MODE:
                main, sub = int(msg.param2), int(msg.param3)
                self.custom_mode = (sub << 24) | (main << 16) if px4 else main
            elif cmd == mavlink2.MAV_CMD_NAV_LAND:
                self.custom_mode = (6 << 24) | (4 << 16) if px4 else 9
        self._send(self._ack(msg, result))

    def _ack(self, msg: Any, result: int) -> Any:
        return self.tx.command_ack_encode(
            int(msg.command), result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()
        assert not self._thread.is_alive(), "the fake vehicle did not stop"

    def check_everything_decoded(self) -> None:
        """Every datagram decoded, every message is one the adapter may send, from it."""
        assert not self.errors, self.errors
        with self.lock:
            got = list(self.received)
        assert got, "the adapter sent nothing"
        assert {r.msg.get_type() for r in got} <= ADAPTER_SENDS
        assert {(r.msg.get_srcSystem(), r.msg.get_srcComponent()) for r in got} == {(245, 191)}
        for r in got:
            if r.msg.get_type() in (TARGET, "COMMAND_LONG"):
                assert (r.msg.target_system, r.msg.target_component) == (1, 1)


SETPOINT = DroneSetpoint(
    t=0.0, tick=None, position=(1.0, 2.0, 1.5), velocity=(0.5, -0.25, 0.125), yaw=0.3
)


def _is_target(
    msg: Any, position: tuple[float, ...], velocity: tuple[float, ...], yaw: float
) -> bool:
    """``msg`` is exactly this NED target (float32 on the wire), position + velocity + yaw."""
    return (
        msg is not None
        and msg.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
        and msg.type_mask == TYPE_MASK_POS_VEL_YAW
        and (msg.x, msg.y, msg.z) == tuple(_f32(v) for v in position)
        and (msg.vx, msg.vy, msg.vz) == tuple(_f32(v) for v in velocity)
        and (msg.afx, msg.afy, msg.afz, msg.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
        and msg.yaw == _f32(yaw)
    )


def _is_setpoint(msg: Any, sp: DroneSetpoint = SETPOINT) -> bool:
    # ENU (x, y, z) -> NED (y, x, -z), written out here rather than through the module
    x, y, z = sp.position
    vx, vy, vz = sp.velocity
    return _is_target(msg, (y, x, -z), (vy, vx, -vz), math.pi / 2 - sp.yaw)


def _plan(sp: DroneSetpoint, holding: bool = False, reason: str = "") -> DronePlan:
    """The drone agent's plan that goes with ``sp``."""
    return DronePlan(
        t=sp.t,
        tick=None,
        target=sp.position,
        velocity=sp.velocity,
        robot_position=None,
        path=[],
        at_goal=False,
        leashed=False,
        holding=holding,
        reason=reason,
    )
