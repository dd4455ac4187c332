"""The PyBullet warehouse: floor, walls, tall and short obstacles, movers, the
quadrotor and the Husky, a 2-D lidar, contacts and clearances.

Rates are explicit and checked (physics 240 Hz, control 48 Hz, lidar 12 Hz, camera
1 Hz by default; each must divide the physics rate into whole control periods).
DIRECT mode by default; ``gui=True`` opens the PyBullet window.

Collision groups: obstacles and walls are group 1 (the lidar's ray mask), the robot
2, the drone 4, the floor 8; every body collides with every other, so any contact of
an agent with an obstacle or a wall is seen and counted.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from agents.robot.agent import Scan
from shared.geometry import FloatArray, Obstacle2D
from sim.physics.appearance import (
    Appearance,
    BodyIds,
    apply_appearance,
    box_visual_shape,
    sample_appearance,
)
from sim.physics.lidar import cast
from sim.physics.quadrotor import Quadrotor, QuadState
from sim.physics.quiet import import_pybullet, quiet_c_stdout
from sim.physics.world_config import LidarConfig, Mover, RobotState, WorldConfig
from sim.scenarios.spec import Scenario

p = import_pybullet()
logger = logging.getLogger(__name__)

# the configuration and state records live in ``world_config``; importable from here too
__all__ = ["LidarConfig", "Mover", "RobotState", "World", "WorldConfig"]

GROUP_OBSTACLE, GROUP_ROBOT, GROUP_DRONE, GROUP_FLOOR = 1, 2, 4, 8
WALL_HEIGHT_M = 0.6
WALL_THICKNESS_M = 0.1


class World:
    """One warehouse run in a PyBullet client of its own."""

    def __init__(
        self,
        scenario: Scenario,
        cfg: WorldConfig | None = None,
        gui: bool = False,
        noise_seed: int = 0,
    ) -> None:
        self.cfg = cfg or WorldConfig()
        self.scenario = scenario
        self.rng = np.random.default_rng(noise_seed)
        with quiet_c_stdout():
            self.client = p.connect(p.GUI if gui else p.DIRECT)
        self.dt_physics = 1.0 / self.cfg.physics_hz
        self.dt_control = 1.0 / self.cfg.control_hz
        self.tick_count = 0
        self.t = 0.0
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(self.dt_physics, physicsClientId=c)
        # 10 solver iterations without cone friction: the Husky's contacts are much cheaper
        # and its motion over a drive is the same; the replicas' figures (bench/replicas.py)
        # were unchanged by it.
        p.setPhysicsEngineParameter(
            numSolverIterations=self.cfg.solver_iterations, enableConeFriction=0, physicsClientId=c
        )
        self.obstacles: dict[str, Obstacle2D] = {o.name: o for o in scenario.obstacles2d()}
        self.floor = self._make_floor()
        self.walls = self._make_walls()
        self.bodies: dict[str, int] = {
            name: self._make_obstacle(ob) for name, ob in self.obstacles.items()
        }
        self._positions = {name: ob.center_w for name, ob in self.obstacles.items()}
        self.movers: list[Mover] = []
        for mv in scenario.movers:
            path = np.array(mv.path, dtype=float)
            ob = self.obstacles[mv.obstacle]
            self.movers.append(
                Mover(
                    mv.obstacle,
                    self.bodies[mv.obstacle],
                    path,
                    mv.speed,
                    mode=mv.mode,
                    wait_s=mv.start_s,
                    yields=mv.yields,
                )
            )
            self._place(self.bodies[mv.obstacle], path[0], ob)
            self._positions[mv.obstacle] = path[0].copy()
        self.robot = self._make_robot()
        start = np.array([scenario.start.x, scenario.start.y, self.cfg.cruise_alt])
        self.drone = Quadrotor(c, start, 0.0, self.cfg.quad, self.cfg.flight)
        p.setCollisionFilterGroupMask(self.drone.body_id, -1, GROUP_DRONE, 0xFF, physicsClientId=c)
        self.drone.set_target(start, np.zeros(3), 0.0)
        self._lidar_angles = self.cfg.lidar.angles()
        self._lidar_every = (
            self.cfg.control_hz // self.cfg.lidar.rate_hz if self.cfg.lidar.rate_hz else 0
        )
        self._camera_every = self.cfg.control_hz // self.cfg.camera_hz if self.cfg.camera_hz else 0
        self._wheels = (0.0, 0.0)
        self._contacts: set[tuple[str, str]] = set()
        self.collisions = 0
        self.collision_log: list[tuple[float, str, str]] = []
        self.min_clearance = math.inf
        # the robot's clearance over the last control period [m], capped at clearance_range
        self.robot_clearance = self.cfg.clearance_range
        self.appearance: Appearance | None = None
        self._camera: Any = None
        self._settle_robot()

    # ----------------------------------------------------------------- building
    def _make_floor(self) -> int:
        c, a = self.client, self.scenario.arena
        w, h = (a.x_max - a.x_min) + 4.0, (a.y_max - a.y_min) + 4.0
        # A collision plane (cheaper contacts than a box) carrying a thin box as its
        # visual: without a visual of its own, PyBullet would draw the infinite plane,
        # which costs the CPU renderer extra time every frame (bench/camera_cost.py).
        col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        vis = box_visual_shape(c, (w / 2, h / 2, 0.001), (0.75, 0.75, 0.72, 1.0))
        body = p.createMultiBody(
            0,
            col,
            vis,
            basePosition=[(a.x_min + a.x_max) / 2, (a.y_min + a.y_max) / 2, 0.0],
            physicsClientId=c,
        )
        self.floor_visual = int(body)
        p.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
        p.setCollisionFilterGroupMask(body, -1, GROUP_FLOOR, 0xFF, physicsClientId=c)
        return int(body)

    def _make_walls(self) -> list[int]:
        c, a = self.client, self.scenario.arena
        t, hgt = WALL_THICKNESS_M, WALL_HEIGHT_M
        cx, cy = (a.x_min + a.x_max) / 2, (a.y_min + a.y_max) / 2
        lx, ly = a.x_max - a.x_min + 2 * t, a.y_max - a.y_min
        specs = [
            ((cx, a.y_max + t / 2), (lx / 2, t / 2)),
            ((cx, a.y_min - t / 2), (lx / 2, t / 2)),
            ((a.x_max + t / 2, cy), (t / 2, ly / 2)),
            ((a.x_min - t / 2, cy), (t / 2, ly / 2)),
        ]
        walls = []
        for (x, y), (hx, hy) in specs:
            col = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=[hx, hy, hgt / 2], physicsClientId=c
            )
            vis = p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=[hx, hy, hgt / 2],
                rgbaColor=[0.55, 0.55, 0.6, 1],
                physicsClientId=c,
            )
            body = p.createMultiBody(0, col, vis, basePosition=[x, y, hgt / 2], physicsClientId=c)
            p.setCollisionFilterGroupMask(body, -1, GROUP_OBSTACLE, 0xFF, physicsClientId=c)
            walls.append(int(body))
        return walls

    def _shape(self, ob: Obstacle2D) -> tuple[int, int]:
        c = self.client
        color = [0.35, 0.4, 0.5, 1] if ob.kind == "tall" else [0.7, 0.45, 0.2, 1]
        if ob.shape == "cylinder":
            col = p.createCollisionShape(
                p.GEOM_CYLINDER, radius=ob.size[0], height=ob.height, physicsClientId=c
            )
            vis = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=ob.size[0],
                length=ob.height,
                rgbaColor=color,
                physicsClientId=c,
            )
        else:
            he = (ob.size[0], ob.size[1], ob.height / 2)
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(he), physicsClientId=c)
            vis = box_visual_shape(c, he, (color[0], color[1], color[2], color[3]))
        return int(col), int(vis)

    def _make_obstacle(self, ob: Obstacle2D) -> int:
        c = self.client
        col, vis = self._shape(ob)
        quat = p.getQuaternionFromEuler([0, 0, ob.yaw])
        body = p.createMultiBody(
            0,
            col,
            vis,
            basePosition=[ob.center[0], ob.center[1], ob.height / 2],
            baseOrientation=quat,
            physicsClientId=c,
        )
        p.setCollisionFilterGroupMask(body, -1, GROUP_OBSTACLE, 0xFF, physicsClientId=c)
        return int(body)

    def _place(self, body: int, xy: FloatArray, ob: Obstacle2D) -> None:
        quat = p.getQuaternionFromEuler([0, 0, ob.yaw])
        p.resetBasePositionAndOrientation(
            body, [float(xy[0]), float(xy[1]), ob.height / 2], quat, physicsClientId=self.client
        )

    def _make_robot(self) -> int:
        import pybullet_data

        c, st = self.client, self.scenario.start
        with quiet_c_stdout():
            body = p.loadURDF(
                f"{pybullet_data.getDataPath()}/husky/husky.urdf",
                [st.x, st.y, 0.02],
                p.getQuaternionFromEuler([0, 0, st.yaw]),
                physicsClientId=c,
            )
        self.wheel_joints = [2, 3, 4, 5]
        for link in range(-1, p.getNumJoints(body, physicsClientId=c)):
            p.setCollisionFilterGroupMask(body, link, GROUP_ROBOT, 0xFF, physicsClientId=c)
        # Skid steering: the wheels slip sideways far more easily than they roll, so
        # the Husky turns roughly as a differential drive and the heading PID closes the
        # rest of the gap.
        for j in self.wheel_joints:
            p.changeDynamics(
                body,
                j,
                lateralFriction=1.0,
                anisotropicFriction=list(self.cfg.wheel_anisotropic_friction),
                physicsClientId=c,
            )
        return int(body)

    def _settle_robot(self) -> None:
        """Let the Husky come to rest on its wheels before the run's clock starts."""
        for _ in range(int(0.5 * self.cfg.physics_hz)):
            self._apply_wheels(0.0, 0.0)
            self.drone.pre_step(self.dt_physics)
            p.stepSimulation(physicsClientId=self.client)
        self._contacts.clear()

    # ---------------------------------------------------------------- state I/O
    def drone_state(self) -> QuadState:
        return self.drone.state()

    def robot_state(self) -> RobotState:
        c = self.client
        pos, quat = p.getBasePositionAndOrientation(self.robot, physicsClientId=c)
        lin, ang = p.getBaseVelocity(self.robot, physicsClientId=c)
        yaw = p.getEulerFromQuaternion(quat)[2]
        return RobotState(np.array(pos[:2]), float(yaw), np.array(lin[:2]), float(ang[2]))

    def set_drone_target(self, pos_w: FloatArray, vel_w: FloatArray, yaw: float = 0.0) -> None:
        self.drone.set_target(pos_w, vel_w, yaw)

    def set_robot_wheels(self, left: float, right: float) -> None:
        """Wheel speeds [rad/s], held until replaced."""
        self._wheels = (float(left), float(right))

    def _apply_wheels(self, left: float, right: float) -> None:
        f = self.cfg.wheel_force
        p.setJointMotorControlArray(
            self.robot,
            self.wheel_joints,
            p.VELOCITY_CONTROL,
            targetVelocities=[left, right, left, right],
            forces=[f, f, f, f],
            physicsClientId=self.client,
        )

    def mover_positions(self) -> list[tuple[str, FloatArray]]:
        return [(m.name, m.position()) for m in self.movers]

    def current_obstacles(self) -> list[Obstacle2D]:
        """Every obstacle at its present place (movers moved)."""
        moved = {m.name: m.position() for m in self.movers}
        return [
            ob.moved_to((float(moved[n][0]), float(moved[n][1]))) if n in moved else ob
            for n, ob in self.obstacles.items()
        ]

    # ------------------------------------------------------------------ sensing
    def lidar_due(self) -> bool:
        return bool(self._lidar_every) and self.tick_count % self._lidar_every == 0

    def camera_due(self) -> bool:
        return bool(self._camera_every) and self.tick_count % self._camera_every == 0

    def scan(self) -> Scan:
        """Cast the lidar from the robot's current pose."""
        lc = self.cfg.lidar
        st = self.robot_state()
        a = self._lidar_angles + st.yaw
        origin = [float(st.pos_w[0]), float(st.pos_w[1]), lc.height]
        ends = (
            np.zeros((0, 3))
            if lc.backend != "bullet"
            else np.stack(
                [
                    st.pos_w[0] + lc.max_range * np.cos(a),
                    st.pos_w[1] + lc.max_range * np.sin(a),
                    np.full_like(a, lc.height),
                ],
                axis=1,
            )
        )
        if lc.backend == "bullet":
            hits = p.rayTestBatch(
                [origin] * len(a),
                ends.tolist(),
                collisionFilterMask=GROUP_OBSTACLE,
                physicsClientId=self.client,
            )
            frac = np.array([h[2] if h[0] >= 0 else 1.0 for h in hits])
            ranges = frac * lc.max_range
        else:
            ranges = cast(
                st.pos_w, a, lc.max_range, self.current_obstacles(), self.scenario.arena_geom
            )
        hit = ranges < lc.max_range
        if lc.noise_std > 0:
            ranges = np.where(hit, ranges + self.rng.normal(0.0, lc.noise_std, len(a)), ranges)
        if lc.dropout > 0:
            hit &= self.rng.random(len(a)) >= lc.dropout
        ranges = np.where(hit, np.clip(ranges, 0.0, lc.max_range * 0.999), lc.max_range)
        return Scan(
            self.t, st.pos_w.copy(), st.yaw, self._lidar_angles.copy(), ranges, lc.max_range
        )

    def _name_of(self, body: int) -> str | None:
        if body in self.walls:
            return "wall"
        for name, b in self.bodies.items():
            if b == body:
                return name
        return None

    def _check_contacts(self) -> None:
        c = self.client
        now: set[tuple[str, str]] = set()
        for agent, body in (("robot", self.robot), ("drone", self.drone.body_id)):
            for cp in p.getContactPoints(bodyA=body, physicsClientId=c):
                other = self._name_of(int(cp[2]))
                if other is not None:
                    now.add((agent, other))
        for pair in now - self._contacts:
            self.collisions += 1
            self.collision_log.append((self.t, *pair))
            logger.warning("collision at t=%.2f s: %s with %s", self.t, *pair)
        self._contacts = now
        rng = self.cfg.clearance_range
        robot_xy = self.robot_state().pos_w
        drone_xy = self.drone.state().pos_w[:2]
        reach = {
            self.robot: self.cfg.footprint.half_diagonal + rng,
            self.drone.body_id: self.cfg.quad.collision_radius + rng,
        }
        arena = self.scenario.arena_geom
        self.robot_clearance = rng
        for body, xy in ((self.robot, robot_xy), (self.drone.body_id, drone_xy)):
            others = [
                b
                for name, b in self.bodies.items()
                if float(np.hypot(*(xy - self._positions[name]))) - self.obstacles[name].radius
                < reach[body]
            ]
            if float(arena.wall_distance(xy[None, :])[0]) < reach[body]:
                others += self.walls
            for near in others:
                for cp in p.getClosestPoints(body, near, rng, physicsClientId=c):
                    self.min_clearance = min(self.min_clearance, float(cp[8]))
                    if body == self.robot:
                        self.robot_clearance = min(self.robot_clearance, float(cp[8]))

    def _move_obstacles(self, dt: float) -> None:
        c = self.client
        for m in self.movers:
            if m.yields:
                close = p.getClosestPoints(
                    m.body, self.robot, self.cfg.mover_pause_m, physicsClientId=c
                ) or p.getClosestPoints(
                    m.body, self.drone.body_id, self.cfg.mover_pause_m, physicsClientId=c
                )
                m.paused = bool(close)
                if m.paused:
                    continue
            m.advance(dt)
            self._place(m.body, m.position(), self.obstacles[m.name])
            self._positions[m.name] = m.position()

    # ------------------------------------------------------------------ stepping
    def step_control(self) -> None:
        """Advance one control period: movers, wheels, rotor physics, contacts."""
        c = self.client
        self._move_obstacles(self.dt_control)
        left, right = self._wheels
        self._apply_wheels(left, right)
        for _ in range(self.cfg.steps_per_control):
            self.drone.pre_step(self.dt_physics)
            p.stepSimulation(physicsClientId=c)
        self.tick_count += 1
        self.t = self.tick_count * self.dt_control
        self._check_contacts()

    # ------------------------------------------------------------------ camera
    def body_ids(self) -> BodyIds:
        tall = {n: self.bodies[n] for n, ob in self.obstacles.items() if ob.kind == "tall"}
        short = {n: self.bodies[n] for n, ob in self.obstacles.items() if ob.kind == "short"}
        return BodyIds(
            self.floor_visual, list(self.walls), tall, short, self.drone.body_id, self.robot
        )

    def set_appearance(self, seed: int | None) -> Appearance:
        """Paint the scene: the fixed default look (``None``) or the look drawn from ``seed``."""
        tall = [n for n, ob in self.obstacles.items() if ob.kind == "tall"]
        short = [n for n, ob in self.obstacles.items() if ob.kind == "short"]
        look = sample_appearance(seed or 0, tall, short, randomize=seed is not None)
        apply_appearance(self.client, self.body_ids(), look)
        self.appearance = look
        return look

    def render(self, lighting: str = "good", rng: np.random.Generator | None = None) -> np.ndarray:
        """One top-down camera frame (480, 640, 3) uint8 of the scene as it is now."""
        from sim.physics.camera import TopDownCamera

        if self._camera is None:
            self._camera = TopDownCamera(self.cfg.camera)
        if self.appearance is None:
            self.set_appearance(None)
        frame: np.ndarray = self._camera.render(self.client, lighting, self.appearance, rng)
        return frame

    def close(self) -> None:
        if self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # already gone
                pass
            self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
