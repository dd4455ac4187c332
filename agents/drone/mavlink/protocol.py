"""The MAVLink side of the adapter that needs no link: tables, constants and messages.

Pure: pymavlink's MAVLink 2 codec of the common dialect builds and names messages here, and
nothing is sent or received. What is here: the POSITION_TARGET type masks, the autopilots'
flight-mode tables (PX4's ``custom_mode`` main/sub modes, ArduCopter's mode numbers) and the
offboard mode of each, the device syntax (``check_device``), the messages the adapter sends
(HEARTBEAT, SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG), the names of results and commands,
and the conversion of the drone agent's ``DroneSetpoint`` (world ENU) into a ``NedTarget``
(MAV_FRAME_LOCAL_NED) and of the vehicle's state back into a ``Pose`` (world ENU), with the
frames of :mod:`agents.drone.mavlink.frames`. Positions in m, velocities in m/s, headings in
rad; MAVLink carries float32, so a value comes back rounded to float32.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink.frames import (
    ZERO3,
    enu_to_ned,
    ned_to_enu,
    position_enu_to_ned,
    position_ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from shared.messages import DroneSetpoint, Pose, Vec3

# A decoded or built pymavlink message, and pymavlink's MAVLink codec (pymavlink ships no
# type information, so both are Any; every use is wrapped in a typed function below)
MavMessage = Any
Codec = Any

# POSITION_TARGET_TYPEMASK: position and velocity used, acceleration/force and yaw rate ignored
TYPE_MASK_POS_VEL_YAW: int = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
# the same with the yaw ignored too (a hold while the vehicle's heading is unknown)
TYPE_MASK_POS_VEL: int = TYPE_MASK_POS_VEL_YAW | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE

# heartbeat types that are not a vehicle (ground stations, companions, payloads)
_NOT_VEHICLES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
        mavlink2.MAV_TYPE_CAMERA,
    }
)
PX4 = mavlink2.MAV_AUTOPILOT_PX4
ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

# PX4 custom_mode = sub_mode << 24 | main_mode << 16 (px4_custom_mode.h); name -> (main, sub)
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_PX4_AUTO = 4
# ArduCopter's mode numbers (custom_mode); name -> number
ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "POSHOLD": 16,
    "BRAKE": 17,
    "SMART_RTL": 21,
}
# the mode in which each autopilot follows a stream of position targets
OFFBOARD_MODES: dict[int, str] = {PX4: "OFFBOARD", ARDUPILOT: "GUIDED"}

_NET_DEVICE = re.compile(r"(udpin|udpout|udp|tcp|tcpin):([A-Za-z0-9_.-]+):([0-9]{1,5})")
_SERIAL_DEVICE = re.compile(r"(/dev/[^,\s]+|COM[0-9]+)(?:,([0-9]+))?")
DEFAULT_BAUD = 57600


# --- targets and poses (the frames' conversions applied to the messages) ---------------


@dataclass(frozen=True)
class NedTarget:
    """One position target for the vehicle, in MAV_FRAME_LOCAL_NED."""

    # position (3,) [m; vehicle local NED]
    position: Vec3
    # velocity feed-forward (3,) [m/s; NED]
    velocity: Vec3
    # heading [rad], clockwise from north; None leaves the heading alone
    yaw: float | None

    @property
    def type_mask(self) -> int:
        """POSITION_TARGET_TYPEMASK for this target: position, velocity, and yaw if given."""
        return TYPE_MASK_POS_VEL if self.yaw is None else TYPE_MASK_POS_VEL_YAW


def target_from_setpoint(sp: DroneSetpoint, origin_enu: Vec3 = ZERO3) -> NedTarget:
    """The drone agent's setpoint (ENU, world) as a NED target."""
    return NedTarget(
        position=position_enu_to_ned(sp.position, origin_enu),
        velocity=enu_to_ned(sp.velocity),
        yaw=yaw_enu_to_ned(sp.yaw),
    )


def hold_target(position_ned: Vec3, yaw_ned: float | None) -> NedTarget:
    """A position hold: stay at ``position_ned`` [m; NED] with zero velocity."""
    return NedTarget(position=position_ned, velocity=ZERO3, yaw=yaw_ned)


def pose_from_ned(
    t: float,
    position_ned: Vec3,
    velocity_ned: Vec3,
    yaw_ned: float | None,
    yaw_rate_ned: float | None,
    origin_enu: Vec3 = ZERO3,
) -> Pose:
    """The vehicle's state as the project's ``Pose`` (world ENU, ``tick`` None).

    ``t`` [s] is the wall time; an unknown yaw is reported as 0 (east). The yaw rate is the
    body rate about the down axis, negated (exact in level flight)."""
    return Pose(
        t=t,
        tick=None,
        position=position_ned_to_enu(position_ned, origin_enu),
        velocity=ned_to_enu(velocity_ned),
        yaw=0.0 if yaw_ned is None else yaw_ned_to_enu(yaw_ned),
        yaw_rate=0.0 if yaw_rate_ned is None else -float(yaw_rate_ned),
    )


# --- MAVLink messages and names (pure: pymavlink's codec, no I/O) ---------------------------


def new_codec(source_system: int, source_component: int, file: Any = None) -> Codec:
    """A MAVLink 2 codec of the common dialect; ``codec.send(msg)`` writes to ``file``
    (without one, ``msg.pack(codec)`` gives the bytes)."""
    codec = mavlink2.MAVLink(file, srcSystem=source_system, srcComponent=source_component)
    codec.robust_parsing = True
    return codec


def heartbeat_message(codec: Codec) -> MavMessage:
    """Our HEARTBEAT: an onboard controller, no autopilot of its own, active."""
    return codec.heartbeat_encode(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        mavlink2.MAV_STATE_ACTIVE,
    )


def position_target_message(
    codec: Codec, target: NedTarget, *, time_boot_ms: int, system: int, component: int
) -> MavMessage:
    """SET_POSITION_TARGET_LOCAL_NED for ``target``, addressed to ``system``/``component``."""
    return codec.set_position_target_local_ned_encode(
        time_boot_ms & 0xFFFFFFFF,
        system,
        component,
        mavlink2.MAV_FRAME_LOCAL_NED,
        target.type_mask,
        *target.position,
        *target.velocity,
        0.0,
        0.0,
        0.0,
        0.0 if target.yaw is None else target.yaw,
        0.0,
    )


def command_long_message(
    codec: Codec,
    *,
    system: int,
    component: int,
    command: int,
    params: Sequence[float],
    confirmation: int = 0,
) -> MavMessage:
    """COMMAND_LONG with up to seven parameters (the rest 0)."""
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 parameters, got {len(params)}")
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return codec.command_long_encode(system, component, command, confirmation & 0xFF, *p)


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink2.enums.get(enum, {}).get(value)
    return str(entry.name) if entry is not None else f"{enum} {value}"


def result_name(result: int) -> str:
    """``MAV_RESULT_DENIED`` for 2, and so on."""
    return _enum_name("MAV_RESULT", result)


def command_name(command: int) -> str:
    """``MAV_CMD_NAV_LAND`` for 21, and so on."""
    return _enum_name("MAV_CMD", command)


def is_vehicle_heartbeat(mav_type: int, autopilot: int) -> bool:
    """A heartbeat of an autopilot, not of a ground station, a companion or a payload."""
    return mav_type not in _NOT_VEHICLES and autopilot != mavlink2.MAV_AUTOPILOT_INVALID


def mode_name(autopilot: int | None, base_mode: int, custom_mode: int) -> str:
    """The flight mode a heartbeat reports: ``OFFBOARD``, ``AUTO.LAND`` (PX4), ``GUIDED``
    (ArduCopter), or ``custom_mode N`` where the autopilot or the mode is not known here."""
    if base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if autopilot == PX4:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            key = (main, sub if main == _PX4_AUTO else 0)
            for name, value in PX4_MODES.items():
                if value == key:
                    return name
        elif autopilot == ARDUPILOT:
            for name, number in ARDUCOPTER_MODES.items():
                if number == custom_mode:
                    return name
    return f"custom_mode {custom_mode}"


def mode_request(autopilot: int | None, name: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE's first three parameters (base mode, custom mode, custom sub mode)
    for the mode ``name`` (case-insensitive) of this autopilot; ValueError if unknown."""
    upper = name.strip().upper()
    custom = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if autopilot == PX4:
        if upper not in PX4_MODES:
            raise ValueError(f"PX4 has no mode {name!r}; known: {', '.join(PX4_MODES)}")
        main, sub = PX4_MODES[upper]
        return (custom, float(main), float(sub))
    if autopilot == ARDUPILOT:
        if upper not in ARDUCOPTER_MODES:
            raise ValueError(
                f"ArduCopter has no mode {name!r}; known: {', '.join(ARDUCOPTER_MODES)}"
            )
        return (custom, float(ARDUCOPTER_MODES[upper]), 0.0)
    raise ValueError(
        "mode requests know PX4 and ArduPilot only; this vehicle's autopilot is "
        + ("not known yet" if autopilot is None else _enum_name("MAV_AUTOPILOT", autopilot))
    )


def check_device(device: str) -> tuple[str, int]:
    """``(device for pymavlink, baud)`` for ``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
    ``udp:``, ``tcp:``, ``tcpin:`` or a serial port ``/dev/ttyACM0[,BAUD]``; ValueError else."""
    text = device.strip() if isinstance(device, str) else ""
    net = _NET_DEVICE.fullmatch(text)
    if net is not None:
        if int(net[3]) > 65535:
            raise ValueError(f"MAVLink device {device!r}: port {net[3]} is above 65535")
        return text, DEFAULT_BAUD
    serial = _SERIAL_DEVICE.fullmatch(text)
    if serial is not None:
        return serial[1], int(serial[2] or DEFAULT_BAUD)
    raise ValueError(
        f"MAVLink device {device!r} is not udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
        "or a serial port such as /dev/ttyACM0,921600"
    )
