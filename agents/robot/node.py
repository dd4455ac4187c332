"""The robot agent as a process on the bus.

    swarmvlm robot --connect tcp/127.0.0.1:7447 [--timing lockstep|realtime] [--params III]

It reads its own pose, its lidar scans, the drone's measured pose and the drone's
plan, the tall-obstacle map, mission commands and parameter requests, and publishes
its velocity command (with the reference and the active obstacle links, for the
record) once per control period, and the active parameter set whenever it changes
(and once a second).

Failsafes: while the drone agent's liveliness token is gone or its plan is stale, the
robot brakes to a stop and holds, and it resumes when the drone returns; while the
world's poses are stale it commands zero motion; ``mission abort`` holds it until
``start``; an emergency stop stops it at once until ``mission reset``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from agents.drone.agent import preview_path
from agents.drone.node import tall_from_map
from agents.robot.agent import RobotAgent, RobotAgentConfig, RobotCommand, Scan
from agents.robot.params_policy import ParamsPolicy
from shared import trace
from shared.bus import Bus
from shared.keys import Keys
from shared.messages import (
    ActiveParamsMsg,
    DronePlan,
    LidarScan,
    LinkInfo,
    MissionCommand,
    ParamsRequest,
    PerceptionParams,
    TallMap,
    at_tick,
    drop_counts,
    vec2,
)
from shared.messages import RobotCommand as RobotCommandMsg
from shared.params import ActiveParams, ImpedanceParams
from shared.runtime import Timing, is_stale

logger = logging.getLogger(__name__)

# a failing control period is logged at most once in this long [s]
FAULT_LOG_PERIOD_S = 5.0


@dataclass(frozen=True)
class RobotNodeConfig:
    agent: RobotAgentConfig = field(default_factory=RobotAgentConfig)
    timing: Timing = "lockstep"
    # the case in use until perception or an operator says otherwise
    fallback: str = "III"
    # --params: pin a case (source operator)
    pinned: str | None = None
    # inputs older than this are stale [s]; sim time in lockstep, receive age in realtime
    stale_s: float = 0.3
    # the drone's plan is late after this [s] and the robot starts a failsafe stop: a frozen
    # drone board keeps its token, so only the plan's age tells, and the robot must be still
    # within 0.5 s of the freeze (None: half the stale limit)
    brake_after_s: float | None = None
    # deceleration of a failsafe stop [m/s^2] (above the tracker's comfort limit)
    failsafe_decel: float = 3.0
    startup_timeout_s: float = 60.0
    input_timeout_s: float = 1.0
    # the active set is re-published this often even when unchanged [s]
    params_period_s: float = 1.0


def scan_from_msg(msg: LidarScan) -> Scan:
    return Scan(
        msg.t,
        np.array(msg.origin),
        msg.yaw,
        np.array(msg.angles),
        np.array(msg.ranges),
        msg.max_range,
    )


class Previews:
    """The drone's recent path previews by id, to turn a plan's path by reference
    (``DronePlan.preview_id``) back into points. Plans must be taken in the order sent."""

    def __init__(self, keep: int = 4) -> None:
        self.keep = keep
        self._by_id: dict[int, np.ndarray] = {}

    def take(self, plan: DronePlan) -> None:
        if plan.preview is not None and plan.preview_id is not None:
            self._by_id[plan.preview_id] = np.array(plan.preview, dtype=float).reshape(-1, 2)
            while len(self._by_id) > self.keep:
                del self._by_id[min(self._by_id)]

    def route(self, plan: DronePlan | None) -> np.ndarray | None:
        """The drone's path of ``plan`` (K, 2), None if it has none or its preview never came."""
        if plan is None:
            return None
        if plan.preview_id is None:
            return np.array(plan.path) if plan.path else None
        preview = self._by_id.get(plan.preview_id)
        if preview is None:
            return None
        return preview_path(np.array(plan.target), preview, plan.preview_start)


class RobotNode:
    def __init__(self, bus: Bus, keys: Keys, cfg: RobotNodeConfig) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.alive = bus.alive()
        self.map = bus.latest(keys.tall_map, TallMap)
        # lockstep ticks straight off Zenoh's channel, on the control loop's own thread
        world = bus.world_inputs(scan=True, direct=cfg.timing == "lockstep")
        self.tick_channel = world.ticks
        assert world.scan is not None
        self.pose, self.drone_pose, self.scan, self.clock = (
            world.robot_pose,
            world.drone_pose,
            world.scan,
            world.clock,
        )
        self.plans = bus.queue(keys.drone_plan, DronePlan)
        self.mission = bus.queue(keys.mission, MissionCommand)
        self.requests = bus.queue(keys.params_operator, ParamsRequest)
        self.perceived = bus.queue(keys.params_perception, PerceptionParams)
        self.policy = ParamsPolicy(cfg.fallback, cfg.pinned)
        # perception answers refused by the parameter envelope (the set in use is kept)
        self.refused_params = 0
        # control periods that raised, answered with a stop (see ``step``)
        self.faults = 0
        self._last_fault_log = -float("inf")
        self.agent: RobotAgent | None = None
        self.estop = False
        self.aborted = False
        self._plans: dict[int, DronePlan] = {}
        self._latest_plan: DronePlan | None = None
        self.previews = Previews()
        self._published_params: tuple[int, float] = (-1, -1e9)
        self._braking_reason = ""
        self.ticks = 0
        self.misses: dict[str, int] = {}
        self._latest_plan_rx: float | None = None

    def _start(self, stop: threading.Event) -> bool:
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            m = self.map.wait(timeout=0.2)
            if m is not None and m.goal is not None:
                arena, tall = tall_from_map(m)
                self.agent = RobotAgent(
                    self.cfg.agent, self.policy.active, np.array(m.goal), arena, tall
                )
                logger.info(
                    "robot agent ready: params %s (%s)",
                    self.policy.active.case_id,
                    self.policy.active.source,
                )
                return True
        if not stop.is_set():
            logger.error("no tall-obstacle map within %.0f s", self.cfg.startup_timeout_s)
        return False

    # -------------------------------------------------------------- commands in
    def _inputs(self, t: float) -> None:
        assert self.agent is not None
        for cmd in self.mission.drain():
            if cmd.action == "estop":
                self.estop = True
                logger.warning("EMERGENCY STOP: stopped until mission reset")
            elif cmd.action == "reset":
                self.estop = False
            elif cmd.action == "abort":
                self.aborted = True
            elif cmd.action == "start":
                self.aborted = False
            elif cmd.action == "goto" and cmd.goal is not None:
                self.agent.set_goal(np.array(cmd.goal))
                self.aborted = False
        for req in self.requests.drain():
            try:
                if req.action == "set" and req.case_id is not None:
                    self.policy.operator_set(req.case_id)
                elif req.action == "clear":
                    self.policy.operator_clear()
            except ValueError as exc:
                logger.warning("params request refused: %s", exc)
        for ans in self.perceived.drain():
            # the message was checked against the parameter envelope on receipt; a set that
            # still fails it is refused here, counted, and the robot keeps the set it has
            try:
                params = ImpedanceParams(ans.m, ans.k, ans.d, ans.f_coeff)
                self.policy.perception(ans.case_id, ans.confident, params)
            except ValueError as exc:
                self.refused_params += 1
                logger.warning("perception answer refused: %s", exc)
        active = self.policy.active
        if active is not self.agent.active and active != self.agent.active:
            self.agent.set_params(active)

    def _params_due(self, t: float) -> None:
        """Publish the active set when it changed, and once every ``params_period_s``."""
        active = self.policy.active
        last_version, last_t = self._published_params
        if active.version != last_version or t - last_t >= self.cfg.params_period_s:
            self._publish_params(active, t)

    def _publish_params(self, a: ActiveParams, t: float) -> None:
        p = a.params
        self.bus.publish(
            self.keys.params_active,
            ActiveParamsMsg(
                t=t,
                case_id=a.case_id,
                m=p.m,
                k=p.k,
                d=p.d,
                f_coeff=p.f_coeff,
                source=a.source,
                version=a.version,
            ),
        )
        self._published_params = (a.version, t)

    def _take_plan(self, plan: DronePlan) -> None:
        self._latest_plan = plan
        self._latest_plan_rx = time.monotonic()
        if plan.tick is not None:
            self._plans[plan.tick] = plan
        self.previews.take(plan)

    def _take_plans(self) -> None:
        for plan in self.plans.drain():
            self._take_plan(plan)
        while len(self._plans) > 8:  # keep the newest eight ticks' plans
            del self._plans[min(self._plans)]

    # -------------------------------------------------------------------- tick
    def step(self, t: float, tick: int | None, scan_due: bool, world_stale: bool) -> None:
        """One control period. Whatever an input makes a control law do, the loop lives: a
        period that raises is counted, logged (at most once every few seconds) and answered
        with an immediate stop, and the next period starts afresh."""
        try:
            self._step(t, tick, scan_due, world_stale)
        except Exception:
            self.faults += 1
            now = time.monotonic()
            if now - self._last_fault_log >= FAULT_LOG_PERIOD_S:
                self._last_fault_log = now
                logger.exception(
                    "robot: a control period failed (%d so far); stopping for this period",
                    self.faults,
                )
            self._fault_stop(t, tick)

    def _fault_stop(self, t: float, tick: int | None) -> None:
        """Stop at once for this period and still answer it (the world's barrier waits); the
        control laws start afresh from the map and the goal, so no state that a bad input
        left behind carries into the next period."""
        pose = self.pose.get()
        if self.agent is None or pose is None:
            return
        try:
            m = self.map.get()
            if m is not None:
                arena, tall = tall_from_map(m)
                self.agent = RobotAgent(
                    self.cfg.agent, self.policy.active, self.agent.goal, arena, tall
                )
            here = np.array(pose.position[:2], dtype=float)
            zero = np.zeros(2)
            cmd = RobotCommand(0.0, 0.0, 0.0, 0.0, here, zero, zero, (), False, False, math.inf)
            self._publish_cmd(cmd, t, tick, "zero: control fault")
        except Exception:
            logger.debug("robot: the fault stop failed too", exc_info=True)

    def _step(self, t: float, tick: int | None, scan_due: bool, world_stale: bool) -> None:
        assert self.agent is not None
        self._inputs(t)
        pose = self.pose.get()
        if pose is None:
            self._params_due(t)
            return
        pos = np.array(pose.position[:2])
        self._take_plans()
        if tick is not None:
            # the drone's plan of the tick before; at tick 0 there is none, whatever may have
            # come in already (the drone's plan of tick 0 wins that race only sometimes, and a
            # lockstep run must not depend on it)
            plan = self._plans.get(tick - 1)
            if plan is None and tick > 0:
                plan = self._wait_plan(tick - 1)
                if plan is None:
                    self._miss("drone plan", tick)
                    plan = self._latest_plan
        else:
            plan = self._latest_plan
        drone = self.drone_pose.get()
        drone_alive = self.alive.is_alive("drone", self.keys.drone_id)
        late_s = self.cfg.stale_s / 2 if self.cfg.brake_after_s is None else self.cfg.brake_after_s
        plan_stale = plan is None or is_stale(
            self.cfg.timing,
            plan.t,
            t,
            None if tick is not None else self.plans_age(),
            late_s,
        )
        trace.mark("control in")  # for shared.trace; a no-op unless tracing
        if self.estop:
            cmd, mode = self.agent.brake(t, pos, stop_now=True), "estop"
        elif world_stale or drone is None:
            cmd, mode = self.agent.brake(t, pos, stop_now=True), "zero: world poses stale"
        elif self.aborted:
            cmd, mode = self.agent.brake(t, pos), "hold: mission aborted"
        elif not drone_alive or (plan_stale and tick != 0):
            cmd = self.agent.brake(t, pos, decel=self.cfg.failsafe_decel)
            mode = "brake: drone agent gone or plan stale"
        else:
            scan = None
            if scan_due:
                s = (
                    self.scan.wait(at_tick(tick), timeout=self.cfg.input_timeout_s)
                    if tick is not None
                    else self.scan.get()
                )
                scan = scan_from_msg(s) if s is not None else None
            elif tick is None:
                s = self.scan.get()
                if s is not None and s.t != getattr(self, "_last_scan_t", None):
                    self._last_scan_t = s.t
                    scan = scan_from_msg(s)
            cmd = self.agent.tick(
                t,
                pos,
                pose.yaw,
                np.array(pose.velocity[:2]),
                np.array(drone.position[:2]),
                np.array(drone.velocity[:2]),
                scan,
                self.previews.route(plan) if scan is not None else None,
            )
            mode = "track"
        trace.mark("control out")
        if mode != self._braking_reason:
            if mode != "track":
                logger.warning("robot: %s", mode)
            elif self._braking_reason:
                logger.info("robot resumes tracking")
            self._braking_reason = mode
        self._publish_cmd(cmd, t, tick, mode)
        # bookkeeping after the command, which the world's barrier waits for
        self._params_due(t)
        self.ticks += 1

    def _miss(self, what: str, tick: int | None) -> None:
        self.misses[what] = self.misses.get(what, 0) + 1
        if self.misses[what] in (1, 10, 100):
            logger.warning("robot: no %s for tick %s (%d so far)", what, tick, self.misses[what])

    def plans_age(self) -> float | None:
        """Seconds since the newest plan arrived (monotonic), None before the first."""
        return None if self._latest_plan_rx is None else time.monotonic() - self._latest_plan_rx

    def _wait_plan(self, tick: int) -> DronePlan | None:
        deadline = time.monotonic() + self.cfg.input_timeout_s
        while time.monotonic() < deadline:
            p = self.plans.get(timeout=0.05)
            if p is not None:
                self._take_plan(p)
                if p.tick == tick:
                    return p
            if not self.alive.is_alive("drone", self.keys.drone_id):
                return None
        return None

    def _is_stale(self, msg_t: float, now_t: float, age: float | None) -> bool:
        return is_stale(self.cfg.timing, msg_t, now_t, age, self.cfg.stale_s)

    def _publish_cmd(self, cmd: RobotCommand, t: float, tick: int | None, mode: str) -> None:
        self.bus.publish(
            self.keys.robot_cmd,
            RobotCommandMsg(
                t=t,
                tick=tick,
                v=float(cmd.v),
                omega=float(cmd.omega),
                wheel_left=float(cmd.wheel_left),
                wheel_right=float(cmd.wheel_right),
                x_ref=vec2(cmd.x_ref),
                delta=vec2(cmd.delta),
                dx=vec2(cmd.dx),
                links=[
                    LinkInfo(
                        obstacle_id=lk.obstacle_id,
                        center=vec2(lk.center),
                        radius=float(lk.radius),
                        r_imp=float(lk.r_imp),
                        deflection=vec2(lk.deflection),
                    )
                    for lk in cmd.links
                ],
                intervened=bool(cmd.intervened),
                stuck=bool(cmd.stuck),
                clearance=None if not np.isfinite(cmd.clearance) else float(cmd.clearance),
                mode=mode,
            ),
        )

    # ------------------------------------------------------------------- loops
    def run(self, stop: threading.Event) -> None:
        if not self._start(stop):
            return
        # the liveliness token says "ready": the world's barrier counts on us from now
        self.bus.token("robot", self.keys.robot_id)
        if self.cfg.timing == "lockstep":
            while not stop.is_set():
                if self.tick_channel is not None and not self.tick_channel.receive(stop):
                    break
                clk = self.clock.get(timeout=0.2)
                if clk is None:
                    continue
                later = self.clock.drain()
                if later:
                    self._miss("tick (fell behind)", clk.tick)
                    clk = later[-1]
                pose = self.pose.wait(at_tick(clk.tick), timeout=self.cfg.input_timeout_s)
                self.drone_pose.wait(at_tick(clk.tick), timeout=self.cfg.input_timeout_s)
                stale = pose is None or clk.t - pose.t > self.cfg.stale_s
                self.step(clk.t, clk.tick, clk.scan, stale)
        else:
            dt = self.cfg.agent.dt
            next_t = time.monotonic()
            while not stop.is_set():
                age = self.pose.age()
                self.step(time.monotonic(), None, False, age is None or age > self.cfg.stale_s)
                next_t += dt
                delay = next_t - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
                else:
                    next_t = time.monotonic()
        logger.info(
            "robot agent stops after %d ticks; dropped messages: %s", self.ticks, drop_counts()
        )
