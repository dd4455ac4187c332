"""The robot agent's node over a real bus: which drone plan a lockstep tick uses.

A lockstep tick N runs on the drone's plan of tick N-1, never on whatever plan happens to
have arrived: at tick 0 there is none, even when the drone's plan of tick 0 came in first
(it does only sometimes, and a lockstep run must come out the same every time)."""

from __future__ import annotations

import itertools
import os
import time
from typing import Any

import numpy as np
import pytest

from agents.robot.agent import RobotAgent
from agents.robot.node import RobotNode, RobotNodeConfig
from shared.bus import Bus, BusConfig
from shared.keys import Keys
from shared.messages import DronePlan, LidarScan, Pose
from sim.scenarios import load_scenario

_fleets = itertools.count()


def _pose(tick: int, x: float) -> Pose:
    return Pose(t=tick / 48, tick=tick, position=(x, 0.0, 0.0), velocity=(0, 0, 0), yaw=0.0)


def _plan(tick: int) -> DronePlan:
    return DronePlan(
        t=tick / 48,
        tick=tick,
        target=(0.5, 0.0, 1.0),
        velocity=(0.3, 0.0, 0.0),
        robot_position=(0.0, 0.0),
        path=[(0.5, 0.0), (1.0, 0.0), (1.5, 0.0)],
        at_goal=False,
        leashed=False,
    )


def _scan(tick: int) -> LidarScan:
    angles = np.linspace(-np.pi, np.pi, 36, endpoint=False)
    return LidarScan(
        t=tick / 48,
        tick=tick,
        origin=(0.0, 0.0),
        yaw=0.0,
        angles=angles.tolist(),
        ranges=[8.0] * len(angles),
        max_range=8.0,
    )


@pytest.fixture
def node(router: str) -> Any:
    keys = Keys(fleet=f"robotnode{os.getpid()}_{next(_fleets)}")
    with (
        Bus(BusConfig(connect=(router,)), keys, "robot") as bus,
        Bus(BusConfig(connect=(router,)), keys, "drone") as drone,
    ):
        n = RobotNode(bus, keys, RobotNodeConfig(timing="lockstep"))
        sc = load_scenario("case1")
        n.agent = RobotAgent(
            n.cfg.agent, n.policy.active, np.array([sc.goal.x, sc.goal.y]), sc.arena_geom, sc.tall()
        )
        drone.token("drone", keys.drone_id)
        deadline = time.monotonic() + 2.0
        while not n.alive.is_alive("drone", keys.drone_id):
            assert time.monotonic() < deadline, "the drone's token never arrived"
            time.sleep(0.02)
        routes: list[Any] = []
        tick = n.agent.tick

        def spy(*a: Any, **k: Any) -> Any:
            routes.append(a[7])  # (t, pos, yaw, vel, drone_pos, drone_vel, scan, route)
            return tick(*a, **k)

        n.agent.tick = spy  # type: ignore[method-assign]
        yield n, routes


def _step(n: RobotNode, tick: int) -> None:
    n.pose._put(_pose(tick, 0.0))
    n.drone_pose._put(_pose(tick, 0.5))
    n.scan._put(_scan(tick))
    n.step(tick / 48, tick, scan_due=True, world_stale=False)


def test_tick_zero_runs_without_a_plan_even_if_one_came_in(node: Any) -> None:
    n, routes = node
    n._take_plan(_plan(0))  # the drone's answer to tick 0 beat the robot to it
    _step(n, 0)
    assert routes == [None]
    assert n.misses == {}


def test_a_later_tick_runs_on_the_plan_of_the_tick_before(node: Any) -> None:
    n, routes = node
    n._take_plan(_plan(0))
    _step(n, 1)
    assert routes[0] is not None
    assert np.allclose(routes[0][-1], (1.5, 0.0))
    assert n.misses == {}


def test_a_control_period_that_raises_is_answered_with_a_stop(node: Any) -> None:
    """Whatever makes a control law raise, the loop lives: the period is counted and answered
    with an immediate stop for the world's barrier."""
    from shared.messages import RobotCommand as RobotCommandMsg

    n, _ = node
    with Bus(BusConfig(connect=n.bus.cfg.connect), n.keys, "test") as watch:
        answers = watch.queue(n.keys.robot_cmd, RobotCommandMsg)
        time.sleep(0.5)  # let the subscription reach the router

        def broken(*a: Any, **k: Any) -> Any:
            raise FloatingPointError("a control law gave up")

        n.agent.tick = broken  # type: ignore[method-assign, union-attr]
        n._take_plan(_plan(0))
        for tick in (1, 2):
            _step(n, tick)
        got: list[Any] = []
        deadline = time.monotonic() + 30.0
        while len(got) < 2 and time.monotonic() < deadline:
            got += answers.drain()
            time.sleep(0.05)
    assert n.faults == 2
    assert [m.tick for m in got] == [1, 2]
    assert all(m.v == 0.0 and m.omega == 0.0 and m.mode == "zero: control fault" for m in got)
