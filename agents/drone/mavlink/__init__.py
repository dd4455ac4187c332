"""The MAVLink adapter: the drone agent flies a real PX4 or ArduPilot vehicle.

A process of its own between the bus and the autopilot, in the place the simulator's flight
controller takes in ``sim``: the drone agent's setpoints (world ENU) go to the vehicle as
SET_POSITION_TARGET_LOCAL_NED (its local NED frame), the vehicle's pose comes back on the bus,
and a failsafe state machine holds, idles or lands the vehicle when its inputs go stale::

    swarmvlm router --listen tcp/127.0.0.1:7447
    swarmvlm mavlink --device udpin:127.0.0.1:14540 --connect tcp/127.0.0.1:7447   # PX4 SITL
    swarmvlm drone --timing realtime --connect tcp/127.0.0.1:7447

One job a module: :mod:`.frames` (ENU <-> NED, pure), :mod:`.protocol` (tables, constants,
messages; pure), :mod:`.failsafe` (the failsafe state machine, pure), :mod:`.link` (the
connection and its reader thread), :mod:`.adapter` (the target stream and commands),
:mod:`.node` (the process on the bus). How to point it at a vehicle, what the vehicle must
accept, the failsafes and the Python API: docs/DEPLOY.md, "The drone over MAVLink".
"""

from agents.drone.mavlink.adapter import Inputs, MavlinkAdapter, MavlinkConfig
from agents.drone.mavlink.failsafe import Action, Decision, Failsafe
from agents.drone.mavlink.frames import (
    TWO_PI,
    ZERO3,
    enu_to_ned,
    ned_to_enu,
    position_enu_to_ned,
    position_ned_to_enu,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from agents.drone.mavlink.link import (
    CommandAck,
    CommandRefusedError,
    CommandTimeoutError,
    MavlinkError,
    MavlinkLink,
    VehicleState,
)
from agents.drone.mavlink.node import MavlinkNode
from agents.drone.mavlink.protocol import (
    ARDUCOPTER_MODES,
    ARDUPILOT,
    DEFAULT_BAUD,
    OFFBOARD_MODES,
    PX4,
    PX4_MODES,
    TYPE_MASK_POS_VEL,
    TYPE_MASK_POS_VEL_YAW,
    Codec,
    MavMessage,
    NedTarget,
    check_device,
    command_long_message,
    command_name,
    heartbeat_message,
    hold_target,
    is_vehicle_heartbeat,
    mode_name,
    mode_request,
    new_codec,
    pose_from_ned,
    position_target_message,
    result_name,
    target_from_setpoint,
)

__all__ = [
    "ARDUCOPTER_MODES",
    "ARDUPILOT",
    "DEFAULT_BAUD",
    "OFFBOARD_MODES",
    "PX4",
    "PX4_MODES",
    "TWO_PI",
    "TYPE_MASK_POS_VEL",
    "TYPE_MASK_POS_VEL_YAW",
    "ZERO3",
    "Action",
    "Codec",
    "CommandAck",
    "CommandRefusedError",
    "CommandTimeoutError",
    "Decision",
    "Failsafe",
    "Inputs",
    "MavMessage",
    "MavlinkAdapter",
    "MavlinkConfig",
    "MavlinkError",
    "MavlinkLink",
    "MavlinkNode",
    "NedTarget",
    "VehicleState",
    "check_device",
    "command_long_message",
    "command_name",
    "enu_to_ned",
    "heartbeat_message",
    "hold_target",
    "is_vehicle_heartbeat",
    "mode_name",
    "mode_request",
    "ned_to_enu",
    "new_codec",
    "pose_from_ned",
    "position_enu_to_ned",
    "position_ned_to_enu",
    "position_target_message",
    "result_name",
    "target_from_setpoint",
    "wrap_pi",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
]
