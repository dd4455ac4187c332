"""Every Zenoh key expression of the project, in one place (no key expression is typed elsewhere).

    from shared.keys import Keys

    keys = Keys(fleet="lab")
    keys.drone_pose    # "swarmvlm/lab/drone/1/pose"
    keys.alive("robot")  # "swarmvlm/lab/alive/robot/1"

Layout, all under ``swarmvlm/<fleet>/`` so two fleets never hear each other:

    drone/<drone_id>/{pose,setpoint,plan}
    robot/<robot_id>/{pose,cmd,scan}
    world/{clock,tick,tall_map,scenario,outcome}
    camera/{frame,ack}
    perception/ack
    params/{active,operator,perception}
    mission
    alive/<role>/<ident>          (liveliness tokens)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "swarmvlm"
# one chunk of a key expression: no "/", no wildcards, nothing Zenoh treats specially
_CHUNK = re.compile(r"[A-Za-z0-9_-]+")


def _check_chunk(what: str, value: str) -> None:
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise ValueError(f"{what} must match [A-Za-z0-9_-]+, got {value!r}")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one fleet, one drone and one robot."""

    fleet: str = "default"
    drone_id: str = "1"
    robot_id: str = "1"

    def __post_init__(self) -> None:
        _check_chunk("fleet", self.fleet)
        _check_chunk("drone_id", self.drone_id)
        _check_chunk("robot_id", self.robot_id)

    @property
    def prefix(self) -> str:
        """``swarmvlm/<fleet>``, the root of everything this fleet says."""
        return f"{ROOT}/{self.fleet}"

    @property
    def all(self) -> str:
        """Every key of this fleet (for a recorder or a bridge)."""
        return f"{self.prefix}/**"

    # --- drone ---------------------------------------------------------------------------

    @property
    def _drone(self) -> str:
        return f"{self.prefix}/drone/{self.drone_id}"

    @property
    def drone_pose(self) -> str:
        """``Pose`` of the drone."""
        return f"{self._drone}/pose"

    @property
    def drone_setpoint(self) -> str:
        """``DroneSetpoint`` from the drone agent to its flight controller."""
        return f"{self._drone}/setpoint"

    @property
    def drone_plan(self) -> str:
        """``DronePlan`` of the drone agent."""
        return f"{self._drone}/plan"

    # --- robot ---------------------------------------------------------------------------

    @property
    def _robot(self) -> str:
        return f"{self.prefix}/robot/{self.robot_id}"

    @property
    def robot_pose(self) -> str:
        """``Pose`` of the robot."""
        return f"{self._robot}/pose"

    @property
    def robot_cmd(self) -> str:
        """``RobotCommand`` of the robot agent."""
        return f"{self._robot}/cmd"

    @property
    def robot_scan(self) -> str:
        """``LidarScan`` of the robot's lidar."""
        return f"{self._robot}/scan"

    # --- world ---------------------------------------------------------------------------

    @property
    def clock(self) -> str:
        """``Clock`` of the world."""
        return f"{self.prefix}/world/clock"

    @property
    def world_tick(self) -> str:
        """``WorldTick`` of the world in lockstep: poses, scan, movers and clock in one."""
        return f"{self.prefix}/world/tick"

    @property
    def tall_map(self) -> str:
        """``TallMap`` of the world."""
        return f"{self.prefix}/world/tall_map"

    @property
    def scenario(self) -> str:
        """``ScenarioInfo`` of the world."""
        return f"{self.prefix}/world/scenario"

    @property
    def outcome(self) -> str:
        """``RunOutcome`` of the world."""
        return f"{self.prefix}/world/outcome"

    @property
    def obstacles(self) -> str:
        """``ObstaclePoses`` of the moving obstacles, from the world."""
        return f"{self.prefix}/world/obstacles"

    # --- camera --------------------------------------------------------------------------

    @property
    def camera_frame(self) -> str:
        """``CameraFrame`` of the overhead camera."""
        return f"{self.prefix}/camera/frame"

    @property
    def camera_ack(self) -> str:
        """``Ack`` of the camera to a lockstep tick."""
        return f"{self.prefix}/camera/ack"

    @property
    def perception_ack(self) -> str:
        """``Ack`` of the perception bridge to a lockstep tick that carried a frame."""
        return f"{self.prefix}/perception/ack"

    # --- parameters ----------------------------------------------------------------------

    @property
    def params_active(self) -> str:
        """``ActiveParamsMsg`` published by the robot agent."""
        return f"{self.prefix}/params/active"

    @property
    def params_operator(self) -> str:
        """``ParamsRequest`` from an operator."""
        return f"{self.prefix}/params/operator"

    @property
    def params_perception(self) -> str:
        """``PerceptionParams`` from the perception bridge."""
        return f"{self.prefix}/params/perception"

    # --- mission and liveliness ----------------------------------------------------------

    @property
    def mission(self) -> str:
        """``MissionCommand`` from an operator."""
        return f"{self.prefix}/mission"

    @property
    def alive_prefix(self) -> str:
        """Root of the liveliness tokens."""
        return f"{self.prefix}/alive"

    @property
    def alive_all(self) -> str:
        """Every liveliness token of this fleet."""
        return f"{self.alive_prefix}/**"

    def alive(self, role: str, ident: str = "1") -> str:
        """The liveliness token of one process, e.g. ``alive("camera")``."""
        _check_chunk("role", role)
        _check_chunk("ident", ident)
        return f"{self.alive_prefix}/{role}/{ident}"

    def data_keys(self) -> tuple[str, ...]:
        """Every key this fleet's processes put messages on (liveliness tokens aside): what a
        fault test or a soak floods with garbage."""
        return (
            self.drone_pose,
            self.drone_setpoint,
            self.drone_plan,
            self.robot_pose,
            self.robot_cmd,
            self.robot_scan,
            self.clock,
            self.world_tick,
            self.tall_map,
            self.scenario,
            self.outcome,
            self.obstacles,
            self.camera_frame,
            self.camera_ack,
            self.perception_ack,
            self.params_active,
            self.params_operator,
            self.params_perception,
            self.mission,
        )
