"""The in-process runner: world, drone agent and robot agent in one loop.

Each control period: read the drone's and the robot's state from the world, tick
the drone agent (APF plan), tick the robot agent (impedance link, obstacle links,
safety layer, PID) with the lidar scan when one is due, hand both commands to the
world and advance the physics by one control period. The run ends on success (the
drone within 0.15 m and the robot within 0.3 m of the goal), when the robot reports
itself stuck, or at the scenario's time limit.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.drone.agent import DroneAgent, DroneAgentConfig, berth_for
from agents.robot.agent import RobotAgent, RobotAgentConfig, RobotCommand
from shared.geometry import norm2
from shared.params import TABLE_I, ActiveParams, resolve_params
from shared.summary import RunSummary
from sim.metrics import max_deviation, near_misses, path_length, rms, rms_jerk
from sim.physics.world import World, WorldConfig
from sim.scenarios.spec import Scenario

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotAgentConfig = field(default_factory=RobotAgentConfig)
    drone: DroneAgentConfig = field(default_factory=DroneAgentConfig)
    # end the run as soon as both agents are at the goal
    stop_on_success: bool = True
    # samples within this of the cruise altitude count as "at cruise" [m]
    cruise_tolerance: float = 0.05
    # the robot's follower: "impedance" (the method) or "dwb" (a dynamic-window local planner
    # following the drone's ground track, the baseline of docs/EVALUATION.md)
    follower: str = "impedance"
    # end the run at its first collision (it has failed; evaluation trials save the time)
    stop_on_collision: bool = False

    def __post_init__(self) -> None:
        if self.follower not in FOLLOWERS:
            raise ValueError(
                f"follower must be one of {', '.join(FOLLOWERS)}, got {self.follower!r}"
            )


FOLLOWERS: tuple[str, ...] = ("impedance", "dwb")


def make_follower(
    kind: str,
    cfg: RobotAgentConfig,
    active: ActiveParams,
    goal: np.ndarray,
    arena: Any,
    tall: list[Any],
) -> Any:
    """The robot's agent for ``kind`` (see ``RunConfig.follower``)."""
    if kind == "dwb":
        from agents.robot.local_planner import DwbFollower

        return DwbFollower(cfg, active, goal, arena, tall)
    return RobotAgent(cfg, active, goal, arena, tall)


def for_scenario(cfg: RunConfig, scenario: Scenario) -> RunConfig:
    """``cfg`` with what the scenario asks of the vehicles and sensors: an agile drone's
    limits, degraded lidar (noise, dropped returns)."""
    if scenario.drone is not None:
        apf = replace(cfg.drone.apf, v_max=scenario.drone.max_speed, a_max=scenario.drone.max_accel)
        cfg = replace(cfg, drone=replace(cfg.drone, apf=apf))
    if scenario.sensors is not None:
        s = scenario.sensors
        noise = max(cfg.world.lidar.noise_std, s.lidar_noise_m)
        lidar = replace(cfg.world.lidar, noise_std=noise, dropout=s.lidar_dropout)
        cfg = replace(cfg, world=replace(cfg.world, lidar=lidar))
    return cfg


def make_config(
    footprint_width: float | None = None,
    footprint_length: float | None = None,
    camera_hz: int = 0,
    impedance: bool = True,
    obstacle_links: bool = True,
) -> RunConfig:
    """A consistent configuration: everything footprint-dependent derived from one place."""
    base = RunConfig()
    fp = base.robot.footprint
    if footprint_width is not None or footprint_length is not None:
        fp = replace(fp, width=footprint_width or fp.width, length=footprint_length or fp.length)
    berth = berth_for(fp)
    apf = replace(
        base.drone.apf,
        berth=berth,
        wall_berth=berth,
        d_safe=max(base.drone.apf.d_safe, berth + 0.3),
    )
    world = replace(base.world, footprint=fp, camera_hz=camera_hz)
    robot = replace(
        base.robot,
        footprint=fp,
        dt=1.0 / world.control_hz,
        impedance=impedance,
        obstacle_links=obstacle_links,
    )
    drone = replace(base.drone, apf=apf, dt=1.0 / world.control_hz)
    return RunConfig(world=world, robot=robot, drone=drone)


def active_params_for(scenario: Scenario, spec: str | None) -> ActiveParams:
    """``--params`` absent: the family's oracle row (source ``default``); else pinned."""
    if spec is None or spec.lower() == "oracle":
        return ActiveParams(scenario.family, TABLE_I[scenario.family], "default", 0)
    case_id, params = resolve_params(spec)
    return ActiveParams(case_id, params, "operator", 1)


def _v(a: Any) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


def scenario_message(scenario: Scenario) -> dict[str, Any]:
    movers = scenario.mover_names()
    return {
        "name": scenario.name,
        "seed": scenario.seed,
        "family": scenario.family,
        "arena": scenario.arena.model_dump(),
        "start": [scenario.start.x, scenario.start.y, scenario.start.yaw],
        "goal": [scenario.goal.x, scenario.goal.y],
        "obstacles": [
            {
                "name": o.name,
                "kind": o.kind,
                "shape": o.shape,
                "center": list(o.center),
                "size": list(o.size),
                "height": o.height,
                "yaw": o.yaw,
                "moving": o.name in movers,
            }
            for o in scenario.obstacles2d()
        ],
        "movers": [m.model_dump() for m in scenario.movers],
    }


class RunTrace:
    """What a run's summary is computed from, sampled once per control period."""

    def __init__(self, cfg: RunConfig, goal_w: np.ndarray) -> None:
        self.cfg = cfg
        self.goal = np.asarray(goal_w, dtype=float)[:2]
        self.drone_xy: list[list[float]] = []
        self.robot_xy: list[list[float]] = []
        self.window_open = False
        self.success = False
        self.stuck = False
        self.time_to_goal: float | None = None
        # per control period, in the same window: the robot's velocity [m/s] (2,), its
        # distance to the impedance reference [m], its clearance [m]
        self.robot_vel: list[list[float]] = []
        self.formation: list[float] = []
        self.clearance: list[float] = []

    def observe(
        self, t: float, drone_pos_w: np.ndarray, robot_pos_w: np.ndarray, collisions: int
    ) -> bool:
        """Take one sample; True once both agents are at the goal."""
        cfg = self.cfg
        if not self.window_open and (
            abs(float(drone_pos_w[2]) - cfg.drone.apf.cruise_alt) <= cfg.cruise_tolerance
        ):
            self.window_open = True
        if self.window_open:
            self.drone_xy.append([float(drone_pos_w[0]), float(drone_pos_w[1])])
            self.robot_xy.append([float(robot_pos_w[0]), float(robot_pos_w[1])])
        d_drone = norm2(np.asarray(drone_pos_w)[:2] - self.goal)
        d_robot = norm2(np.asarray(robot_pos_w)[:2] - self.goal)
        if d_drone <= cfg.drone.goal_tolerance and d_robot <= cfg.robot.goal_tolerance:
            self.success = collisions == 0
            self.time_to_goal = t
            return True
        return False

    def track(self, robot_vel_w: Any, robot_pos_w: Any, x_ref: Any, clearance: float) -> None:
        """What smoothness, tracking and near misses are computed from, one sample per
        control period (once the window is open). ``x_ref`` may be None (no command yet)."""
        if not self.window_open:
            return
        v = np.asarray(robot_vel_w, dtype=float)
        self.robot_vel.append([float(v[0]), float(v[1])])
        if x_ref is not None:
            ref = np.asarray(x_ref, dtype=float)
            pos = np.asarray(robot_pos_w, dtype=float)
            self.formation.append(math.hypot(float(ref[0] - pos[0]), float(ref[1] - pos[1])))
        self.clearance.append(float(clearance))

    def summary(
        self,
        sc: Scenario,
        world: World,
        interventions: int,
        links_formed: int,
        wall: float,
        active: ActiveParams,
    ) -> RunSummary:
        sim_t = world.t
        dt = world.dt_control
        d_xy = np.array(self.drone_xy).reshape(-1, 2)
        r_xy = np.array(self.robot_xy).reshape(-1, 2)
        if self.success:
            reason = "success"
        elif world.collisions:
            reason = "collision"
        else:
            reason = "stuck" if self.stuck else "time limit"
        fields: dict[str, Any] = {
            "scenario": sc.name,
            "family": sc.family,
            "seed": sc.seed,
            "success": bool(self.success),
            "clean_success": bool(self.success and interventions == 0),
            "reason": reason,
            "collisions": int(world.collisions),
            "drone_path_m": round(path_length(d_xy), 4),
            "robot_path_m": round(path_length(r_xy), 4),
            "max_deviation_m": round(max_deviation(r_xy, d_xy), 4),
            "rms_jerk_mps3": round(rms_jerk(np.array(self.robot_vel).reshape(-1, 2), dt), 4),
            "formation_rms_m": round(rms(self.formation), 4),
            "formation_max_m": round(max(self.formation, default=0.0), 4),
            "near_misses": near_misses(self.clearance),
            "min_clearance_m": round(
                min(float(world.min_clearance), self.cfg.world.clearance_range), 4
            ),
            "safety_interventions": int(interventions),
            "obstacle_links_formed": int(links_formed),
            "stuck": bool(self.stuck),
            "time_to_goal_s": None if self.time_to_goal is None else round(self.time_to_goal, 3),
            "sim_time_s": round(sim_t, 3),
            "wall_time_s": round(wall, 3),
            "realtime_factor": round(sim_t / wall, 2) if wall > 0 else None,
            "params": active.to_dict(),
        }
        return RunSummary(**fields)


class Runner:
    """One run of a scenario; ``run()`` returns its summary."""

    def __init__(
        self,
        scenario: Scenario,
        active: ActiveParams,
        cfg: RunConfig | None = None,
        record: str | Path | None = None,
        gui: bool = False,
        noise_seed: int | None = None,
        live: Any = None,
    ) -> None:
        self.scenario = scenario
        self.cfg = for_scenario(cfg or make_config(), scenario)
        self.active = active
        seed = scenario.seed if noise_seed is None else noise_seed
        self.world = World(scenario, self.cfg.world, gui=gui, noise_seed=seed or 0)
        self.gui = gui
        arena, tall = scenario.arena_geom, scenario.tall()
        goal = np.array([scenario.goal.x, scenario.goal.y])
        start = np.array([scenario.start.x, scenario.start.y])
        self.drone = DroneAgent(self.cfg.drone, arena, tall, goal, start)
        self.robot = make_follower(self.cfg.follower, self.cfg.robot, active, goal, arena, tall)
        sensors = scenario.sensors
        # the poses the agents act on are this many control periods old
        self._lag = round((sensors.pose_latency_s if sensors else 0.0) * self.cfg.world.control_hz)
        self._history: deque[tuple[Any, Any]] = deque(maxlen=self._lag + 1)
        self.goal = goal
        self.record_path = Path(record) if record else None
        # a sim.records.live.LiveView: the record's channels streamed as the run goes, at real time
        self.live = live

    def run(self) -> RunSummary:
        from sim.records.record import RunRecorder

        recorder = RunRecorder(self.record_path) if self.record_path else None
        sink: Any = recorder
        if self.live is not None:  # the live view is its owner's to close
            from sim.records.live import Tee

            sink = Tee(recorder, self.live)
        try:
            summary = self._loop(sink)
            if sink is not None:
                sink.write("/outcome", self.world.t, summary.as_dict())
            return summary
        finally:
            if recorder is not None:
                recorder.close()
            self.world.close()

    def _loop(self, rec: Any) -> RunSummary:
        sc, cfg, world = self.scenario, self.cfg, self.world
        dt = world.dt_control
        n_max = int(math.ceil(sc.time_limit_s / dt))
        trace = RunTrace(cfg, self.goal)
        if rec is not None:
            rec.write("/scenario", 0.0, scenario_message(sc))
            rec.write("/params", 0.0, self.active.to_dict())
        wall0 = time.perf_counter()
        prev_path: np.ndarray | None = None
        for _ in range(n_max):
            t = world.t
            ds = world.drone_state()
            rs = world.robot_state()
            if trace.observe(t, ds.pos_w, rs.pos_w, world.collisions) and cfg.stop_on_success:
                break
            scan = world.scan() if world.lidar_due() else None
            sds, srs, scan = self._sensed(ds, rs, scan)
            plan = self.drone.tick(t, sds.pos_w, srs.pos_w)
            # The robot uses the plan the drone published on the previous tick: that is
            # what it has in hand over the bus too, so sim and the distributed stack
            # compute the same thing.
            cmd = self.robot.tick(
                t, srs.pos_w, srs.yaw, srs.vel_w, sds.pos_w[:2], sds.vel_w[:2], scan, prev_path
            )
            trace.track(rs.vel_w, rs.pos_w, cmd.x_ref, world.robot_clearance)
            prev_path = plan.path_w
            world.set_drone_target(plan.target_w, plan.velocity_w, 0.0)
            world.set_robot_wheels(cmd.wheel_left, cmd.wheel_right)
            if rec is not None:
                self._record(rec, t, ds, rs, plan, cmd, scan is not None)
            if cmd.stuck:
                trace.stuck = True
                logger.warning("robot reports itself stuck at t=%.1f s", t)
                break
            world.step_control()
            if cfg.stop_on_collision and world.collisions:
                break
            if self.gui or self.live is not None:
                time.sleep(dt)
        return trace.summary(
            sc,
            world,
            self.robot.safety.interventions,
            self.robot.links.formed_count,
            time.perf_counter() - wall0,
            self.active,
        )

    def _sensed(self, ds: Any, rs: Any, scan: Any) -> tuple[Any, Any, Any]:
        """The drone's and the robot's states as the agents see them (``pose_latency_s`` old
        under degraded sensing), and the scan stamped with the pose the robot believes in."""
        if not self._lag:
            return ds, rs, scan
        self._history.append((ds, rs))
        old_ds, old_rs = self._history[0]
        if scan is not None:
            scan = replace(scan, origin_w=np.asarray(old_rs.pos_w)[:2].copy(), yaw=old_rs.yaw)
        return old_ds, old_rs, scan

    def _record(
        self, rec: Any, t: float, ds: Any, rs: Any, plan: Any, cmd: RobotCommand, scanned: bool
    ) -> None:
        movers = self.world.mover_positions() if scanned and self.world.movers else None
        record_tick(rec, t, ds, rs, plan.target_w, plan.velocity_w, cmd, movers)


def record_tick(
    rec: Any,
    t: float,
    ds: Any,
    rs: Any,
    setpoint_pos: Any,
    setpoint_vel: Any,
    cmd: Any,
    movers: list[tuple[str, np.ndarray]] | None,
) -> None:
    """One control period into the run's record (``sim.records.record`` channels). ``cmd`` is the
    robot agent's command, in process or as received over the bus (same fields);
    ``setpoint_pos`` / ``cmd`` may be None when none has arrived yet."""
    rec.write(
        "/drone/pose", t, {"position": _v(ds.pos_w), "velocity": _v(ds.vel_w), "yaw": float(ds.yaw)}
    )
    rec.write(
        "/robot/pose",
        t,
        {
            "position": _v(rs.pos_w),
            "yaw": float(rs.yaw),
            "velocity": _v(rs.vel_w),
            "speed": norm2(rs.vel_w),
        },
    )
    if setpoint_pos is not None:
        rec.write(
            "/drone/setpoint", t, {"position": _v(setpoint_pos), "velocity": _v(setpoint_vel)}
        )
    if cmd is not None:
        rec.write(
            "/robot/cmd",
            t,
            {
                "v": cmd.v,
                "omega": cmd.omega,
                "wheel_left": cmd.wheel_left,
                "wheel_right": cmd.wheel_right,
            },
        )
        rec.write(
            "/robot/reference",
            t,
            {"x_ref": _v(cmd.x_ref), "delta": _v(cmd.dx), "deflection": _v(cmd.delta)},
        )
        rec.write(
            "/robot/links",
            t,
            {
                "links": [
                    {
                        "obstacle_id": lk.obstacle_id,
                        "center": _v(lk.center),
                        "radius": lk.radius,
                        "r_imp": lk.r_imp,
                        "deflection": _v(lk.deflection),
                    }
                    for lk in cmd.links
                ]
            },
        )
    if movers:
        rec.write(
            "/obstacles/movers", t, {"movers": [{"name": n, "center": _v(c)} for n, c in movers]}
        )


def run_scenario(
    scenario: Scenario,
    params: str | None = None,
    cfg: RunConfig | None = None,
    record: str | Path | None = None,
    gui: bool = False,
    live: Any = None,
) -> RunSummary:
    """Run one scenario to its end and return its summary (docs/DESIGN.md, "Metrics"); with
    ``live`` (a ``sim.records.live.LiveView``) at real time, streaming as it goes."""
    active = active_params_for(scenario, params)
    return Runner(scenario, active, cfg, record, gui, live=live).run()
