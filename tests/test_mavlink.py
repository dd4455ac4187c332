"""The MAVLink adapter (agents/drone/mavlink.py).

Pure parts first (frames, messages, modes, the failsafe state machine, fed with made-up times),
then the adapter against a second pymavlink endpoint that plays the vehicle on UDP loopback:
it sends heartbeats, positions and attitudes, answers commands as told, and decodes every byte
the adapter sends. Last, the adapter on a real Zenoh router (in-process and as the
``swarmvlm mavlink`` process). Every socket, thread, session and process is closed.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink import (
    TYPE_MASK_POS_VEL,
    TYPE_MASK_POS_VEL_YAW,
    Action,
    CommandRefusedError,
    CommandTimeoutError,
    Failsafe,
    Inputs,
    MavlinkAdapter,
    MavlinkConfig,
    MavlinkError,
    MavlinkNode,
    NedTarget,
    check_device,
    enu_to_ned,
    hold_target,
    mode_name,
    mode_request,
    ned_to_enu,
    new_codec,
    pose_from_ned,
    position_enu_to_ned,
    position_ned_to_enu,
    position_target_message,
    target_from_setpoint,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from shared.bus import Bus, BusConfig
from shared.keys import Keys
from shared.messages import DronePlan, DroneSetpoint, MissionCommand, Pose

ROOT = Path(__file__).resolve().parents[1]
# every bounded wait in this file [s]
WAIT_S = 5.0
PX4 = mavlink2.MAV_AUTOPILOT_PX4
ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
TARGET = "SET_POSITION_TARGET_LOCAL_NED"
# what the adapter may ever send
ADAPTER_SENDS = {"HEARTBEAT", TARGET, "COMMAND_LONG"}
_fleets = itertools.count()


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


# --- frames ----------------------------------------------------------------------------------


def test_enu_and_ned_swap_x_y_and_flip_z() -> None:
    assert enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert ned_to_enu((2.0, 1.0, -3.0)) == (1.0, 2.0, 3.0)
    for v in [(0.1, -7.25, 1e-3), (-3.0, 0.0, -0.5)]:
        assert ned_to_enu(enu_to_ned(v)) == v
    # an east step is an east step in both; up is minus down
    assert enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)
    assert enu_to_ned((0.0, 0.0, 1.0))[2] == -1.0
    # the vehicle's NED origin at (1, 2, 0.5) in the world
    origin = (1.0, 2.0, 0.5)
    assert position_enu_to_ned((5.0, 7.0, 1.5), origin) == (5.0, 4.0, -1.0)
    assert position_ned_to_enu((5.0, 4.0, -1.0), origin) == (5.0, 7.0, 1.5)


@pytest.mark.parametrize(
    ("yaw_enu", "yaw_ned"),
    [
        (0.0, math.pi / 2),  # facing east
        (math.pi / 2, 0.0),  # facing north
        (math.pi, -math.pi / 2),  # facing west
        (-math.pi / 2, -math.pi),  # facing south: pi, wrapped to -pi
        (3 * math.pi / 4, -math.pi / 4),  # north-west
        (-3 * math.pi / 4, -3 * math.pi / 4),  # south-west: 5 pi / 4, wrapped
        (2 * math.pi, math.pi / 2),  # a full turn is no turn
    ],
)
def test_yaw_counter_clockwise_from_east_becomes_clockwise_from_north(
    yaw_enu: float, yaw_ned: float
) -> None:
    assert yaw_enu_to_ned(yaw_enu) == pytest.approx(yaw_ned, abs=1e-12)
    assert -math.pi <= yaw_enu_to_ned(yaw_enu) < math.pi
    assert math.cos(yaw_ned_to_enu(yaw_ned) - yaw_enu) == pytest.approx(1.0)


def test_wrap_pi_is_half_open() -> None:
    assert wrap_pi(math.pi) == -math.pi
    assert wrap_pi(-math.pi) == -math.pi
    for a in [x * 0.37 for x in range(-40, 40)]:
        w = wrap_pi(a)
        assert -math.pi <= w < math.pi and math.sin(w) == pytest.approx(math.sin(a))
        back = yaw_ned_to_enu(yaw_enu_to_ned(w))
        assert math.remainder(back - w, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_type_mask_uses_position_velocity_and_yaw_only() -> None:
    m = mavlink2
    used = [
        m.POSITION_TARGET_TYPEMASK_X_IGNORE,
        m.POSITION_TARGET_TYPEMASK_Y_IGNORE,
        m.POSITION_TARGET_TYPEMASK_Z_IGNORE,
        m.POSITION_TARGET_TYPEMASK_VX_IGNORE,
        m.POSITION_TARGET_TYPEMASK_VY_IGNORE,
        m.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        m.POSITION_TARGET_TYPEMASK_FORCE_SET,
        m.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
    ]
    ignored = [
        m.POSITION_TARGET_TYPEMASK_AX_IGNORE,
        m.POSITION_TARGET_TYPEMASK_AY_IGNORE,
        m.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
        m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
    ]
    assert TYPE_MASK_POS_VEL_YAW == 0b1001_1100_0000 == 2496
    assert all(not TYPE_MASK_POS_VEL_YAW & bit for bit in used)
    assert all(TYPE_MASK_POS_VEL_YAW & bit for bit in ignored)
    assert TYPE_MASK_POS_VEL == TYPE_MASK_POS_VEL_YAW | m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    assert hold_target((1.0, 2.0, 3.0), None).type_mask == TYPE_MASK_POS_VEL
    assert hold_target((1.0, 2.0, 3.0), 0.5).type_mask == TYPE_MASK_POS_VEL_YAW


def test_a_setpoint_is_sent_as_its_ned_target() -> None:
    sp = DroneSetpoint(
        t=1.0, tick=None, position=(4.0, 1.5, 1.0), velocity=(0.5, -0.25, 0.125), yaw=0.3
    )
    origin = (1.0, -1.0, 0.0)
    target = target_from_setpoint(sp, origin)
    assert target == NedTarget(
        position=(2.5, 3.0, -1.0), velocity=(-0.25, 0.5, -0.125), yaw=math.pi / 2 - 0.3
    )
    codec = new_codec(245, 191)
    msg = position_target_message(codec, target, time_boot_ms=1234, system=7, component=1)
    decoded = mavlink2.MAVLink(None).parse_buffer(msg.pack(codec))
    assert decoded is not None and len(decoded) == 1
    got = decoded[0]
    assert got.get_type() == TARGET
    assert (got.get_srcSystem(), got.get_srcComponent()) == (245, 191)
    assert (got.target_system, got.target_component, got.time_boot_ms) == (7, 1, 1234)
    assert got.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert got.type_mask == TYPE_MASK_POS_VEL_YAW
    assert (got.x, got.y, got.z) == (2.5, 3.0, -1.0)
    assert (got.vx, got.vy, got.vz) == (-0.25, 0.5, -0.125)
    assert (got.afx, got.afy, got.afz, got.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
    assert got.yaw == _f32(math.pi / 2 - 0.3)


def test_the_vehicles_ned_state_is_an_enu_pose() -> None:
    pose = pose_from_ned(
        12.5, (2.0, 1.0, -3.0), (0.5, -0.25, 1.0), 0.0, 0.25, origin_enu=(1.0, 1.0, 0.0)
    )
    assert pose == Pose(
        t=12.5,
        tick=None,
        position=(2.0, 3.0, 3.0),
        velocity=(-0.25, 0.5, -1.0),
        yaw=math.pi / 2,
        yaw_rate=-0.25,
    )
    assert pose_from_ned(0.0, (0, 0, 0), (0, 0, 0), None, None).yaw == 0.0


def test_flight_modes_read_and_requested() -> None:
    custom = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert mode_name(PX4, custom | armed, 6 << 16) == "OFFBOARD"
    assert mode_name(PX4, custom, (6 << 24) | (4 << 16)) == "AUTO.LAND"
    assert mode_name(PX4, custom, (1 << 24) | (3 << 16)) == "POSCTL"  # a POSCTL sub-mode
    assert mode_name(ARDUPILOT, custom, 4) == "GUIDED"
    assert mode_name(ARDUPILOT, custom, 99) == "custom_mode 99"
    assert mode_name(PX4, 0, 6 << 16) == f"custom_mode {6 << 16}"
    assert mode_request(PX4, "offboard") == (1.0, 6.0, 0.0)
    assert mode_request(PX4, "AUTO.LAND") == (1.0, 4.0, 6.0)
    assert mode_request(ARDUPILOT, "Guided") == (1.0, 4.0, 0.0)
    with pytest.raises(ValueError, match="PX4 has no mode 'warp'; known: MANUAL"):
        mode_request(PX4, "warp")
    with pytest.raises(ValueError, match="ArduCopter has no mode 'OFFBOARD'"):
        mode_request(ARDUPILOT, "OFFBOARD")
    with pytest.raises(ValueError, match="PX4 and ArduPilot only.*MAV_AUTOPILOT_GENERIC"):
        mode_request(mavlink2.MAV_AUTOPILOT_GENERIC, "offboard")


def test_devices_and_settings_are_checked() -> None:
    assert check_device("udpin:127.0.0.1:14540") == ("udpin:127.0.0.1:14540", 57600)
    assert check_device("udpout:localhost:14580")[0] == "udpout:localhost:14580"
    assert check_device("tcp:127.0.0.1:5760")[0] == "tcp:127.0.0.1:5760"
    assert check_device("/dev/ttyACM0,921600") == ("/dev/ttyACM0", 921600)
    for bad in ["udp://:14540", "127.0.0.1:14540", "udpin:127.0.0.1", "udpin:h:99999", ""]:
        with pytest.raises(ValueError, match="MAVLink device"):
            check_device(bad)
    with pytest.raises(ValueError, match="above 2 Hz"):
        MavlinkConfig(rate_hz=2.0)
    with pytest.raises(ValueError, match="must not be shorter than stale_s"):
        MavlinkConfig(stale_s=0.5, land_after_s=0.4)
    with pytest.raises(ValueError, match="source_system must be 1..255"):
        MavlinkConfig(source_system=0)
    with pytest.raises(ValueError, match="MAVLink device"):
        MavlinkConfig(device="serial")


# --- the failsafe state machine (times made up) ------------------------------------------------


class _Times:
    """Drives a Failsafe; the vehicle's heartbeat is fresh and it is armed unless told."""

    def __init__(self, **kw: float) -> None:
        self.fs = Failsafe(**{"stale_s": 0.3, "land_after_s": 2.0, "vehicle_timeout_s": 3.0, **kw})

    def __call__(
        self,
        now: float,
        setpoint_at: float | None,
        *,
        holding: bool = False,
        bus_at: float | None = None,
        vehicle_at: float | None = -1.0,
        armed: bool = True,
    ) -> tuple[Action, str, bool]:
        heard = [t for t in (setpoint_at, bus_at) if t is not None]
        d = self.fs.update(
            now,
            setpoint_at=setpoint_at,
            plan_holding=holding,
            plan_reason="mission aborted" if holding else "",
            bus_at=max(heard) if heard else None,
            vehicle_at=now if vehicle_at == -1.0 else vehicle_at,
            armed=armed,
        )
        return d.action, d.reason, d.changed


def test_failsafe_holds_on_stale_setpoints_and_follows_when_they_resume() -> None:
    f = _Times()
    assert f(0.0, None, vehicle_at=None)[:2] == (Action.IDLE, "no vehicle heartbeat yet")
    assert f(1.0, None)[:2] == (Action.HOLD, "no setpoint yet")
    assert f(10.0, 10.0) == (Action.FOLLOW, "setpoints fresh", True)
    assert f(10.25, 10.0) == (Action.FOLLOW, "setpoints fresh", False)  # 0.25 s old: fresh
    assert f(10.5, 10.0) == (Action.HOLD, "setpoints stale (over 0.3 s old)", True)
    assert f(11.0, 10.0)[0] is Action.HOLD
    assert f(11.0, 10.875) == (Action.FOLLOW, "setpoints fresh", True)
    # the drone agent's plan says it holds: hold, with its reason
    assert f(11.25, 11.25, holding=True) == (
        Action.HOLD,
        "drone agent holds: mission aborted",
        True,
    )
    assert f(11.5, 11.5)[0] is Action.FOLLOW


def test_failsafe_lands_on_estop_until_reset() -> None:
    f = _Times()
    assert f(1.0, 1.0)[0] is Action.FOLLOW
    f.fs.estop()
    assert f(1.05, 1.05) == (Action.LAND, "emergency stop", True)
    assert f(60.0, 60.0, vehicle_at=None)[:2] == (Action.LAND, "emergency stop")  # latched
    f.fs.reset(60.0)
    # a setpoint from before the reset does not count
    assert f(60.1, 60.0)[:2] == (Action.HOLD, "no setpoint yet")
    assert f(60.2, 60.15)[0] is Action.FOLLOW
    # an emergency stop lands even a vehicle that is not heard (the command is retried)
    f.fs.estop()
    assert f(61.0, 61.0, vehicle_at=None)[0] is Action.LAND


def test_failsafe_lands_an_armed_vehicle_when_the_bus_goes_silent() -> None:
    f = _Times()
    assert f(1.0, 1.0)[0] is Action.FOLLOW
    assert f(2.5, 1.0)[0] is Action.HOLD
    assert f(3.0, 1.0)[0] is Action.HOLD  # exactly 2.0 s: not yet
    assert f(3.25, 1.0) == (Action.LAND, "bus silent for more than 2 s", True)
    assert f(3.5, 3.5)[0] is Action.LAND  # the bus back does not undo it
    # disarmed, never engaged, or still hearing plans: no landing
    g = _Times()
    assert g(1.0, 1.0, armed=False)[0] is Action.FOLLOW
    assert g(10.0, 1.0, armed=False)[0] is Action.HOLD
    h = _Times()
    assert h(10.0, None)[:2] == (Action.HOLD, "no setpoint yet")
    k = _Times()
    assert k(1.0, 1.0)[0] is Action.FOLLOW
    assert k(10.0, 1.0, bus_at=9.9)[:2] == (Action.HOLD, "setpoints stale (over 0.3 s old)")


def test_failsafe_idles_while_the_vehicle_heartbeat_is_lost() -> None:
    f = _Times()
    assert f(1.0, 1.0, vehicle_at=1.0)[0] is Action.FOLLOW
    assert f(4.0, 4.0, vehicle_at=1.0)[0] is Action.FOLLOW  # 3.0 s: not yet lost
    assert f(4.25, 4.25, vehicle_at=1.0) == (
        Action.IDLE,
        "vehicle heartbeat lost (none for 3 s)",
        True,
    )
    assert f(4.5, 4.5, vehicle_at=4.5)[0] is Action.FOLLOW
    with pytest.raises(ValueError, match="land_after_s"):
        Failsafe(stale_s=0.3, land_after_s=0.2, vehicle_timeout_s=1.0)


# --- a vehicle on UDP loopback -----------------------------------------------------------------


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


class Feed:
    """The bus's side of the adapter without a bus: what the test hands in, stamped on receipt
    (as ``Latest`` does), and a drone agent thread that sends ``setpoint`` (and ``plan``) at
    50 Hz while ``active`` is set."""

    def __init__(self, setpoint: DroneSetpoint) -> None:
        self.lock = threading.Lock()
        self.setpoint: DroneSetpoint = setpoint
        self.plan: DronePlan | None = None
        self.active = threading.Event()
        self._in: dict[str, tuple[Any, float]] = {}
        self._missions: list[MissionCommand] = []
        # what the adapter would publish on keys.drone_pose
        self.poses: list[Pose] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._agent, name="fake-agent", daemon=True)
        self._thread.start()

    def _agent(self) -> None:
        while not self._stop.wait(0.02):
            if self.active.is_set():
                with self.lock:
                    now = time.monotonic()
                    self._in["setpoint"] = (self.setpoint, now)
                    if self.plan is not None:
                        self._in["plan"] = (self.plan, now)

    def on_pose(self, pose: Pose) -> None:
        self.poses.append(pose)

    def mission(self, action: str) -> None:
        with self.lock:
            self._missions.append(MissionCommand(action=action))  # type: ignore[arg-type]

    def __call__(self, now: float) -> Inputs:
        with self.lock:
            sp, sp_at = self._in.get("setpoint", (None, None))
            plan, plan_at = self._in.get("plan", (None, None))
            missions, self._missions = tuple(self._missions), []
        return Inputs(setpoint=sp, setpoint_at=sp_at, plan=plan, plan_at=plan_at, missions=missions)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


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


@contextlib.contextmanager
def _flight(
    autopilot: int = PX4, setpoint: DroneSetpoint = SETPOINT, **cfg: Any
) -> Iterator[tuple[MavlinkAdapter, FakeVehicle, Feed]]:
    """An adapter listening on a free UDP port (as for PX4 SITL), its loop running on a
    ``Feed``, and a vehicle sending to it; all closed afterwards."""
    port = _free_port(socket.SOCK_DGRAM)
    config = MavlinkConfig(device=f"udpin:127.0.0.1:{port}", **cfg)
    stop = threading.Event()
    feed = Feed(setpoint)
    with MavlinkAdapter(config) as adapter:
        vehicle = FakeVehicle(("127.0.0.1", port), autopilot=autopilot)
        thread = threading.Thread(target=adapter.run, args=(stop, feed, feed.on_pose), daemon=True)
        thread.start()
        try:
            assert _until(lambda: adapter.vehicle.system == 1), "the adapter never saw the vehicle"
            yield adapter, vehicle, feed
        finally:
            stop.set()
            thread.join(5.0)
            feed.close()
            vehicle.close()
            assert not thread.is_alive(), "the adapter's loop did not stop"


def test_heartbeats_at_1_hz_and_a_steady_stream_of_exact_targets() -> None:
    with _flight() as (adapter, vehicle, feed):
        feed.active.set()
        assert _until(lambda: len(vehicle.of("HEARTBEAT")) >= 3, timeout=4.5)
        beats = vehicle.of("HEARTBEAT")
        gaps = [b.at - a.at for a, b in itertools.pairwise(beats)]
        assert all(0.7 < g < 1.3 for g in gaps), gaps
        assert 0.9 < (beats[-1].at - beats[0].at) / len(gaps) < 1.1, gaps
        hb = beats[-1].msg
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert hb.system_status == mavlink2.MAV_STATE_ACTIVE
        # 20 Hz between the first and the last heartbeat, every one the setpoint in NED
        window = [r for r in vehicle.of(TARGET) if beats[0].at <= r.at <= beats[-1].at]
        rate = len(window) / (beats[-1].at - beats[0].at)
        assert 15.0 < rate < 21.5, rate
        assert all(_is_setpoint(r.msg) for r in window)
        assert adapter.action is Action.FOLLOW
        # the pose stream was asked for, once each, and the vehicle accepted
        intervals = vehicle.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert sorted((int(c.param1), c.param2) for c in intervals) == [
            (mavlink2.MAVLINK_MSG_ID_ATTITUDE, pytest.approx(1e6 / 30)),
            (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, pytest.approx(1e6 / 30)),
        ]
        # and the vehicle's pose comes back in ENU, each one as it comes (25 Hz here)
        in_window = [p for p in feed.poses if p.t >= feed.poses[-1].t - 2.0]
        assert len(in_window) > 30, len(in_window)
        pose = feed.poses[-1]
        assert pose.tick is None and abs(pose.t - time.time()) < 1.0
        assert pose.position == (-2.25, 1.5, 1.0) and pose.velocity == (0.5, 0.25, 0.125)
        assert pose.yaw == pytest.approx(math.pi / 2 - 0.5) and pose.yaw_rate == -0.125
        state = adapter.vehicle
        assert state.heartbeat_age(time.monotonic()) is not None
        assert state.heartbeat_age(time.monotonic()) < 0.5  # type: ignore[operator]
        assert (state.autopilot, state.mode, state.armed) == (PX4, "POSCTL", False)
        status = adapter.status(time.monotonic())
        assert status["action"] == "follow" and status["mode"] == "POSCTL"
        assert status["armed"] is False and status["heartbeat_age_s"] < 0.5
    vehicle.check_everything_decoded()


@pytest.mark.parametrize(
    ("autopilot", "mode", "params"),
    [(PX4, "OFFBOARD", (1.0, 6.0, 0.0)), (ARDUPILOT, "GUIDED", (1.0, 4.0, 0.0))],
    ids=["px4", "ardupilot"],
)
def test_arming_and_mode_requests_are_acknowledged_and_read_back(
    autopilot: int, mode: str, params: tuple[float, float, float]
) -> None:
    with _flight(autopilot=autopilot) as (adapter, vehicle, _):
        assert adapter.vehicle.mode == ("POSCTL" if autopilot == PX4 else "LOITER")
        adapter.request_offboard()
        (cmd,) = vehicle.commands(mavlink2.MAV_CMD_DO_SET_MODE)
        assert (cmd.param1, cmd.param2, cmd.param3, cmd.confirmation) == (*params, 0)
        assert _until(lambda: adapter.vehicle.mode == mode)
        adapter.arm()
        assert _until(lambda: adapter.vehicle.armed)
        adapter.disarm()
        assert _until(lambda: not adapter.vehicle.armed)
        arms = vehicle.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert [c.param1 for c in arms] == [1.0, 0.0]
    vehicle.check_everything_decoded()


def test_refusals_and_silence_raise_clear_errors() -> None:
    with _flight(command_timeout_s=0.2, command_tries=2) as (adapter, vehicle, _):
        vehicle.results[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] = mavlink2.MAV_RESULT_DENIED
        vehicle.texts[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] = "Arming denied: no RC"
        with pytest.raises(
            CommandRefusedError,
            match=r"the vehicle refused ARM \(MAV_RESULT_DENIED\): Arming denied: no RC",
        ) as refused:
            adapter.arm()
        assert refused.value.result == mavlink2.MAV_RESULT_DENIED
        vehicle.unanswered.add(mavlink2.MAV_CMD_DO_SET_MODE)
        t0 = time.monotonic()
        with pytest.raises(
            CommandTimeoutError,
            match=r"did not acknowledge mode OFFBOARD .*no COMMAND_ACK after 2 tries of 0.2 s",
        ):
            adapter.request_offboard()
        assert 0.35 < time.monotonic() - t0 < 1.5
        tries = vehicle.commands(mavlink2.MAV_CMD_DO_SET_MODE)
        assert [c.confirmation for c in tries] == [0, 1]
        with pytest.raises(ValueError, match="PX4 has no mode 'warp'"):
            adapter.set_mode("warp")
        # in progress first, then accepted
        vehicle.results.clear()
        vehicle.texts.clear()
        vehicle.in_progress.add(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
        adapter.arm()
        assert _until(lambda: adapter.vehicle.armed)
        assert not adapter.vehicle.mode.startswith("OFFBOARD")
    vehicle.check_everything_decoded()
    # nobody there
    with MavlinkAdapter(
        MavlinkConfig(device=f"udpin:127.0.0.1:{_free_port(socket.SOCK_DGRAM)}")
    ) as lonely:
        with pytest.raises(MavlinkError, match="no vehicle heartbeat yet"):
            lonely.arm()
        with pytest.raises(MavlinkError, match="no vehicle heartbeat yet"):
            lonely.set_mode("OFFBOARD")


def test_failsafes_hold_in_place_land_on_estop_and_recover() -> None:
    with _flight() as (adapter, vehicle, feed):
        hold_yaw = 0.5  # the vehicle's heading (ATTITUDE) when the hold begins
        # before any setpoint: a hold where the vehicle is, so offboard can be entered
        assert _until(
            lambda: _is_target(vehicle.last_target(), vehicle.position, (0, 0, 0), hold_yaw)
        )
        assert adapter.decision is not None and adapter.decision.reason == "no setpoint yet"
        feed.active.set()
        assert _until(lambda: _is_setpoint(vehicle.last_target()))
        assert adapter.action is Action.FOLLOW

        # setpoints stop: after the stale limit the vehicle holds where it is then
        vehicle.position = (3.0, 4.0, -2.0)
        assert _until(lambda: adapter.vehicle.position_ned == (3.0, 4.0, -2.0))
        feed.active.clear()
        stopped = time.monotonic()
        assert _until(lambda: adapter.action is Action.HOLD)
        assert 0.25 < time.monotonic() - stopped < 1.5
        vehicle.position = (9.0, 9.0, -9.0)  # the hold does not follow the vehicle

        def holds() -> list[Any]:
            return [m for m in vehicle.targets_since(stopped) if not _is_setpoint(m)]

        assert _until(lambda: len(holds()) >= 8)
        assert all(_is_target(m, (3.0, 4.0, -2.0), (0, 0, 0), hold_yaw) for m in holds())
        after = [_is_setpoint(m) for m in vehicle.targets_since(stopped)]
        assert after == sorted(after, reverse=True)  # setpoints, then only the hold

        # setpoints resume: follow again
        feed.active.set()
        assert _until(lambda: _is_setpoint(vehicle.last_target()))
        assert adapter.action is Action.FOLLOW

        # the drone agent's plan says it holds
        with feed.lock:
            feed.plan = _plan(SETPOINT, holding=True, reason="mission aborted")
        assert _until(lambda: adapter.action is Action.HOLD)
        assert adapter.decision is not None
        assert adapter.decision.reason == "drone agent holds: mission aborted"
        assert _until(
            lambda: _is_target(vehicle.last_target(), (9.0, 9.0, -9.0), (0, 0, 0), hold_yaw)
        )
        with feed.lock:
            feed.plan = _plan(SETPOINT)
        assert _until(lambda: _is_setpoint(vehicle.last_target()))

        # emergency stop: LAND, acknowledged, and no more targets
        feed.mission("estop")
        assert _until(lambda: len(vehicle.commands(mavlink2.MAV_CMD_NAV_LAND)) == 1)
        assert _until(lambda: adapter.action is Action.LAND)
        assert _until(lambda: adapter.vehicle.mode == "AUTO.LAND")
        sent = adapter.targets_sent
        time.sleep(0.4)
        assert adapter.targets_sent == sent
        assert adapter.status(time.monotonic())["action"] == "land"
        assert len(vehicle.commands(mavlink2.MAV_CMD_NAV_LAND)) == 1  # accepted: not resent
        assert len(vehicle.of("HEARTBEAT")) >= 1

        # reset: the fresh setpoints are followed again
        reset = time.monotonic()
        feed.mission("reset")
        assert _until(lambda: any(_is_setpoint(m) for m in vehicle.targets_since(reset)))
        assert adapter.action is Action.FOLLOW
    vehicle.check_everything_decoded()


def test_a_silent_bus_lands_an_armed_vehicle() -> None:
    with _flight(stale_s=0.2, land_after_s=0.6) as (adapter, vehicle, feed):
        vehicle.armed = True
        feed.active.set()
        assert _until(lambda: adapter.vehicle.armed and _is_setpoint(vehicle.last_target()))
        feed.active.clear()
        silent = time.monotonic()
        assert _until(lambda: vehicle.commands(mavlink2.MAV_CMD_NAV_LAND) != [])
        assert 0.55 < time.monotonic() - silent < 2.0
        assert adapter.decision is not None
        assert adapter.decision.reason == "bus silent for more than 0.6 s"
    vehicle.check_everything_decoded()


def test_a_lost_vehicle_heartbeat_stops_the_stream(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="agents.drone.mavlink"):
        with _flight(vehicle_timeout_s=0.5) as (adapter, vehicle, feed):
            feed.active.set()
            assert _until(lambda: _is_setpoint(vehicle.last_target()))
            vehicle.beating = False
            assert _until(lambda: adapter.action is Action.IDLE)
            sent = adapter.targets_sent
            time.sleep(0.3)
            assert adapter.targets_sent == sent and adapter.action is Action.IDLE
            assert "action IDLE: vehicle heartbeat lost (none for 0.5 s)" in caplog.text
            vehicle.beating = True
            assert _until(
                lambda: _is_setpoint(vehicle.last_target()) and adapter.action is Action.FOLLOW
            )
            assert "vehicle heartbeat back" in caplog.text
            # on the new connection the pose stream is asked for again
            assert _until(lambda: len(vehicle.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)) == 4)
    vehicle.check_everything_decoded()


# --- on a real Zenoh router ------------------------------------------------------------------


@pytest.fixture
def keys() -> Keys:
    return Keys(fleet=f"mav{os.getpid()}x{next(_fleets)}")


def _client(router: str) -> BusConfig:
    return BusConfig(connect=(router,), lease_ms=1000)


@contextlib.contextmanager
def _drone_agent(bus: Bus, keys: Keys, sp: DroneSetpoint) -> Iterator[None]:
    """Publishes ``sp`` and a plan that does not hold at 50 Hz, as the drone agent would."""
    stop = threading.Event()
    plan = _plan(sp)

    def loop() -> None:
        while not stop.wait(0.02):
            bus.publish(keys.drone_setpoint, sp)
            bus.publish(keys.drone_plan, plan)

    thread = threading.Thread(target=loop, name="drone-agent", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def test_the_adapter_on_a_real_zenoh_router(router: str, keys: Keys) -> None:
    """Setpoints from the bus reach the vehicle in NED, its pose comes back on the bus in
    ENU, and an emergency stop on the mission key lands it."""
    port = _free_port(socket.SOCK_DGRAM)
    cfg = MavlinkConfig(device=f"udpin:127.0.0.1:{port}")
    stop = threading.Event()
    with (
        Bus(_client(router), keys, "agent") as agent,
        Bus(_client(router), keys, "adapter") as bus,
    ):
        node = MavlinkNode(bus, keys, cfg)
        vehicle = FakeVehicle(("127.0.0.1", port))
        thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
        thread.start()
        try:
            poses = agent.latest(keys.drone_pose, Pose)
            alive = agent.alive()
            with _drone_agent(agent, keys, SETPOINT):
                assert _until(lambda: _is_setpoint(vehicle.last_target()), timeout=10.0)
                assert node.adapter.action is Action.FOLLOW
                pose = poses.wait(timeout=WAIT_S)
                assert pose is not None and pose.tick is None
                assert pose.position == (-2.25, 1.5, 1.0)
                assert pose.velocity == (0.5, 0.25, 0.125)
                assert pose.yaw == pytest.approx(math.pi / 2 - 0.5)
                assert abs(pose.t - time.time()) < 2.0
                assert alive.wait_for({"mavlink/1"}, timeout=WAIT_S)
                agent.publish(keys.mission, MissionCommand(action="estop"))
                assert _until(lambda: vehicle.commands(mavlink2.MAV_CMD_NAV_LAND) != [])
                assert _until(lambda: node.adapter.action is Action.LAND)
        finally:
            stop.set()
            thread.join(5.0)
            node.close()
            vehicle.close()
        assert not thread.is_alive()
        assert node.poses > 0
    vehicle.check_everything_decoded()


def _swarmvlm() -> str:
    return str(Path(sys.executable).with_name("swarmvlm"))


def test_mavlink_help_runs() -> None:
    out = subprocess.run(
        [_swarmvlm(), "mavlink", "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    for flag in ("--device", "--rate-hz", "--stale-s", "--land-after-s", "--source-system"):
        assert flag in out.stdout
    assert "--connect" in out.stdout and "--fleet" in out.stdout
    # bad settings are one-line errors, before anything is opened
    for args, message in [
        (["--device", "udp://:14540"], "MAVLink device 'udp://:14540' is not udpin:HOST:PORT"),
        (["--rate-hz", "1"], "rate_hz must be above 2 Hz"),
    ]:
        out = subprocess.run(
            [_swarmvlm(), "mavlink", *args], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 2 and message in out.stderr, out.stderr


def test_the_mavlink_command_streams_and_stops_cleanly_on_sigterm(
    router: str, keys: Keys, tmp_path: Path
) -> None:
    """``swarmvlm mavlink`` as a process, sending first (udpout) to a vehicle; SIGTERM stops it
    within 2 s with status 0, and its bus session is closed (its liveliness token goes)."""
    vehicle = FakeVehicle(None)
    log = (tmp_path / "mavlink.log").open("w")
    cmd = [
        _swarmvlm(),
        "mavlink",
        "--device",
        f"udpout:127.0.0.1:{vehicle.port}",
        "--connect",
        router,
        "--fleet",
        keys.fleet,
        "--rate-hz",
        "25",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        with Bus(_client(router), keys, "agent") as agent:
            alive = agent.alive()
            with _drone_agent(agent, keys, SETPOINT):
                assert _until(
                    lambda: sum(_is_setpoint(m) for m in vehicle.targets_since(0.0)) >= 5,
                    timeout=20.0,
                ), (tmp_path / "mavlink.log").read_text()
                assert alive.wait_for({"mavlink/1"}, timeout=WAIT_S)
                t0 = time.monotonic()
                proc.send_signal(signal.SIGTERM)
                rc = proc.wait(timeout=5.0)
                assert time.monotonic() - t0 < 2.0
                assert rc == 0, (tmp_path / "mavlink.log").read_text()
                assert alive.wait_gone({"mavlink/1"}, timeout=1.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        log.close()
        vehicle.close()
    text = (tmp_path / "mavlink.log").read_text()
    assert "action FOLLOW: setpoints fresh" in text and "MAVLink link on" in text
    vehicle.check_everything_decoded()
