"""The world's configuration (rates, lidar, footprint, movers' manners) and the small state
records it hands out: the robot's measured state and a mover on its back-and-forth path.

Rates are explicit and checked: physics 240 Hz, control 48 Hz, lidar 12 Hz, camera 1 Hz by
default, each dividing the physics rate into whole control periods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.camera_model import CameraCalibration
from shared.geometry import FloatArray, Footprint
from sim.physics.flight_controller import FlightControllerConfig, QuadrotorConfig
from sim.scenarios.spec import LIDAR_HEIGHT_M


@dataclass(frozen=True)
class LidarConfig:
    # beams over the field of view [-]
    beams: int = 180
    # field of view [rad], centred on the robot's heading
    fov: float = 2.0 * math.pi
    # maximum range [m]
    max_range: float = 4.0
    # scan rate [Hz]
    rate_hz: int = 12
    # range noise standard deviation [m]
    noise_std: float = 0.01
    # share of returns dropped (reported as no return) [-]
    dropout: float = 0.0
    # height of the beams above the floor [m]
    height: float = LIDAR_HEIGHT_M
    # "analytic": cast against the obstacle footprints in numpy (sim.physics.lidar, same
    # geometry, ten times cheaper); "bullet": PyBullet's rayTestBatch
    backend: str = "analytic"

    def angles(self) -> FloatArray:
        if self.fov >= 2.0 * math.pi - 1e-9:
            out: FloatArray = np.linspace(-math.pi, math.pi, self.beams, endpoint=False)
            return out
        full: FloatArray = np.linspace(-self.fov / 2, self.fov / 2, self.beams)
        return full


@dataclass(frozen=True)
class WorldConfig:
    # physics rate [Hz]
    physics_hz: int = 240
    # control rate [Hz]; must divide physics_hz
    control_hz: int = 48
    # camera rate [Hz]; 0 disables frames
    camera_hz: int = 1
    lidar: LidarConfig = field(default_factory=LidarConfig)
    footprint: Footprint = field(default_factory=Footprint)
    quad: QuadrotorConfig = field(default_factory=QuadrotorConfig)
    flight: FlightControllerConfig = field(default_factory=FlightControllerConfig)
    # wheel motor torque limit [N*m]
    wheel_force: float = 40.0
    # constraint-solver iterations per physics step [-]
    solver_iterations: int = 10
    # wheel friction scale along (rolling, axle, normal) of the wheel frame [-]
    wheel_anisotropic_friction: tuple[float, float, float] = (1.0, 0.1, 1.0)
    # the agents' cruise altitude [m]
    cruise_alt: float = 1.0
    # movers pause while within this distance of an agent [m]
    mover_pause_m: float = 0.3
    # distance up to which clearances are measured [m]; min_clearance_m is capped there
    clearance_range: float = 0.75
    # the top-down camera's calibration (intrinsics and pose)
    camera: CameraCalibration = field(default_factory=CameraCalibration)

    def __post_init__(self) -> None:
        if self.lidar.backend not in ("analytic", "bullet"):
            raise ValueError(
                f"lidar backend must be analytic or bullet, got {self.lidar.backend!r}"
            )
        if self.physics_hz <= 0 or self.control_hz <= 0:
            raise ValueError("physics_hz and control_hz must be positive")
        if self.physics_hz % self.control_hz:
            raise ValueError(
                f"control_hz ({self.control_hz}) must divide physics_hz ({self.physics_hz})"
            )
        for name, rate in (("lidar", self.lidar.rate_hz), ("camera", self.camera_hz)):
            if rate and (self.control_hz % rate):
                raise ValueError(
                    f"{name} rate ({rate} Hz) must divide the control rate "
                    f"({self.control_hz} Hz) into whole control periods"
                )

    @property
    def steps_per_control(self) -> int:
        return self.physics_hz // self.control_hz


@dataclass(frozen=True)
class RobotState:
    # centre of the footprint [m, world] (2,)
    pos_w: FloatArray
    # heading [rad]
    yaw: float
    # horizontal velocity [m/s, world] (2,)
    vel_w: FloatArray
    # yaw rate [rad/s]
    yaw_rate: float


@dataclass
class Mover:
    name: str
    body: int
    path: FloatArray
    speed: float
    # arc-length position along the back-and-forth path [m]
    s: float = 0.0
    direction: float = 1.0
    paused: bool = False
    # "shuttle" (back and forth) or "once" (to the last waypoint, then it stands)
    mode: str = "shuttle"
    # it waits this long at its first waypoint [s]; counts down
    wait_s: float = 0.0
    # pauses while an agent is near
    yields: bool = True

    def advance(self, dt: float) -> None:
        """Move ``dt`` seconds along the path (after the initial wait)."""
        if self.wait_s > 0.0:
            self.wait_s -= dt
            if self.wait_s >= 0.0:
                return
            dt, self.wait_s = -self.wait_s, 0.0
        length = self.length
        self.s += self.direction * self.speed * dt
        if self.mode == "once":
            self.s = min(self.s, length)
        elif self.s >= length:
            self.s, self.direction = 2 * length - self.s, -1.0
        elif self.s <= 0.0:
            self.s, self.direction = -self.s, 1.0

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1)))

    def position(self) -> FloatArray:
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        s = min(max(self.s, 0.0), float(np.sum(seg)))
        for i, length in enumerate(seg):
            if s <= length or i == len(seg) - 1:
                frac = 0.0 if length <= 0 else min(s / length, 1.0)
                out: FloatArray = self.path[i] + frac * (self.path[i + 1] - self.path[i])
                return out
            s -= length
        last: FloatArray = self.path[-1].copy()
        return last
