"""The PyBullet world as a process on the bus.

    swarmvlm world --scenario case4 --connect tcp/127.0.0.1:7447 [--timing lockstep]

It publishes the scenario, the tall-obstacle map (with the mission's goal), the clock,
both vehicles' poses, the robot's lidar scans and, at the end, the run's outcome; it
applies the drone setpoints and robot commands it receives.

``lockstep``: each control period the world publishes the poses, the scan when one is
due, then the clock tick; it advances only when every live agent has answered for
that tick (the drone with its setpoint, the robot with its command, the camera with an
acknowledgement on ticks that carry a frame). An agent whose liveliness token is gone
is dropped from the barrier and re-admitted when it returns; an answer that does not
come within ``barrier_timeout_s`` (``frame_timeout_s`` for the camera and perception on a
frame tick) is counted as missed and the last command stands.
Staleness is judged on sim time. ``realtime``: the world steps on the wall clock and
applies the newest commands, judging staleness on their receive time; a stale drone
setpoint is replaced by holding position, a stale robot command by stopping.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.bus import Bus, Latest
from shared.keys import Keys
from shared.messages import (
    Ack,
    ActiveParamsMsg,
    ArenaInfo,
    Clock,
    DroneSetpoint,
    LidarScan,
    ObstacleInfo,
    ObstaclePoses,
    PerceptionParams,
    Pose,
    RobotCommand,
    RunOutcome,
    ScenarioInfo,
    TallMap,
    WorldTick,
    drop_counts,
)
from shared.params import ActiveParams, ImpedanceParams
from shared.runtime import Timing, is_stale
from shared.summary import RunSummary
from sim.nodes.router_pause import hold_while_router_lost
from sim.physics.world import World
from sim.runner import RunConfig, RunTrace, make_config, record_tick, scenario_message
from sim.scenarios.spec import Scenario

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldNodeConfig:
    run: RunConfig = field(default_factory=make_config)
    timing: Timing = "lockstep"
    # an agent's answer to a tick is waited for at most this long before it counts as missed
    # [s]; a process that is gone leaves the barrier sooner, with its liveliness token
    barrier_timeout_s: float = 5.0
    # the camera's and perception's answers on a frame tick, at most this long [s]: a frame
    # is rendered and sent through the perception service (the bridge's own request timeout
    # is 5 s), which a busy machine may take seconds to do, and the world waits by design
    frame_timeout_s: float = 15.0
    # the agents that must be alive before the run starts, and how long to wait [s]
    wait_for: tuple[str, ...] = ("drone", "robot")
    wait_timeout_s: float = 60.0
    # commands older than this are stale [s]
    stale_s: float = 0.3
    # the map and scenario are re-published this often for late joiners [s, wall]
    republish_s: float = 1.0
    record: Path | None = None
    # stream the record's channels and the camera to Foxglove on this port (None: off)
    live_port: int | None = None


def _pose(
    t: float, tick: int | None, pos: np.ndarray, vel: np.ndarray, yaw: float, yaw_rate: float = 0.0
) -> Pose:
    p = [float(x) for x in pos] + [0.0] * (3 - len(pos))
    v = [float(x) for x in vel] + [0.0] * (3 - len(vel))
    return Pose(
        t=t,
        tick=tick,
        position=(p[0], p[1], p[2]),
        velocity=(v[0], v[1], v[2]),
        yaw=float(yaw),
        yaw_rate=float(yaw_rate),
    )


class WorldNode:
    def __init__(self, bus: Bus, keys: Keys, scenario: Scenario, cfg: WorldNodeConfig) -> None:
        self.bus, self.keys, self.scenario, self.cfg = bus, keys, scenario, cfg
        self.alive = bus.alive()
        # in lockstep the barrier's answers are taken off Zenoh's channels by the run loop
        # itself (Bus.latest(direct=True)): no callback thread between an answer and the barrier
        direct = cfg.timing == "lockstep"
        self.setpoint = bus.latest(keys.drone_setpoint, DroneSetpoint, direct=direct)
        self.command = bus.latest(keys.robot_cmd, RobotCommand, direct=direct)
        self.ack = bus.latest(keys.camera_ack, Ack, direct=direct)
        self.params = bus.latest(keys.params_active, ActiveParamsMsg)
        self.perception_ack = bus.latest(keys.perception_ack, Ack, direct=direct)
        self.perceived = bus.queue(keys.params_perception, PerceptionParams)
        if bus.router is not None:
            bus.router.on_change(self._router_changed)
        # what perception answered, and when the robot adopted a perceived case
        self._perception: dict[str, Any] = {"answers": 0, "last": None, "adopted": None}
        bus.token("world")
        self.world = World(scenario, cfg.run.world, noise_seed=scenario.seed or 0)
        self.goal = np.array([scenario.goal.x, scenario.goal.y])
        self.missed: dict[str, int] = {"drone": 0, "robot": 0, "camera": 0, "perception": 0}
        self.interventions = 0
        self._links_formed = 0
        self._active_links: set[int] = set()
        self._last_pub = -1e9
        self._last_cmd_tick: int | None = None
        # perf_counter() when the last tick's messages started to go out (benchmarks)
        self.burst_t0 = 0.0
        # the run's stop event (run() sets it): the barrier gives up on it too
        self._stop = threading.Event()
        # the agents the run waits for, as liveliness names (run() fills it)
        self._wanted: set[str] = set()

    # ----------------------------------------------------------------- publish
    def _publish_static(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_pub < self.cfg.republish_s:
            return
        self._last_pub = now
        sc, rc = self.scenario, self.cfg.run
        a = sc.arena
        self.bus.publish(
            self.keys.tall_map,
            TallMap(
                t=self.world.t,
                arena=ArenaInfo(x_min=a.x_min, x_max=a.x_max, y_min=a.y_min, y_max=a.y_max),
                obstacles=[
                    ObstacleInfo(
                        name=o.name,
                        kind=o.kind,
                        shape=o.shape,
                        center=o.center,
                        size=o.size,
                        height=o.height,
                        yaw=o.yaw,
                    )
                    for o in sc.tall()
                ],
                goal=(float(self.goal[0]), float(self.goal[1])),
            ),
        )
        self.bus.publish(
            self.keys.scenario,
            ScenarioInfo(
                t=self.world.t,
                scenario=scenario_message(sc),
                timing=self.cfg.timing,
                control_hz=rc.world.control_hz,
                physics_hz=rc.world.physics_hz,
            ),
        )

    def _poses(self, tick: int | None) -> tuple[Pose, Pose]:
        """The drone's and the robot's pose now."""
        w, t = self.world, self.world.t
        ds, rs = w.drone_state(), w.robot_state()
        return (
            _pose(t, tick, ds.pos_w, ds.vel_w, ds.yaw),
            _pose(t, tick, rs.pos_w, rs.vel_w, rs.yaw, rs.yaw_rate),
        )

    def _publish_poses(self, tick: int | None) -> None:
        drone_pose, robot_pose = self._poses(tick)
        self.bus.publish(self.keys.drone_pose, drone_pose)
        self.bus.publish(self.keys.robot_pose, robot_pose)

    def _publish_state(self, tick: int | None, scan_due: bool, frame_due: bool) -> None:
        """Everything the agents need for a tick: in lockstep one ``WorldTick``; in realtime
        the poses, the scan, the movers and the clock (last) on their own keys, in one burst."""
        w, t = self.world, self.world.t
        drone_pose, robot_pose = self._poses(tick)
        scan: LidarScan | None = None
        if scan_due:
            sc = w.scan()
            scan = LidarScan(
                t=t,
                tick=tick,
                origin=(float(sc.origin_w[0]), float(sc.origin_w[1])),
                yaw=sc.yaw,
                angles=sc.angles.tolist(),
                ranges=sc.ranges.tolist(),
                max_range=sc.max_range,
            )
        movers: ObstaclePoses | None = None
        if w.movers:
            movers = ObstaclePoses(
                t=t,
                tick=tick,
                positions={n: (float(c[0]), float(c[1])) for n, c in w.mover_positions()},
            )
        clock = Clock(
            tick=tick if tick is not None else w.tick_count,
            t=t,
            dt=w.dt_control,
            scan=scan_due,
            frame=frame_due,
            timing=self.cfg.timing,
        )
        self.burst_t0 = time.perf_counter()
        if tick is not None:
            self.bus.publish(
                self.keys.world_tick,
                WorldTick(
                    clock=clock,
                    drone_pose=drone_pose,
                    robot_pose=robot_pose,
                    scan=scan,
                    obstacles=movers,
                ),
            )
            return
        out: list[tuple[str, Any]] = [
            (self.keys.drone_pose, drone_pose),
            (self.keys.robot_pose, robot_pose),
        ]
        if scan is not None:
            out.append((self.keys.robot_scan, scan))
        if movers is not None:
            out.append((self.keys.obstacles, movers))
        out.append((self.keys.clock, clock))
        for key, msg in out:
            self.bus.publish(key, msg)

    # ----------------------------------------------------------------- barrier
    def _await(self, tick: int, frame_due: bool) -> None:
        deadline = time.monotonic() + self.cfg.barrier_timeout_s
        answers: list[tuple[str, Latest[Any], str]] = [
            ("drone", self.setpoint, self.keys.drone_id),
            ("robot", self.command, self.keys.robot_id),
            ("camera", self.ack, "1"),
            ("perception", self.perception_ack, "1"),
        ]
        for _, latest, _ in answers:  # every holder up to date, awaited this tick or not
            assert latest.channel is not None  # lockstep: the holders are direct
            latest.channel.poll()
        for role, latest, ident in answers[:2]:
            self._await_answer(role, latest, ident, tick, deadline)
        if frame_due:
            frame_deadline = time.monotonic() + self.cfg.frame_timeout_s
            for role, latest, ident in answers[2:]:
                self._await_answer(role, latest, ident, tick, max(deadline, frame_deadline))

    def _await_answer(
        self, role: str, latest: Latest[Any], ident: str, tick: int, deadline: float
    ) -> None:
        """Take ``role``'s answers until one is for ``tick``; give up when it leaves the barrier
        (its liveliness token is gone), at ``deadline`` (counted as missed) or on stop."""

        def answered() -> bool:
            msg = latest.get()
            return msg is not None and msg.tick is not None and msg.tick >= tick

        def absent() -> bool:
            return not self.alive.is_alive(role, ident)

        stop = self._stop
        assert latest.channel is not None
        latest.channel.wait_until(
            answered, lambda: absent() or stop.is_set() or time.monotonic() >= deadline
        )
        if not answered() and not absent() and not stop.is_set():
            self.missed[role] += 1
            if self.missed[role] in (1, 10, 100):
                logger.warning(
                    "%s missed tick %d (%d missed so far)", role, tick, self.missed[role]
                )

    # ------------------------------------------------------------------- apply
    def _apply(self, now: float) -> None:
        w = self.world
        sp = self.setpoint.get()
        if sp is not None and not self._stale(sp.t, now, self.setpoint.age()):
            w.set_drone_target(np.array(sp.position), np.array(sp.velocity), sp.yaw)
        else:
            ds = w.drone_state()
            w.set_drone_target(np.array([ds.pos_w[0], ds.pos_w[1], ds.pos_w[2]]), np.zeros(3))
        cmd = self.command.get()
        if cmd is not None and not self._stale(cmd.t, now, self.command.age()):
            w.set_robot_wheels(cmd.wheel_left, cmd.wheel_right)
            key = cmd.tick if cmd.tick is not None else id(cmd)
            if key != self._last_cmd_tick:
                self._last_cmd_tick = key
                self.interventions += int(cmd.intervened)
                ids = {lk.obstacle_id for lk in cmd.links}
                self._links_formed += len(ids - self._active_links)
                self._active_links = ids
        else:
            w.set_robot_wheels(0.0, 0.0)

    def _stale(self, msg_t: float, now_t: float, age: float | None) -> bool:
        return is_stale(self.cfg.timing, msg_t, now_t, age, self.cfg.stale_s)

    def _active_params(self) -> ActiveParams:
        m = self.params.get()
        if m is None:
            return ActiveParams(self.scenario.family, ImpedanceParams(1, 1, 1, 0), "default", -1)
        return ActiveParams(
            m.case_id, ImpedanceParams(m.m, m.k, m.d, m.f_coeff), m.source, m.version
        )

    # --------------------------------------------------------------------- run
    def run(self, stop: threading.Event) -> RunSummary | None:
        from sim.records.record import RunRecorder

        cfg = self.cfg
        self._stop = stop
        self._publish_static(force=True)
        wanted = {
            f"{r}/{self.keys.drone_id if r == 'drone' else self.keys.robot_id}"
            if r in ("drone", "robot")
            else f"{r}/1"
            for r in cfg.wait_for
        }
        logger.info("waiting for %s", ", ".join(sorted(wanted)))
        deadline = time.monotonic() + cfg.wait_timeout_s
        while not stop.is_set() and not self.alive.wait_for(wanted, timeout=0.25):
            self._publish_static()
            self._publish_poses(None)  # the agents start from where the vehicles are
            if time.monotonic() > deadline:
                logger.error(
                    "agents %s did not appear within %.0f s",
                    sorted(wanted - self.alive.present()),
                    cfg.wait_timeout_s,
                )
                return None
        self._publish_static(force=True)
        rec: Any = RunRecorder(cfg.record) if cfg.record else None
        if cfg.live_port is not None:
            from shared.messages import CameraFrame
            from sim.records.live import LiveView, Tee

            live = LiveView(port=cfg.live_port)
            self.bus.on(
                self.keys.camera_frame, CameraFrame, lambda f: live.frame(f.t, f.data, f.encoding)
            )
            rec = Tee(rec, live)
        self._wanted = wanted
        try:
            summary = self._loop(stop, rec)
            if summary is not None:
                if rec is not None:
                    rec.write("/outcome", self.world.t, summary.as_dict())
                self.bus.publish(self.keys.outcome, RunOutcome(t=self.world.t, summary=summary))
                logger.info(
                    "run over: %s",
                    "SUCCESS" if summary.success else f"FAILURE ({summary.reason})",
                )
            return summary
        finally:
            if rec is not None:
                rec.close()

    def _loop(self, stop: threading.Event, rec: Any) -> RunSummary | None:
        sc, cfg, w = self.scenario, self.cfg, self.world
        rc = cfg.run
        trace = RunTrace(rc, self.goal)
        n_max = int(np.ceil(sc.time_limit_s / w.dt_control))
        if rec is not None:
            rec.write("/scenario", 0.0, scenario_message(sc))
        wall0 = time.perf_counter()
        next_wall = time.monotonic()
        last_params = -2
        for _ in range(n_max):
            if stop.is_set():
                logger.info("stopped before the end of the run")
                return None
            self._publish_static()
            t, tick = w.t, w.tick_count
            ds, rs = w.drone_state(), w.robot_state()
            if trace.observe(t, ds.pos_w, rs.pos_w, w.collisions) and rc.stop_on_success:
                break
            scan_due, frame_due = w.lidar_due(), w.camera_due()
            lockstep = cfg.timing == "lockstep"
            self._publish_state(tick if lockstep else None, scan_due, frame_due)
            if lockstep:
                # no router: the clock holds until it and the agents are back
                hold_while_router_lost(
                    self.bus.router, self.alive, self._wanted, stop, cfg.wait_timeout_s
                )
                self._await(tick, frame_due)
                self._apply(t)
            else:
                self._apply(time.monotonic())
            cmd = self.command.get()
            trace.track(rs.vel_w, rs.pos_w, None if cmd is None else cmd.x_ref, w.robot_clearance)
            if cmd is not None and cmd.stuck and (not lockstep or cmd.tick == tick):
                trace.stuck = True
                logger.warning("robot reports itself stuck at t=%.1f s", t)
                break
            self._note_perception(t)
            if rec is not None:
                self._record(rec, t, ds, rs)
                pm = self.params.get()
                if pm is not None and pm.version != last_params:
                    last_params = pm.version
                    rec.write("/params", t, pm.model_dump(exclude={"schema_version", "t"}))
            w.step_control()
            if not lockstep:
                next_wall += w.dt_control
                delay = next_wall - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
                else:
                    next_wall = time.monotonic()
        summary = trace.summary(
            sc,
            w,
            self.interventions,
            self._links_formed,
            time.perf_counter() - wall0,
            self._active_params(),
        )
        summary.timing = cfg.timing
        summary.missed_answers = dict(self.missed)
        summary.dropped_messages = drop_counts()
        summary.perception = self._perception
        return summary

    def _router_changed(self, connected: bool) -> None:
        """Say what a lost router means for the run: in lockstep the world waits for answers
        that cannot come, so the run is paused until the router is back."""
        if self.cfg.timing != "lockstep":
            return
        if connected:
            logger.warning("lockstep resumes: the router is back")
        else:
            logger.error("lockstep paused: no router, so no agent can answer until it returns")

    def _note_perception(self, t: float) -> None:
        """Keep what perception said, and when the robot first ran on a perceived case."""
        p = self._perception
        for ans in self.perceived.drain():
            p["answers"] += 1
            p["last"] = {
                "case_id": ans.case_id,
                "confident": ans.confident,
                "distance": round(ans.distance, 4),
                "t": round(ans.t, 3),
            }
        pm = self.params.get()
        if pm is not None and pm.source == "perception":
            adopted = p["adopted"]
            if adopted is None or adopted["case_id"] != pm.case_id:
                last = p["last"] or {}
                p["adopted"] = {
                    "case_id": pm.case_id,
                    "t": round(t, 3),
                    "distance": last.get("distance"),
                }

    def _record(self, rec: Any, t: float, ds: Any, rs: Any) -> None:
        sp = self.setpoint.get()
        movers = (
            self.world.mover_positions() if self.world.movers and self.world.lidar_due() else None
        )
        record_tick(
            rec,
            t,
            ds,
            rs,
            None if sp is None else sp.position,
            None if sp is None else sp.velocity,
            self.command.get(),
            movers,
        )

    def close(self) -> None:
        self.world.close()
