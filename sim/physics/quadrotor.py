"""A quadrotor in PyBullet, flown by rotor physics and the onboard flight controller.

The body is a single rigid base made with ``createMultiBody`` (no URDF): a collision sphere of
``quad.collision_radius``, the configured mass and principal inertia, and a visual 'X' frame with
four rotor discs that is larger than the collision shape so a top-down camera can see it. Each
physics step, ``pre_step`` runs ``FlightController.compute`` on the current state and applies

    f_i   = kf rpm_i^2                      [N]    along body +z at rotor i (LINK_FRAME)
    tau_z = sum_i s_i km rpm_i^2            [N*m]  about body z, s_i = ROTOR_YAW_SIGN[i]
    F_d   = -linear_drag v_w                [N]    world frame, if linear_drag > 0

PyBullet clears external forces after every ``stepSimulation``, so ``pre_step`` must be called
before every step. The physics rate is 240 Hz by default (``dt = 1/240`` s)::

    quad = Quadrotor(client, start_pos_w=(0.0, 0.0, 1.0))
    quad.set_target((1.0, 0.0, 1.0), (0.0, 0.0, 0.0), yaw=0.0)
    for _ in range(240):
        quad.pre_step(1.0 / 240.0)
        p.stepSimulation(physicsClientId=client)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared.geometry import FloatArray
from sim.physics.flight_controller import (
    DEFAULT_FC,
    DEFAULT_QUAD,
    ROTOR_YAW_SIGN,
    FlightController,
    FlightControllerConfig,
    QuadrotorConfig,
)
from sim.physics.quiet import import_pybullet

p = import_pybullet()

logger = logging.getLogger(__name__)

# Visual 'X' frame: tip-to-tip span [m], arm bar thickness [m], rotor disc radius [m]
VISUAL_SPAN = 0.25
VISUAL_BAR = 0.012
VISUAL_ROTOR_RADIUS = 0.035


@dataclass(frozen=True)
class QuadState:
    """The drone's state, read from PyBullet."""

    # position of the centre of mass (3,) [m; world frame]
    pos_w: FloatArray
    # orientation, body to world (4,) [-; x, y, z, w]
    quat_xyzw: FloatArray
    # linear velocity (3,) [m/s; world frame]
    vel_w: FloatArray
    # angular velocity (3,) [rad/s; body frame]
    omega_body: FloatArray
    # heading, ZYX Euler yaw [rad] in [-pi, pi]
    yaw: float


def _yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _world_to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R^T v for the body-to-world rotation R of quaternion q = (x, y, z, w)."""
    qx, qy, qz, qw = q
    vx, vy, vz = v
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qz * qw)
    r02 = 2.0 * (qx * qz + qy * qw)
    r10 = 2.0 * (qx * qy + qz * qw)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qx * qw)
    r20 = 2.0 * (qx * qz - qy * qw)
    r21 = 2.0 * (qy * qz + qx * qw)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    return (
        r00 * vx + r10 * vy + r20 * vz,
        r01 * vx + r11 * vy + r21 * vz,
        r02 * vx + r12 * vy + r22 * vz,
    )


class Quadrotor:
    """One drone body in the PyBullet world ``client`` with its flight controller."""

    def __init__(
        self,
        client: int,
        start_pos_w: Sequence[float] | FloatArray,
        start_yaw: float = 0.0,
        quad: QuadrotorConfig = DEFAULT_QUAD,
        fc: FlightControllerConfig = DEFAULT_FC,
        rgba: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 1.0),
    ) -> None:
        self.client = client
        self.quad = quad
        self.controller = FlightController(quad, fc)
        self._rotor_pos_b = quad.rotor_positions_body()
        start = (float(start_pos_w[0]), float(start_pos_w[1]), float(start_pos_w[2]))
        self.body_id: int = self._create_body(start, start_yaw, rgba)
        self._target_pos_w: tuple[float, float, float] = start
        self._target_vel_w: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._target_yaw = float(start_yaw)
        # last commanded rotor speeds [rpm]
        self.rpm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        # rotor speeds actually applied, after the motor lag [rpm]; spawned spinning at hover
        hover = quad.hover_rpm
        self.rotor_rpm: tuple[float, float, float, float] = (hover, hover, hover, hover)
        logger.debug("quadrotor %d spawned at %s, yaw %.3f rad", self.body_id, start, start_yaw)

    def _create_body(
        self, start: tuple[float, float, float], yaw: float, rgba: tuple[float, float, float, float]
    ) -> int:
        cid = self.client
        quad = self.quad
        half_arm = 0.5 * (VISUAL_SPAN - 2.0 * VISUAL_ROTOR_RADIUS)
        tip = half_arm / math.sqrt(2.0)
        bar = (half_arm, 0.5 * VISUAL_BAR, 0.5 * VISUAL_BAR)
        disc = 0.5 * VISUAL_BAR
        shapes = [p.GEOM_BOX, p.GEOM_BOX] + [p.GEOM_CYLINDER] * 4
        half_extents = [bar, bar] + [(0.0, 0.0, 0.0)] * 4
        radii = [0.0, 0.0] + [VISUAL_ROTOR_RADIUS] * 4
        lengths = [0.0, 0.0] + [disc] * 4
        positions = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)] + [
            (sx * tip, sy * tip, 0.5 * VISUAL_BAR + 0.5 * disc)
            for sx, sy in ((1, -1), (-1, -1), (-1, 1), (1, 1))
        ]
        diag = (
            p.getQuaternionFromEuler((0.0, 0.0, math.pi / 4.0)),
            p.getQuaternionFromEuler((0.0, 0.0, -math.pi / 4.0)),
        )
        orientations = [diag[0], diag[1]] + [(0.0, 0.0, 0.0, 1.0)] * 4
        visual = p.createVisualShapeArray(
            shapeTypes=shapes,
            halfExtents=half_extents,
            radii=radii,
            lengths=lengths,
            visualFramePositions=positions,
            visualFrameOrientations=orientations,
            physicsClientId=cid,
        )
        collision = p.createCollisionShape(
            p.GEOM_SPHERE, radius=quad.collision_radius, physicsClientId=cid
        )
        body = int(
            p.createMultiBody(
                baseMass=quad.mass,
                baseCollisionShapeIndex=collision,
                baseVisualShapeIndex=visual,
                basePosition=start,
                baseOrientation=p.getQuaternionFromEuler((0.0, 0.0, yaw)),
                physicsClientId=cid,
            )
        )
        p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=cid)
        # the inertia PyBullet derives from the sphere is not the airframe's; PyBullet's default
        # damping (0.04) is replaced by the explicit linear drag
        p.changeDynamics(
            body,
            -1,
            localInertiaDiagonal=(quad.ixx, quad.iyy, quad.izz),
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=cid,
        )
        return body

    def state(self) -> QuadState:
        pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        vel, omega_w = p.getBaseVelocity(self.body_id, physicsClientId=self.client)
        return QuadState(
            pos_w=np.array(pos, dtype=float),
            quat_xyzw=np.array(quat, dtype=float),
            vel_w=np.array(vel, dtype=float),
            omega_body=np.array(_world_to_body(quat, omega_w), dtype=float),
            yaw=_yaw_of(*quat),
        )

    def set_target(
        self,
        pos_w: Sequence[float] | FloatArray,
        vel_w: Sequence[float] | FloatArray = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
    ) -> None:
        """Set the setpoint: position (3,) [m; world], velocity (3,) [m/s; world], yaw [rad].

        Held until replaced.
        """
        self._target_pos_w = (float(pos_w[0]), float(pos_w[1]), float(pos_w[2]))
        self._target_vel_w = (float(vel_w[0]), float(vel_w[1]), float(vel_w[2]))
        self._target_yaw = float(yaw)

    @property
    def target(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """The held setpoint: position [m; world], velocity [m/s; world], yaw [rad]."""
        return self._target_pos_w, self._target_vel_w, self._target_yaw

    def pre_step(self, dt: float) -> None:
        """Run the flight controller and apply the rotor forces for the next physics step [s]."""
        cid = self.client
        body = self.body_id
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, omega_w = p.getBaseVelocity(body, physicsClientId=cid)
        self.rpm = self.controller.compute(
            dt,
            pos,
            quat,
            vel,
            _world_to_body(quat, omega_w),
            self._target_pos_w,
            self._target_vel_w,
            self._target_yaw,
        )
        tau = self.quad.motor_time_constant
        if tau > 0.0:
            alpha = 1.0 - math.exp(-dt / tau)
            r0, r1, r2, r3 = self.rotor_rpm
            c0, c1, c2, c3 = self.rpm
            self.rotor_rpm = (
                r0 + alpha * (c0 - r0),
                r1 + alpha * (c1 - r1),
                r2 + alpha * (c2 - r2),
                r3 + alpha * (c3 - r3),
            )
        else:
            self.rotor_rpm = self.rpm
        # Each rotor i pushes kf*rpm_i^2 along body +z at its position r_i and twists the
        # body by sign_i*km*rpm_i^2 about +z. Their sum is applied as one wrench at the
        # centre of mass (the same rigid-body motion, two PyBullet calls instead of five):
        # thrust sum(F_i) along +z, torque sum(r_i x F_i) + yaw torque, body frame.
        kf, km = self.quad.kf, self.quad.km
        thrust = tx = ty = tz = 0.0
        for rpm, rotor_pos, sign in zip(
            self.rotor_rpm, self._rotor_pos_b, ROTOR_YAW_SIGN, strict=True
        ):
            w2 = rpm * rpm
            f = kf * w2
            thrust += f
            tx += rotor_pos[1] * f
            ty -= rotor_pos[0] * f
            tz += sign * km * w2
        p.applyExternalForce(
            body,
            -1,
            forceObj=(0.0, 0.0, thrust),
            posObj=(0.0, 0.0, 0.0),
            flags=p.LINK_FRAME,
            physicsClientId=cid,
        )
        p.applyExternalTorque(
            body, -1, torqueObj=(tx, ty, tz), flags=p.LINK_FRAME, physicsClientId=cid
        )
        drag = self.quad.linear_drag
        if drag > 0.0:
            p.applyExternalForce(
                body,
                -1,
                forceObj=(-drag * vel[0], -drag * vel[1], -drag * vel[2]),
                posObj=pos,
                flags=p.WORLD_FRAME,
                physicsClientId=cid,
            )
