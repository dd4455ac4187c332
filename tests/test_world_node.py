"""The world's lockstep barrier over a real bus: who it waits for, and when it stops waiting.

In lockstep the world takes its agents' answers off Zenoh's channels on its own loop
(``Bus.latest(direct=True)``). A tick's barrier ends when every live agent has answered for
that tick; an answer that does not come within ``barrier_timeout_s`` is counted as missed; an
agent whose liveliness token goes away is dropped from the barrier at once, without a miss;
and the run's stop event ends the wait too."""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from shared.bus import Bus, BusConfig
from shared.keys import Keys
from shared.messages import DroneSetpoint, RobotCommand
from sim.nodes.world_node import WorldNode, WorldNodeConfig
from sim.scenarios import load_scenario

pytestmark = pytest.mark.sim

_fleets = itertools.count()
# the barrier's timeout here: long enough that an answer already there is never taken for a
# missing one on a busy machine, short enough to keep the missing-answer case quick [s]
TIMEOUT_S = 3.0


def _setpoint(tick: int) -> DroneSetpoint:
    return DroneSetpoint(
        t=tick / 48, tick=tick, position=(0.0, 0.0, 1.0), velocity=(0, 0, 0), yaw=0.0
    )


def _command(tick: int) -> RobotCommand:
    return RobotCommand(
        t=tick / 48,
        tick=tick,
        v=0.0,
        omega=0.0,
        wheel_left=0.0,
        wheel_right=0.0,
        x_ref=(0.0, 0.0),
        delta=(0.0, 0.0),
        dx=(0.0, 0.0),
    )


@pytest.fixture
def barrier(router: str) -> Iterator[tuple[WorldNode, Bus, Bus, Keys]]:
    """A world node in lockstep and two agents' buses with their liveliness tokens, the
    routes from both agents to the world in place."""
    keys = Keys(fleet=f"worldnode{os.getpid()}_{next(_fleets)}")
    cfg = BusConfig(connect=(router,))
    with (
        Bus(cfg, keys, "world") as world_bus,
        Bus(cfg, keys, "drone") as drone,
        Bus(cfg, keys, "robot") as robot,
    ):
        node = WorldNode(
            world_bus, keys, load_scenario("case4"), WorldNodeConfig(barrier_timeout_s=TIMEOUT_S)
        )
        try:
            drone.token("drone", keys.drone_id)
            robot.token("robot", keys.robot_id)
            assert node.alive.wait_for({"drone/1", "robot/1"}, timeout=120.0)
            for bus, key, answer, latest in (
                (drone, keys.drone_setpoint, _setpoint, node.setpoint),
                (robot, keys.robot_cmd, _command, node.command),
            ):
                assert latest.channel is not None  # lockstep: the loop takes the answers
                deadline = time.monotonic() + 10.0
                while not latest.channel.poll():
                    assert time.monotonic() < deadline, "no route to the world"
                    bus.publish(key, answer(0))
                    time.sleep(0.05)
            time.sleep(0.2)
            node.setpoint.channel.poll()  # type: ignore[union-attr]
            node.command.channel.poll()  # type: ignore[union-attr]
            yield node, drone, robot, keys
        finally:
            node.close()


def _answer_later(bus: Bus, key: str, msg: Any, delay: float) -> None:
    threading.Timer(delay, lambda: bus.publish(key, msg)).start()


def test_the_barrier_ends_when_both_have_answered(barrier: Any) -> None:
    node, drone, robot, keys = barrier
    _answer_later(drone, keys.drone_setpoint, _setpoint(5), 0.05)
    _answer_later(robot, keys.robot_cmd, _command(5), 0.15)
    t0 = time.monotonic()
    node._await(5, frame_due=False)
    assert time.monotonic() - t0 < TIMEOUT_S
    assert node.setpoint.get().tick == 5 and node.command.get().tick == 5
    assert node.missed == {"drone": 0, "robot": 0, "camera": 0, "perception": 0}


def test_a_missing_answer_times_out_and_is_counted(barrier: Any) -> None:
    node, drone, robot, keys = barrier
    drone.publish(keys.drone_setpoint, _setpoint(7))
    robot.publish(keys.robot_cmd, _command(6))  # an answer to an older tick is not one
    t0 = time.monotonic()
    node._await(7, frame_due=False)
    waited = time.monotonic() - t0
    assert waited >= TIMEOUT_S  # it waited the whole timeout, and then gave up
    assert node.missed["robot"] == 1 and node.missed["drone"] == 0
    assert node.command.get().tick == 6  # the last command stands


def test_an_agent_that_goes_away_leaves_the_barrier_without_a_miss(barrier: Any) -> None:
    node, drone, robot, keys = barrier
    drone.publish(keys.drone_setpoint, _setpoint(9))
    threading.Timer(0.1, robot.close).start()  # its token goes with its session
    t0 = time.monotonic()
    node._await(9, frame_due=False)
    assert time.monotonic() - t0 < TIMEOUT_S
    assert node.missed["robot"] == 0


def test_the_stop_event_ends_the_wait(barrier: Any) -> None:
    node, _, _, _ = barrier
    node._stop = threading.Event()
    threading.Timer(0.1, node._stop.set).start()
    t0 = time.monotonic()
    node._await(11, frame_due=False)
    assert time.monotonic() - t0 < TIMEOUT_S
    assert node.missed == {"drone": 0, "robot": 0, "camera": 0, "perception": 0}
