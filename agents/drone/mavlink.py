"""The MAVLink adapter: the drone agent flies a real PX4 or ArduPilot vehicle.

    swarmvlm router --listen tcp/127.0.0.1:7447
    swarmvlm mavlink --device udpin:127.0.0.1:14540 --connect tcp/127.0.0.1:7447   # PX4 SITL
    swarmvlm drone --timing realtime --connect tcp/127.0.0.1:7447

    with MavlinkAdapter(MavlinkConfig(device="udpin:127.0.0.1:14540")) as adapter:
        adapter.request_offboard()   # OFFBOARD on PX4, GUIDED on ArduPilot; raises if refused
        adapter.arm()
        adapter.run(stop, inputs, on_pose)

In ``sim`` the simulator's flight controller turns the drone agent's ``DroneSetpoint`` into
rotor speeds; with a real vehicle this adapter takes that place. It is a process of its own
(``swarmvlm mavlink``) between the bus and the autopilot:

======================================  ===================================================
on the bus (ENU, world frame)           over MAVLink (NED, the vehicle's local frame)
======================================  ===================================================
in: ``DroneSetpoint``,                  SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
``keys.drone_setpoint``                 position + velocity + yaw) at ``rate_hz`` (20 Hz)
in: ``DronePlan``, ``keys.drone_plan``  its ``holding`` flag holds the vehicle (see below)
in: ``MissionCommand``,                 ``estop`` lands the vehicle; ``reset`` releases
``keys.mission``                        the land latch afterwards
out: ``Pose``, ``keys.drone_pose``      from LOCAL_POSITION_NED (position, velocity) and
(``tick`` None, ``t`` wall time)        ATTITUDE (yaw, yaw rate), one per position received
(ours)                                  HEARTBEAT at 1 Hz, MAV_TYPE_ONBOARD_CONTROLLER
======================================  ===================================================

The vehicle's own HEARTBEAT gives its identity (the first heartbeat of an autopilot locks the
target system and component), the armed flag (``base_mode`` & MAV_MODE_FLAG_SAFETY_ARMED) and
the flight mode (``custom_mode``, decoded for PX4 and ArduCopter). Arming, disarming and mode
changes are COMMAND_LONGs (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE) answered by a
COMMAND_ACK: :meth:`MavlinkAdapter.arm` and friends block until the ack, resend on a timeout
(the confirmation field counting up), and raise :class:`CommandRefusedError` (with the result's
name and what the vehicle said in STATUSTEXT) or :class:`CommandTimeoutError`. On each
(re)connection the adapter asks for LOCAL_POSITION_NED and ATTITUDE at ``pose_rate_hz``
(MAV_CMD_SET_MESSAGE_INTERVAL), since a stale pose holds the drone agent.

Frames (CONTRACTS.md: the world is ENU, adapters convert at the edge). The vehicle's local NED
origin sits at ``origin_enu`` in the world (default the world's origin)::

    p_ned   = (y, x, -z) of (p_enu - origin_enu)      v_ned = (v_y, v_x, -v_z) of v_enu
    yaw_ned = wrap(pi/2 - yaw_enu)                    yaw_enu = wrap(pi/2 - yaw_ned)

(yaw_enu counter-clockwise from east, yaw_ned clockwise from north; wrap to [-pi, pi)); the
conversions are their own inverses. MAVLink carries float32, so a value comes back rounded to
float32.

Failsafes, a small state machine (:class:`Failsafe`) fed with receipt times on the monotonic
clock, evaluated once per stream period in this order (the first that applies wins):

==============================================  ======  =====================================
condition                                       action  what goes to the vehicle
==============================================  ======  =====================================
``mission estop`` came, or the bus was silent   LAND    MAV_CMD_NAV_LAND, resent until
(no setpoint or plan) for more than                     accepted (``land_tries``); no more
``land_after_s`` (default 2.0 s) while the              targets. Latched until ``mission
vehicle is armed, after a setpoint came                 reset``; the vehicle stays in its
                                                        land mode until someone changes it.
no vehicle heartbeat yet, or none for           IDLE    our heartbeat only; the loss and the
``vehicle_timeout_s`` (heartbeat lost)                  return are logged
no setpoint yet, setpoints older than           HOLD    the vehicle's position when the hold
``stale_s`` (default 0.3 s, as in the                   began, zero velocity, its yaw then:
contracts), or the newest plan (not older               a position hold, streamed on so the
than ``stale_s``) says ``holding``                      autopilot stays in offboard
otherwise                                       FOLLOW  each setpoint, converted to NED
==============================================  ======  =====================================

The bus-silence landing waits for an armed vehicle and a first setpoint, so a vehicle on the
ground, or an adapter started before the drone agent, only holds. Recovery is automatic from
HOLD (fresh setpoints, a plan that no longer holds) and from IDLE (heartbeats again); never
from LAND. Staleness is judged on the time a message was received (realtime: run the drone
agent with ``--timing realtime``). The drone agent itself holds on ``abort`` and ``estop``, so
its plan says ``holding`` too. When this process stops, the stream stops and the autopilot's
own offboard-loss failsafe takes over.

Pointing it at a vehicle
------------------------

PX4 SITL (``make px4_sitl gz_x500``): PX4's offboard link sends to UDP 14540 on localhost and
listens on 14580, so ``--device udpin:127.0.0.1:14540`` (listen where PX4 sends; we answer to
the address it came from) or ``--device udpout:127.0.0.1:14580`` (send to PX4's port first).
ArduPilot SITL (``sim_vehicle.py -v ArduCopter``): MAVProxy forwards to UDP 14550, so
``--device udpin:127.0.0.1:14550`` (if a ground station already holds 14550, give MAVProxy
``--out udp:127.0.0.1:14551`` and use that), or connect to the SITL binary directly with
``--device tcp:127.0.0.1:5760``. A real vehicle: its telemetry link (``udpin:0.0.0.0:PORT``
for a network radio, or a serial port ``/dev/ttyACM0,921600``, which needs pyserial).

What the vehicle must accept:

- A local position estimate (GPS, or motion capture through the autopilot's external vision
  input): position targets mean nothing without one. ArduPilot needs an EKF origin.
- The offboard mode: PX4 OFFBOARD accepts a switch only while targets stream (above 2 Hz; the
  adapter streams a hold from the first heartbeat on), and leaves it when the stream stops for
  ``COM_OF_LOSS_T`` seconds, doing ``COM_OBL_RC_ACT``. ArduCopter takes targets in GUIDED.
- Arming without a pilot's transmitter, if there is none (SITL, companion-only setups): PX4
  ``COM_RC_IN_MODE`` (and ``COM_RCL_EXCEPT`` for offboard), ArduPilot ``ARMING_CHECK`` and
  its RC failsafe (``FS_THR_ENABLE``); otherwise arming or the mode switch is refused, and the
  refusal, with the vehicle's STATUSTEXT, is the error you see.
- Our system id (``--source-system``, default 245) must not clash with another on the link;
  ArduPilot with ``SYSID_ENFORCE`` must be told to accept it (``SYSID_MYGCS``).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from types import TracebackType
from typing import TYPE_CHECKING, Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from shared.keys import Keys
from shared.messages import DronePlan, DroneSetpoint, MissionCommand, Pose, Vec3

if TYPE_CHECKING:
    from shared.bus import Bus

logger = logging.getLogger(__name__)

# A decoded or built pymavlink message, and pymavlink's MAVLink codec (pymavlink ships no
# type information, so both are Any; every use is wrapped in a typed function below)
MavMessage = Any
Codec = Any

TWO_PI = 2.0 * math.pi
ZERO3: Vec3 = (0.0, 0.0, 0.0)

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


# --- frames (pure) -------------------------------------------------------------------------


def wrap_pi(angle: float) -> float:
    """``angle`` [rad] wrapped to [-pi, pi); an angle already inside comes back unchanged."""
    if -math.pi <= angle < math.pi:
        return angle
    return (angle + math.pi) % TWO_PI - math.pi


def enu_to_ned(v: Sequence[float]) -> Vec3:
    """A vector (3,) of the ENU world frame in NED: (north, east, down) = (y, x, -z)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """A vector (3,) of a NED frame in ENU: (east, north, up) = (y, x, -z)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading [rad] counter-clockwise from east -> clockwise from north, in [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu)


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading [rad] clockwise from north -> counter-clockwise from east, in [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned)


def position_enu_to_ned(p_enu: Sequence[float], origin_enu: Vec3 = ZERO3) -> Vec3:
    """A world position (3,) [m; ENU] in the vehicle's local NED frame, whose origin is at
    ``origin_enu`` [m; ENU]."""
    return enu_to_ned([p_enu[i] - origin_enu[i] for i in range(3)])


def position_ned_to_enu(p_ned: Sequence[float], origin_enu: Vec3 = ZERO3) -> Vec3:
    """A local NED position (3,) [m] in the world frame [m; ENU]."""
    e, n, u = ned_to_enu(p_ned)
    return (origin_enu[0] + e, origin_enu[1] + n, origin_enu[2] + u)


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


# --- failsafes (pure: times are passed in) ----------------------------------------------------


class Action(StrEnum):
    """What the adapter does with the vehicle this period."""

    # nothing streamed (no vehicle heartbeat)
    IDLE = "idle"
    # a position hold streamed
    HOLD = "hold"
    # the drone agent's setpoints streamed
    FOLLOW = "follow"
    # landing commanded, nothing streamed
    LAND = "land"


# reasons that are a normal start, not a failsafe
_WAITING = ("no vehicle heartbeat yet", "no setpoint yet")


@dataclass(frozen=True)
class Decision:
    action: Action
    # why, for people
    reason: str
    # the action or the reason differs from the previous update's
    changed: bool


class Failsafe:
    """The failsafe mapping of the module docstring, as a state machine fed with times.

    Every time is on one monotonic clock [s]; ``*_at`` is when something was last received,
    ``None`` if never.
    """

    def __init__(self, stale_s: float, land_after_s: float, vehicle_timeout_s: float) -> None:
        if stale_s <= 0 or vehicle_timeout_s <= 0:
            raise ValueError("stale_s and vehicle_timeout_s must be positive")
        if land_after_s < stale_s:
            raise ValueError(
                f"land_after_s ({land_after_s}) must not be shorter than stale_s ({stale_s})"
            )
        self.stale_s, self.land_after_s = stale_s, land_after_s
        self.vehicle_timeout_s = vehicle_timeout_s
        # why the vehicle is told to land; None while it is not (latched until reset)
        self.land_reason: str | None = None
        # setpoints received before this time are ignored (the time of the last reset)
        self._reset_at = -math.inf
        self._last: tuple[Action, str] | None = None

    def estop(self) -> None:
        """An emergency stop: LAND from the next update on, until :meth:`reset`."""
        if self.land_reason is None:
            self.land_reason = "emergency stop"

    def reset(self, now: float) -> None:
        """Release a latched LAND; setpoints received before ``now`` no longer count."""
        self.land_reason = None
        self._reset_at = now

    def update(
        self,
        now: float,
        *,
        setpoint_at: float | None,
        plan_holding: bool,
        bus_at: float | None,
        vehicle_at: float | None,
        armed: bool,
        plan_reason: str = "",
    ) -> Decision:
        """The action for this period.

        ``setpoint_at``: the newest setpoint's receipt; ``plan_holding``: the newest fresh plan
        says it holds (``plan_reason`` its reason); ``bus_at``: the last message of any kind
        from the bus; ``vehicle_at``: the vehicle's last heartbeat; ``armed``: as it reports.
        """
        engaged = setpoint_at is not None and setpoint_at > self._reset_at
        if (
            self.land_reason is None
            and engaged
            and armed
            and (bus_at is None or now - bus_at > self.land_after_s)
        ):
            self.land_reason = f"bus silent for more than {self.land_after_s:g} s"
        if self.land_reason is not None:
            action, reason = Action.LAND, self.land_reason
        elif vehicle_at is None:
            action, reason = Action.IDLE, "no vehicle heartbeat yet"
        elif now - vehicle_at > self.vehicle_timeout_s:
            action, reason = (
                Action.IDLE,
                f"vehicle heartbeat lost (none for {self.vehicle_timeout_s:g} s)",
            )
        elif not engaged:
            action, reason = Action.HOLD, "no setpoint yet"
        elif setpoint_at is not None and now - setpoint_at > self.stale_s:
            action, reason = Action.HOLD, f"setpoints stale (over {self.stale_s:g} s old)"
        elif plan_holding:
            action, reason = Action.HOLD, f"drone agent holds: {plan_reason or 'holding'}"
        else:
            action, reason = Action.FOLLOW, "setpoints fresh"
        changed = self._last != (action, reason)
        self._last = (action, reason)
        return Decision(action, reason, changed)


# --- the link (pymavlink I/O) ---------------------------------------------------------------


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


# --- the adapter ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MavlinkConfig:
    """The adapter's settings (``swarmvlm mavlink`` flags)."""

    # MAVLink connection (see check_device)
    device: str = "udpin:127.0.0.1:14540"
    # target stream rate [Hz]; offboard control needs a continuous stream above 2 Hz
    rate_hz: float = 20.0
    # our heartbeat's period [s]
    heartbeat_period_s: float = 1.0
    # setpoints older than this hold the vehicle [s] (receipt age)
    stale_s: float = 0.3
    # a bus silent this long lands an armed vehicle [s]
    land_after_s: float = 2.0
    # no vehicle heartbeat for this long: the vehicle is lost [s]
    vehicle_timeout_s: float = 3.0
    # our MAVLink system and component ids
    source_system: int = 245
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    # the vehicle's system id; None: the first autopilot that sends a heartbeat
    target_system: int | None = None
    # where the vehicle's local NED origin is in the world (3,) [m; ENU]
    origin_enu: Vec3 = ZERO3
    # rate asked for LOCAL_POSITION_NED and ATTITUDE [Hz]; 0 leaves the vehicle's rates
    pose_rate_hz: float = 30.0
    # one command waits this long for its ack before it is resent [s]
    command_timeout_s: float = 1.0
    # tries of an arm, disarm or mode command
    command_tries: int = 3
    # tries of the land command while it is neither accepted nor acknowledged
    land_tries: int = 10

    def __post_init__(self) -> None:
        check_device(self.device)
        if not 2.0 < self.rate_hz <= 100.0:
            raise ValueError(
                f"rate_hz must be above 2 Hz (offboard needs a continuous stream) and at most "
                f"100 Hz, got {self.rate_hz}"
            )
        for name in ("heartbeat_period_s", "stale_s", "vehicle_timeout_s", "command_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.land_after_s < self.stale_s:
            raise ValueError(
                f"land_after_s ({self.land_after_s}) must not be shorter than stale_s "
                f"({self.stale_s})"
            )
        for name in ("source_system", "source_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be 1..255, got {getattr(self, name)}")
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise ValueError(f"target_system must be 1..255, got {self.target_system}")
        if self.pose_rate_hz < 0:
            raise ValueError(f"pose_rate_hz must not be negative, got {self.pose_rate_hz}")
        if self.command_tries < 1 or self.land_tries < 1:
            raise ValueError("command_tries and land_tries must be at least 1")


@dataclass(frozen=True)
class Inputs:
    """What the bus said, as of one period; receipt times on the monotonic clock [s]."""

    setpoint: DroneSetpoint | None = None
    setpoint_at: float | None = None
    plan: DronePlan | None = None
    plan_at: float | None = None
    # mission commands received since the previous period, oldest first
    missions: tuple[MissionCommand, ...] = ()


@dataclass
class _Pending:
    """A command the stream loop sends without blocking, and resends until acknowledged."""

    name: str
    command: int
    params: tuple[float, ...]
    tries_left: int
    # a refusal is an error (and is retried), not a warning
    required: bool
    mark: int = 0
    sent_at: float | None = None
    retry_at: float = -math.inf
    confirmation: int = 0


class MavlinkAdapter:
    """The vehicle's side: failsafes, the target stream, heartbeats and commands.

    :meth:`tick` does one stream period on the inputs given; :meth:`run` calls it at
    ``rate_hz`` and hands each new vehicle pose to a callback. :meth:`arm`, :meth:`disarm`,
    :meth:`set_mode` and :meth:`request_offboard` block until acknowledged, from any thread.
    """

    def __init__(
        self,
        cfg: MavlinkConfig,
        link: MavlinkLink | None = None,
        # the loop's clock: the link stamps receipts with time.monotonic, so keep to it
        clock: Callable[[], float] = time.monotonic,
        # the poses' time stamps (wall time, as Pose.t in realtime)
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self.clock, self.wall = clock, wall
        self.link = link or MavlinkLink(
            cfg.device,
            source_system=cfg.source_system,
            source_component=cfg.source_component,
            target_system=cfg.target_system,
            vehicle_timeout_s=cfg.vehicle_timeout_s,
        )
        self.failsafe = Failsafe(cfg.stale_s, cfg.land_after_s, cfg.vehicle_timeout_s)
        self.decision: Decision | None = None
        self.targets_sent = 0
        self.heartbeats_sent = 0
        self._t0 = clock()
        self._next_heartbeat = -math.inf
        self._hold: NedTarget | None = None
        self._pending: list[_Pending] = []
        self._epoch = 0
        self._seen_vehicle: tuple[bool, str] | None = None
        self._positions = 0

    @property
    def vehicle(self) -> VehicleState:
        """What the vehicle last said (armed, mode, heartbeat time, position...)."""
        return self.link.state()

    @property
    def action(self) -> Action | None:
        return None if self.decision is None else self.decision.action

    def status(self, now: float) -> dict[str, Any]:
        """The adapter and the vehicle in one flat dict, for a log line or a test."""
        state = self.link.state()
        age = state.heartbeat_age(now)
        return {
            "action": None if self.decision is None else self.decision.action.value,
            "reason": None if self.decision is None else self.decision.reason,
            "system": state.system,
            "armed": state.armed,
            "mode": state.mode,
            "heartbeat_age_s": None if age is None else round(age, 3),
            "targets_sent": self.targets_sent,
            "heartbeats_sent": self.heartbeats_sent,
        }

    # ------------------------------------------------------------------ one period
    def tick(self, now: float, inputs: Inputs) -> Decision:
        """One stream period at ``now`` [s, the adapter's clock]."""
        for cmd in inputs.missions:
            if cmd.action == "estop":
                logger.warning("EMERGENCY STOP from the bus: landing the vehicle")
                self.failsafe.estop()
            elif cmd.action == "reset":
                if self.failsafe.land_reason is not None:
                    logger.info("mission reset: the land latch is released")
                self.failsafe.reset(now)
                self._pending = [p for p in self._pending if p.name != "LAND"]
        state = self.link.state()
        self._note_vehicle(state)
        plan = inputs.plan
        plan_fresh = inputs.plan_at is not None and now - inputs.plan_at <= self.cfg.stale_s
        heard = [t for t in (inputs.setpoint_at, inputs.plan_at) if t is not None]
        previous = self.action
        decision = self.failsafe.update(
            now,
            setpoint_at=inputs.setpoint_at,
            plan_holding=plan is not None and plan_fresh and plan.holding,
            plan_reason="" if plan is None else plan.reason,
            bus_at=max(heard) if heard else None,
            vehicle_at=state.heartbeat_at,
            armed=state.armed,
        )
        self.decision = decision
        if decision.changed:
            calm = decision.action is Action.FOLLOW or decision.reason in _WAITING
            log = logger.info if calm else logger.warning
            log("action %s: %s", decision.action.value.upper(), decision.reason)
        if now >= self._next_heartbeat:
            self.link.send(heartbeat_message(self.link.codec))
            self.heartbeats_sent += 1
            step = self.cfg.heartbeat_period_s
            late = now - self._next_heartbeat > step  # the first, or after a stall
            self._next_heartbeat = now + step if late else self._next_heartbeat + step
        if decision.action is Action.LAND and previous is not Action.LAND:
            self._pending.append(
                _Pending("LAND", mavlink2.MAV_CMD_NAV_LAND, (), self.cfg.land_tries, True)
            )
        if decision.action is not Action.HOLD:
            self._hold = None
        target = self._target(decision.action, inputs, state)
        if target is not None and state.system is not None and state.component is not None:
            self.link.send(
                position_target_message(
                    self.link.codec,
                    target,
                    time_boot_ms=int((now - self._t0) * 1000.0),
                    system=state.system,
                    component=state.component,
                )
            )
            self.targets_sent += 1
        self._service_pending(now, state)
        return decision

    def _target(self, action: Action, inputs: Inputs, state: VehicleState) -> NedTarget | None:
        if action is Action.FOLLOW and inputs.setpoint is not None:
            return target_from_setpoint(inputs.setpoint, self.cfg.origin_enu)
        if action is not Action.HOLD:
            return None
        if self._hold is None:
            last = (
                None
                if inputs.setpoint is None
                else target_from_setpoint(inputs.setpoint, self.cfg.origin_enu)
            )
            yaw = state.yaw_ned if state.yaw_ned is not None else (last.yaw if last else None)
            if state.position_ned is not None:
                self._hold = hold_target(state.position_ned, yaw)
            elif last is not None:
                self._hold = hold_target(last.position, yaw)
            if self._hold is not None:
                p = self._hold.position
                logger.info("holding at (%.2f, %.2f, %.2f) m NED", *p)
        return self._hold

    def _note_vehicle(self, state: VehicleState) -> None:
        """Log the vehicle's arming and mode changes; ask for its pose stream on connection."""
        seen = (state.armed, state.mode)
        if state.system is not None and seen != self._seen_vehicle:
            logger.info(
                "vehicle %d: %s, mode %s",
                state.system,
                "ARMED" if state.armed else "disarmed",
                state.mode,
            )
            self._seen_vehicle = seen
        if state.epoch != self._epoch:
            if self._epoch:
                logger.info("vehicle heartbeat back")
            self._epoch = state.epoch
            if self.cfg.pose_rate_hz > 0:
                interval_us = 1e6 / self.cfg.pose_rate_hz
                for msg_id, name in (
                    (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED"),
                    (mavlink2.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE"),
                ):
                    self._pending.append(
                        _Pending(
                            f"{name} at {self.cfg.pose_rate_hz:g} Hz",
                            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (float(msg_id), interval_us),
                            self.cfg.command_tries,
                            False,
                        )
                    )

    def _service_pending(self, now: float, state: VehicleState) -> None:
        """Send, check and resend the commands of the stream loop (never blocks)."""
        if state.system is None:
            return
        keep: list[_Pending] = []
        for p in self._pending:
            if p.sent_at is not None:
                ack = self.link.ack_after(p.command, p.mark)
                waiting_since = p.sent_at
                if ack is not None and ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    waiting_since, ack = max(p.sent_at, ack.at), None
                if ack is None:
                    if now - waiting_since < self.cfg.command_timeout_s:
                        keep.append(p)
                        continue
                    p.sent_at = None
                elif ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                    logger.info("vehicle accepted %s", p.name)
                    continue
                else:
                    log = logger.error if p.required else logger.warning
                    said = "; ".join(self.link.texts_after(p.mark))
                    log(
                        "vehicle refused %s (%s)%s",
                        p.name,
                        result_name(ack.result),
                        f": {said}" if said else "",
                    )
                    if not p.required:
                        continue
                    p.sent_at, p.retry_at = None, now + self.cfg.command_timeout_s
            if now < p.retry_at:
                keep.append(p)
                continue
            if p.tries_left <= 0:
                logger.error("gave up on %s: not accepted after its tries", p.name)
                continue
            p.mark = self.link.send_command(p.command, p.params, p.confirmation)
            p.sent_at = now
            p.tries_left -= 1
            p.confirmation += 1
            keep.append(p)
        self._pending = keep

    def take_pose(self) -> Pose | None:
        """The vehicle's pose (ENU ``Pose``, wall time) if a new position came since the last
        call, else None."""
        state = self.link.state()
        if state.positions == self._positions or state.position_ned is None:
            return None
        self._positions = state.positions
        assert state.velocity_ned is not None
        return pose_from_ned(
            self.wall(),
            state.position_ned,
            state.velocity_ned,
            state.yaw_ned,
            state.yaw_rate_ned,
            self.cfg.origin_enu,
        )

    # ------------------------------------------------------------------ the loop
    def run(
        self,
        stop: threading.Event,
        inputs: Callable[[float], Inputs],
        on_pose: Callable[[Pose], None] | None = None,
    ) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set; each new vehicle pose goes to
        ``on_pose`` as soon as it comes. ``inputs(now)`` gives each period's inputs."""
        period = 1.0 / self.cfg.rate_hz
        next_t = self.clock()
        while not stop.is_set():
            now = self.clock()
            if now >= next_t:
                self.tick(now, inputs(now))
                next_t += period
                if next_t <= now:  # fell behind: no burst to catch up
                    next_t = now + period
            pose = self.take_pose()
            if pose is not None and on_pose is not None:
                on_pose(pose)
            self.link.wait_position(self._positions, min(period, next_t - self.clock()))
        logger.info("mavlink adapter stops: %s", self.status(self.clock()))

    # ------------------------------------------------------------------ commands
    def _command(self, name: str, command: int, params: Sequence[float]) -> None:
        self.link.command(
            name,
            command,
            params,
            timeout_s=self.cfg.command_timeout_s,
            tries=self.cfg.command_tries,
        )

    def arm(self) -> None:
        """Arm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM 1); raises if refused or unanswered."""
        self._command("ARM", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def disarm(self) -> None:
        """Disarm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM 0)."""
        self._command("DISARM", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))

    def set_mode(self, name: str) -> None:
        """Switch to the autopilot's mode ``name`` (MAV_CMD_DO_SET_MODE); ValueError for a mode
        this autopilot has not, :class:`CommandRefusedError` if the vehicle says no."""
        state = self.link.state()
        if state.system is None:
            raise MavlinkError(f"no vehicle heartbeat yet: cannot request mode {name}")
        params = mode_request(state.autopilot, name)
        self._command(f"mode {name.upper()}", mavlink2.MAV_CMD_DO_SET_MODE, params)

    def request_offboard(self) -> None:
        """Switch to the mode that follows our targets: OFFBOARD (PX4) or GUIDED (ArduPilot)."""
        state = self.link.state()
        if state.autopilot not in OFFBOARD_MODES:
            raise MavlinkError(
                "no offboard mode known for this vehicle's autopilot "
                f"({'none seen yet' if state.autopilot is None else state.autopilot})"
            )
        self.set_mode(OFFBOARD_MODES[state.autopilot])

    def land(self) -> None:
        """Land now (MAV_CMD_NAV_LAND), blocking until acknowledged."""
        self._command("LAND", mavlink2.MAV_CMD_NAV_LAND, ())

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> MavlinkAdapter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# --- the process on the bus -------------------------------------------------------------------


class MavlinkNode:
    """The adapter as a process: the drone's setpoints, plans and the mission from the bus in,
    the vehicle's pose out on ``keys.drone_pose``; a liveliness token ``mavlink/<drone_id>``.

    Zenoh callbacks only store (``latest``, ``queue``); the adapter's loop reads them.
    """

    def __init__(
        self, bus: Bus, keys: Keys, cfg: MavlinkConfig, adapter: MavlinkAdapter | None = None
    ) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.setpoint = bus.latest(keys.drone_setpoint, DroneSetpoint)
        self.plan = bus.latest(keys.drone_plan, DronePlan)
        self.mission = bus.queue(keys.mission, MissionCommand)
        self.adapter = adapter if adapter is not None else MavlinkAdapter(cfg)
        self.poses = 0

    def inputs(self, now: float) -> Inputs:
        """The bus's inputs as of ``now`` [s, monotonic] (receipt times from their ages)."""
        sp_age, plan_age = self.setpoint.age(), self.plan.age()
        return Inputs(
            setpoint=self.setpoint.get(),
            setpoint_at=None if sp_age is None else now - sp_age,
            plan=self.plan.get(),
            plan_at=None if plan_age is None else now - plan_age,
            missions=tuple(self.mission.drain()),
        )

    def publish_pose(self, pose: Pose) -> None:
        self.bus.publish(self.keys.drone_pose, pose)
        self.poses += 1

    def run(self, stop: threading.Event) -> None:
        self.bus.token("mavlink", self.keys.drone_id)
        self.adapter.run(stop, self.inputs, self.publish_pose)
        logger.info("mavlink node: %d poses published", self.poses)

    def close(self) -> None:
        self.adapter.close()
