"""The drone agent as a process on the bus.

    swarmvlm drone --connect tcp/127.0.0.1:7447 [--timing lockstep|realtime]

It reads the drone's and the robot's poses (from the simulator, or any motion-capture
bridge that publishes ``Pose`` on the drone's and the robot's pose keys), the
tall-obstacle map and mission commands, and publishes the drone's setpoint and its
plan once per control period. In ``lockstep`` it answers each tick of the world's
clock; in ``realtime`` it runs on the wall clock at the control rate.

Failsafes: the drone holds position (its planned target parked where it is, zero
velocity) while the robot agent's liveliness token is gone or the robot's pose is
stale, while the world's poses are stale, after ``mission abort`` until ``start``,
and after an emergency stop until ``mission reset``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.drone.agent import DroneAgent, DroneAgentConfig
from agents.drone.apf import PlanStep
from shared import trace
from shared.bus import Bus
from shared.geometry import Arena, Obstacle2D
from shared.keys import Keys
from shared.messages import (
    DronePlan,
    DroneSetpoint,
    MissionCommand,
    Pose,
    TallMap,
    at_tick,
    drop_counts,
    vec3,
)
from shared.runtime import Timing, is_stale

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DroneNodeConfig:
    agent: DroneAgentConfig = field(default_factory=DroneAgentConfig)
    timing: Timing = "lockstep"
    # inputs older than this are stale [s]; sim time in lockstep, receive age in realtime
    stale_s: float = 0.3
    # how long to wait for the map and the first poses at start-up [s, wall]
    startup_timeout_s: float = 60.0
    # a tick's inputs are waited for at most this long [s, wall]
    input_timeout_s: float = 1.0


def tall_from_map(msg: TallMap) -> tuple[Arena, list[Obstacle2D]]:
    a = msg.arena
    arena = Arena(a.x_min, a.x_max, a.y_min, a.y_max)
    tall = [
        Obstacle2D(o.name, o.kind, o.shape, o.center, o.size, o.height, o.yaw)
        for o in msg.obstacles
        if o.kind == "tall"
    ]
    return arena, tall


def plan_path_fields(
    agent: DroneAgent, path_w: np.ndarray, holding: bool, sent_preview_id: int
) -> tuple[dict[str, Any], int]:
    """A DronePlan's path fields, and the id of the newest preview sent so far: the path by
    reference to the agent's preview while it flies (the preview itself in the first plan
    that uses it), written out while it holds."""
    preview = agent.preview
    if holding or preview is None:
        return {"path": [(float(x), float(y)) for x, y in path_w]}, sent_preview_id
    fields: dict[str, Any] = {
        "path": [],
        "preview_id": agent.preview_id,
        "preview_start": agent.preview_start,
    }
    if agent.preview_id != sent_preview_id:
        fields["preview"] = preview.tolist()
    return fields, agent.preview_id


class DroneNode:
    def __init__(self, bus: Bus, keys: Keys, cfg: DroneNodeConfig) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.alive = bus.alive()
        self.map = bus.latest(keys.tall_map, TallMap)
        # lockstep ticks straight off Zenoh's channel, on the control loop's own thread
        world = bus.world_inputs(direct=cfg.timing == "lockstep")
        self.tick_channel = world.ticks
        self.drone_pose, self.robot_pose, self.clock = (
            world.drone_pose,
            world.robot_pose,
            world.clock,
        )
        self.mission = bus.queue(keys.mission, MissionCommand)
        self.agent: DroneAgent | None = None
        self.estop = False
        self.aborted = False
        self._hold_at: np.ndarray | None = None
        self._sent_preview_id = -1
        self.ticks = 0

    # ---------------------------------------------------------------- start-up
    def _start(self, stop: threading.Event) -> bool:
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            m = self.map.wait(timeout=0.2)
            if self.tick_channel is not None:  # joining a lockstep run under way
                self.tick_channel.poll()
            pose = self.drone_pose.wait(timeout=0.2)
            if m is not None and pose is not None and m.goal is not None:
                arena, tall = tall_from_map(m)
                start = np.array(pose.position[:2])
                self.agent = DroneAgent(self.cfg.agent, arena, tall, np.array(m.goal), start)
                logger.info(
                    "drone agent ready: %d tall obstacles, goal (%.2f, %.2f)", len(tall), *m.goal
                )
                return True
        if not stop.is_set():
            logger.error(
                "no tall-obstacle map and drone pose within %.0f s", self.cfg.startup_timeout_s
            )
        return False

    # ------------------------------------------------------------------- tick
    def _missions(self) -> None:
        for cmd in self.mission.drain():
            if cmd.action == "estop":
                self.estop = True
                logger.warning("EMERGENCY STOP: holding until mission reset")
            elif cmd.action == "reset":
                self.estop = False
                logger.info("emergency stop reset")
            elif cmd.action == "abort":
                self.aborted = True
                logger.info("mission aborted: holding")
            elif cmd.action == "start":
                self.aborted = False
            elif cmd.action == "goto" and cmd.goal is not None and self.agent is not None:
                self.agent.set_goal(np.array(cmd.goal))
                self.aborted = False
                logger.info("new goal (%.2f, %.2f)", *cmd.goal)

    def _hold(self, pose: Pose, reason: str) -> tuple[PlanStep, str]:
        assert self.agent is not None
        if self._hold_at is None:
            self._hold_at = self.agent.stopping_point(
                np.array(pose.position), np.array(pose.velocity)
            )
            logger.warning("drone holds position: %s", reason)
        return self.agent.hold(self._hold_at), reason

    def step(self, t: float, tick: int | None, stale: bool) -> None:
        """One control period on the inputs in hand."""
        assert self.agent is not None
        self._missions()
        pose = self.drone_pose.get()
        if pose is None:
            return
        robot = self.robot_pose.get()
        robot_ok = (
            robot is not None
            and self.alive.is_alive("robot", self.keys.robot_id)
            and not self._is_stale(robot.t, t, self.robot_pose.age())
        )
        trace.mark("control in")  # for shared.trace; a no-op unless tracing
        if self.estop:
            plan, reason = self._hold(pose, "emergency stop")
        elif self.aborted:
            plan, reason = self._hold(pose, "mission aborted")
        elif stale:
            plan, reason = self._hold(pose, "world poses stale")
        elif not robot_ok:
            plan, reason = self._hold(pose, "robot agent gone or its pose stale")
        else:
            if self._hold_at is not None:
                logger.info("drone resumes")
            self._hold_at = None
            assert robot is not None
            plan = self.agent.tick(t, np.array(pose.position), np.array(robot.position[:2]))
            reason = ""
        trace.mark("control out")
        holding = bool(reason)
        # the setpoint first: the world's lockstep barrier waits on it, not on the plan
        self.bus.publish(
            self.keys.drone_setpoint,
            DroneSetpoint(
                t=t,
                tick=tick,
                position=vec3(plan.target_w),
                velocity=vec3(plan.velocity_w),
                yaw=0.0,
            ),
        )
        self.bus.publish(
            self.keys.drone_plan,
            DronePlan(
                t=t,
                tick=tick,
                target=vec3(plan.target_w),
                velocity=vec3(plan.velocity_w),
                robot_position=None if robot is None else (robot.position[0], robot.position[1]),
                at_goal=plan.at_goal,
                leashed=plan.leashed,
                holding=holding,
                reason=reason,
                **self._path_fields(plan, holding),
            ),
        )
        self.ticks += 1

    def _path_fields(self, plan: PlanStep, holding: bool) -> dict[str, Any]:
        assert self.agent is not None
        fields, self._sent_preview_id = plan_path_fields(
            self.agent, plan.path_w, holding, self._sent_preview_id
        )
        return fields

    def _is_stale(self, msg_t: float, now_t: float, age: float | None) -> bool:
        return is_stale(self.cfg.timing, msg_t, now_t, age, self.cfg.stale_s)

    # ------------------------------------------------------------------- loops
    def run(self, stop: threading.Event) -> None:
        if not self._start(stop):
            return
        # the liveliness token says "ready": the world's barrier counts on us from now
        self.bus.token("drone", self.keys.drone_id)
        if self.cfg.timing == "lockstep":
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)
        logger.info(
            "drone agent stops after %d ticks; dropped messages: %s", self.ticks, drop_counts()
        )

    def _run_lockstep(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if self.tick_channel is not None and not self.tick_channel.receive(stop):
                break
            clk = self.clock.get(timeout=0.2)
            if clk is None:
                continue
            later = self.clock.drain()  # answer only the newest tick if we fell behind
            if later:
                clk = later[-1]
            pose = self.drone_pose.wait(at_tick(clk.tick), timeout=self.cfg.input_timeout_s)
            self.robot_pose.wait(at_tick(clk.tick), timeout=self.cfg.input_timeout_s)
            stale = pose is None or clk.t - pose.t > self.cfg.stale_s
            self.step(clk.t, clk.tick, stale)

    def _run_realtime(self, stop: threading.Event) -> None:
        dt = self.cfg.agent.dt
        next_t = time.monotonic()
        while not stop.is_set():
            age = self.drone_pose.age()
            self.step(time.monotonic(), None, age is None or age > self.cfg.stale_s)
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                next_t = time.monotonic()
