"""Every message on the wire: frozen pydantic models, sent as compact JSON (``shared.codec``).

    from shared.messages import Pose, Decoder, encode

    payload = encode(Pose(t=0.0, tick=0, position=(0, 0, 1), velocity=(0, 0, 0), yaw=0.0))
    pose = Decoder(Pose, "swarmvlm/default/drone/1/pose")(payload)  # a Pose, or None if bad

Conventions shared by every model (docs/DESIGN.md, "Frames and units"):

- World frame ENU (x east, y north, z up); metres, seconds, radians; yaw counter-clockwise from +x.
- ``t`` [s] is the source's time: sim time in ``lockstep``, wall time in ``realtime``.
  ``tick`` is the world's control tick in ``lockstep`` and ``None`` where there is none.
- Vectors are tuples of floats; ``(3,)`` is (x, y, z), ``(2,)`` is (x, y).
- Every number is finite (``allow_inf_nan=False``): a lidar beam that hits nothing reports
  ``max_range``, an unknown clearance is ``None``.
- Every model carries ``schema_version``; a receiver drops a message of another version.
- Unknown fields are rejected (``extra="forbid"``), so a renamed field is caught, not ignored.

A bad payload (not JSON, the wrong model, another schema version, a value out of range) is
dropped by ``shared.codec.Decoder``: it returns ``None``, counts the drop under the key
expression, and logs a warning at most once per key every few seconds. ``Decoder``, ``encode``
and ``drop_counts`` are re-exported here, beside the models they carry.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.codec import Decoder, drop_counts, encode
from shared.fields import MAX_BEAMS, MAX_OBSTACLES, MAX_POINTS, MAX_TEXT, bounded, inside_envelope
from shared.params import ParamsSource
from shared.summary import RunSummary

__all__ = ["Decoder", "drop_counts", "encode"]  # and every model below

# (x, y, z) [m] or [m/s]; world frame ENU
Vec3 = tuple[float, float, float]
# (x, y) [m] or [m/s]; world frame, horizontal
Vec2 = tuple[float, float]
Timing = Literal["lockstep", "realtime"]

# the one place a model's configuration is written
_CONFIG = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Message(BaseModel):
    """Base of every wire message: frozen, no unknown fields, finite numbers, versioned."""

    model_config = _CONFIG

    schema_version: Literal[1] = 1


# --- agents' state and commands ------------------------------------------------------------


class Pose(Message):
    """An agent's measured state."""

    # source time [s]
    t: float
    # control tick in lockstep, None in realtime
    tick: int | None
    frame: Literal["world"] = "world"
    # position (3,) [m; world frame ENU]
    position: Vec3
    # velocity (3,) [m/s; world frame ENU]
    velocity: Vec3
    # heading [rad], counter-clockwise from +x
    yaw: float
    # heading rate [rad/s]
    yaw_rate: float = 0.0


class DroneSetpoint(Message):
    """What the drone agent asks its flight controller for."""

    # source time [s]
    t: float
    tick: int | None
    # position setpoint (3,) [m; world frame ENU]
    position: Vec3
    # velocity feed-forward (3,) [m/s; world frame ENU]
    velocity: Vec3
    # heading setpoint [rad]
    yaw: float


class DronePlan(Message):
    """The drone planner's state, for the robot agent and the record."""

    # source time [s]
    t: float
    tick: int | None
    # the planner's current target (3,) [m; world frame ENU]
    target: Vec3
    # commanded velocity (3,) [m/s; world frame ENU]
    velocity: Vec3
    # the robot's position (2,) [m; world frame] as the planner last saw it, None if unknown
    robot_position: Vec2 | None
    # the path the drone will fly, (x, y) [m; world frame], written out; empty when it is
    # given by reference to a preview (``preview_id``), and may be empty otherwise
    path: list[Vec2] = Field(max_length=MAX_POINTS)
    at_goal: bool
    # the drone is held back by its leash to the robot
    leashed: bool
    # the drone is holding position (no goal, aborted, waiting)
    holding: bool = False
    # why the plan is what it is, for people
    reason: str = Field(default="", max_length=MAX_TEXT)
    # The path by reference, so that a plan is a few hundred bytes rather than a few
    # kilobytes at the control rate: the path is ``target``'s (x, y) followed by the points
    # of preview ``preview_id`` from ``preview_start`` on. A preview (numbered upwards,
    # a new one about once a second) is sent whole, in ``preview``, in the first plan
    # that uses it; a receiver that has not seen it has no path for that plan.
    preview_id: int | None = Field(default=None, ge=0)
    preview_start: int = Field(default=0, ge=0)
    preview: list[Vec2] | None = Field(default=None, max_length=MAX_POINTS)

    @model_validator(mode="after")
    def _path_once(self) -> DronePlan:
        if self.preview_id is not None and self.path:
            raise ValueError("a plan gives its path written out or by preview_id, not both")
        if self.preview is not None and self.preview_id is None:
            raise ValueError("a preview needs its preview_id")
        if self.preview is not None and self.preview_start > len(self.preview):
            raise ValueError("preview_start is past the end of the preview")
        return self


class LinkInfo(Message):
    """One of the robot's obstacle links (paper eq. 3)."""

    obstacle_id: int
    # obstacle centre (2,) [m; world frame]
    center: Vec2
    # obstacle radius r_o [m]
    radius: float = Field(ge=0.0)
    # influence radius r_imp [m]
    r_imp: float = Field(ge=0.0)
    # this link's deflection delta_o (2,) [m; world frame]
    deflection: Vec2


class RobotCommand(Message):
    """The robot agent's command and the state of its impedance links."""

    # source time [s]
    t: float
    tick: int | None
    # linear velocity [m/s; body frame, forward]
    v: float
    # angular velocity [rad/s], counter-clockwise
    omega: float
    # wheel speeds [rad/s]
    wheel_left: float
    wheel_right: float
    # reference point x_ref = p_d + dx (2,) [m; world frame]
    x_ref: Vec2
    # total obstacle deflection delta (2,) [m; world frame]
    delta: Vec2
    # link displacement dx (2,) [m; world frame]
    dx: Vec2
    links: list[LinkInfo] = Field(default_factory=list, max_length=MAX_OBSTACLES)
    # the safety layer changed the command on this step
    intervened: bool = False
    # no progress for the configured time
    stuck: bool = False
    # smallest distance from the footprint to a sensed obstacle [m], None if nothing sensed
    clearance: float | None = None
    # "track", "brake", "hold", "estop", ...
    mode: str = "track"


class LidarScan(Message):
    """One planar lidar scan."""

    # source time [s]
    t: float
    tick: int | None
    # sensor origin (2,) [m; world frame]
    origin: Vec2
    # sensor heading [rad]
    yaw: float
    # beam angles [rad; body frame], one per beam
    angles: list[float] = Field(max_length=MAX_BEAMS)
    # ranges [m], one per beam; max_range where a beam hits nothing
    ranges: list[float] = Field(max_length=MAX_BEAMS)
    # [m]
    max_range: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _beams_match(self) -> LidarScan:
        if len(self.angles) != len(self.ranges):
            raise ValueError(
                f"angles and ranges differ in length ({len(self.angles)} != {len(self.ranges)})"
            )
        if self.ranges and min(self.ranges) < 0.0:
            raise ValueError("ranges must be non-negative")
        return self


# --- the world -----------------------------------------------------------------------------


class ObstacleInfo(Message):
    """One obstacle of the arena."""

    name: str
    kind: Literal["tall", "short"]
    shape: Literal["box", "cylinder"]
    # footprint centre (2,) [m; world frame]
    center: Vec2
    # footprint size (2,) [m]: box (length along x, width along y) before yaw; cylinder (2r, 2r)
    size: Vec2
    # [m]
    height: float = Field(gt=0.0)
    # [rad]
    yaw: float = 0.0


class ArenaInfo(Message):
    """The arena's walls [m; world frame]."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @model_validator(mode="after")
    def _ordered(self) -> ArenaInfo:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("arena needs x_min < x_max and y_min < y_max")
        return self


class TallMap(Message):
    """The tall obstacles the drone plans around, and the goal."""

    # source time [s]
    t: float
    arena: ArenaInfo
    # tall obstacles only
    obstacles: list[ObstacleInfo] = Field(max_length=MAX_OBSTACLES)
    # mission goal (2,) [m; world frame], None before one is set
    goal: Vec2 | None

    @model_validator(mode="after")
    def _tall_only(self) -> TallMap:
        short = [o.name for o in self.obstacles if o.kind != "tall"]
        if short:
            raise ValueError(f"a tall map holds tall obstacles only, got short: {short}")
        return self


class ScenarioInfo(Message):
    """The run's scenario, published once by the world (the recorder's /scenario dict)."""

    # source time [s]
    t: float
    scenario: dict[str, Any]
    timing: Timing
    # [Hz]
    control_hz: int = Field(gt=0)
    # [Hz]; a whole multiple of control_hz
    physics_hz: int = Field(gt=0)

    @model_validator(mode="after")
    def _rates_divide(self) -> ScenarioInfo:
        if self.physics_hz % self.control_hz:
            raise ValueError(
                f"physics_hz ({self.physics_hz}) must be a multiple of control_hz "
                f"({self.control_hz})"
            )
        return self


class Clock(Message):
    """The world's tick: in lockstep, agents answer it; in realtime it only informs."""

    tick: int = Field(ge=0)
    # sim time at this tick [s]
    t: float
    # control period [s]
    dt: float = Field(gt=0.0)
    # a lidar scan is published on this tick
    scan: bool
    # a camera frame is due on this tick
    frame: bool
    timing: Timing
    running: bool = True


class Ack(Message):
    """An agent's answer to a lockstep tick."""

    tick: int = Field(ge=0)
    # who answers, e.g. "camera"
    agent: str


class CameraFrame(Message):
    """One overhead camera frame; ``data`` travels as URL-safe base64 in the JSON."""

    # a frame may be larger than other messages: a lossless 640x480 PNG in base64 [bytes]
    MAX_BYTES: ClassVar[int] = 16_000_000

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        allow_inf_nan=False,
        ser_json_bytes="base64",
        val_json_bytes="base64",
    )

    # source time [s]
    t: float
    tick: int | None
    encoding: Literal["png", "jpeg"]
    # [px]
    width: int = Field(gt=0)
    # [px]
    height: int = Field(gt=0)
    # the encoded image
    data: bytes


# --- parameters ----------------------------------------------------------------------------


class ActiveParamsMsg(Message):
    """The impedance parameters in use, published by the robot agent (docs/DESIGN.md,
    "Parameters")."""

    # source time [s]
    t: float
    # "I".."VI", or "<case_id>@<revision>" for a tuned set
    case_id: str
    # virtual mass [kg]
    m: float = bounded("m")
    # virtual stiffness [N/m]
    k: float = bounded("k")
    # virtual damping [N*s/m]
    d: float = bounded("d")
    # deflection coefficient [-]
    f_coeff: float = bounded("f_coeff")
    source: ParamsSource
    # increases by one on every change
    version: int = Field(ge=0)

    check_envelope = model_validator(mode="after")(inside_envelope)


class ParamsRequest(Message):
    """An operator's ``params set <case_id>`` or ``params clear``."""

    action: Literal["set", "clear"]
    # a case of Table I, "I".."VI"
    case_id: str | None = Field(default=None, max_length=16)
    # source time [s]
    t: float = 0.0

    @model_validator(mode="after")
    def _set_needs_case(self) -> ParamsRequest:
        if self.action == "set" and not self.case_id:
            raise ValueError("params set needs a case_id")
        return self


class PerceptionParams(Message):
    """The perception bridge's answer for the current scene."""

    # source time [s]
    t: float
    case_id: str
    confident: bool
    # retrieval distance to the matched case [-]
    distance: float
    # virtual mass [kg]
    m: float = bounded("m")
    # virtual stiffness [N/m]
    k: float = bounded("k")
    # virtual damping [N*s/m]
    d: float = bounded("d")
    # deflection coefficient [-]
    f_coeff: float = bounded("f_coeff")

    check_envelope = model_validator(mode="after")(inside_envelope)


# --- the mission ---------------------------------------------------------------------------


class MissionCommand(Message):
    """An operator's command to the fleet."""

    action: Literal["goto", "start", "abort", "estop", "reset"]
    # goal (2,) [m; world frame]; needed by goto
    goal: Vec2 | None = None
    # source time [s]
    t: float = 0.0

    @model_validator(mode="after")
    def _goto_needs_goal(self) -> MissionCommand:
        if self.action == "goto" and self.goal is None:
            raise ValueError("goto needs a goal")
        return self


class ObstaclePoses(Message):
    """Where the moving obstacles are now (the world publishes it every tick)."""

    # source time [s]
    t: float
    # lockstep tick, None in realtime
    tick: int | None = None
    # obstacle name -> centre [m; world] (x, y)
    positions: dict[str, tuple[float, float]] = Field(max_length=MAX_OBSTACLES)


class WorldTick(Message):
    """A lockstep tick in one message: what the world would otherwise send as the two poses,
    the scan (on scan ticks), the movers (if any) and the clock.

    One message a tick instead of five is one delivery per subscriber instead of up to five,
    which on a loaded machine is most of the bus's cost (``bench/bus_latency.py``). Realtime
    runs, like the vehicles in the field, send each on its own key.
    """

    clock: Clock
    drone_pose: Pose
    robot_pose: Pose
    scan: LidarScan | None = None
    obstacles: ObstaclePoses | None = None

    @model_validator(mode="after")
    def _one_tick(self) -> WorldTick:
        ticks = {self.clock.tick, self.drone_pose.tick, self.robot_pose.tick}
        ticks |= {m.tick for m in (self.scan, self.obstacles) if m is not None}
        if ticks != {self.clock.tick}:
            raise ValueError(f"a world tick's parts must carry its tick {self.clock.tick}")
        if self.clock.scan != (self.scan is not None):
            raise ValueError("a world tick carries a scan exactly when its clock says so")
        return self


class RunOutcome(Message):
    """The run's summary, published by the world when a run ends."""

    # source time [s]
    t: float
    summary: RunSummary


# --- helpers -------------------------------------------------------------------------------


def at_tick(tick: int | None) -> Callable[[Any], bool]:
    """A predicate for ``Latest.wait``: the message stamped with this lockstep tick."""

    def match(msg: Any) -> bool:
        return bool(getattr(msg, "tick", None) == tick)

    return match


def at_or_after_tick(tick: int) -> Callable[[Any], bool]:
    """A predicate for ``Latest.wait``: a message stamped with this tick or a later one."""

    def match(msg: Any) -> bool:
        t = getattr(msg, "tick", None)
        return t is not None and t >= tick

    return match


def vec2(a: Any) -> Vec2:
    """(x, y) of a numpy array or sequence as plain floats."""
    return (float(a[0]), float(a[1]))


def vec3(a: Any) -> Vec3:
    """(x, y, z) of a numpy array or sequence as plain floats."""
    return (float(a[0]), float(a[1]), float(a[2]))
