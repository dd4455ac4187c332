"""The MAVLink adapter's pure parts (agents/drone/mavlink/ frames.py, protocol.py, failsafe.py).

Frame conversions between ENU and NED, the position target and its type mask, the vehicle's
state as a pose, flight modes, device and settings checks, and the failsafe state machine fed
with made-up times. No socket, thread or vehicle.
"""

from __future__ import annotations

import math

import pytest
from mavlink_fakes import ARDUPILOT, PX4, TARGET, _f32
from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink import (
    TYPE_MASK_POS_VEL,
    TYPE_MASK_POS_VEL_YAW,
    Action,
    Failsafe,
    MavlinkConfig,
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
from shared.messages import DroneSetpoint, Pose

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
