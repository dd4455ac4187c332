"""shared.trace: off by default; with SWARMVLM_TRACE_DIR set, a real process marks its bus
events (and an agent its control law) and writes them at exit, in one time base with its
neighbours."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import shared.bus.lockstep
import shared.bus.session
from agents.drone.agent import DroneAgent
from agents.drone.node import DroneNode, DroneNodeConfig
from agents.robot.agent import RobotAgent
from agents.robot.node import RobotNode, RobotNodeConfig
from shared import trace
from shared.bus import Bus, BusConfig
from shared.keys import Keys
from shared.messages import Pose
from sim.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import sys, threading, time
    from shared.bus import Bus, BusConfig
    from shared.keys import Keys
    from shared.messages import Pose
    keys = Keys(fleet="trace")
    with Bus(BusConfig(connect=(sys.argv[1],)), keys, "tracer") as bus:
        got = bus.latest(keys.robot_pose, Pose)
        deadline = time.monotonic() + 5
        while got.get() is None and time.monotonic() < deadline:
            bus.publish(keys.robot_pose, Pose(t=0, tick=0, position=(0, 0, 0),
                                              velocity=(0, 0, 0), yaw=0))
            got.wait(timeout=0.05)
        assert got.get() is not None
""")


def test_tracing_is_off_unless_asked_for() -> None:
    if trace.ENV not in os.environ:
        assert not trace.enabled()
        trace.mark("nothing")
        assert trace.events() == []


def test_a_traced_process_writes_its_bus_events(router: str, tmp_path: Path) -> None:
    env = {**os.environ, trace.ENV: str(tmp_path / "trace"), "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-c", CHILD, router], env=env, check=True, timeout=60)
    files = trace.read_dir(tmp_path / "trace")
    assert list(files) == ["tracer"]
    events = [e for _, e in files["tracer"]]
    for name in ("put pose", "sent pose", "rx pose", "stored pose"):
        assert name in events
    # each put is followed by its own sent; the receiving thread's marks may fall between
    puts = [e for e in events if e in ("put pose", "sent pose")]
    assert puts == ["put pose", "sent pose"] * (len(puts) // 2)
    assert events.index("rx pose") < events.index("stored pose")
    assert not list((tmp_path / "trace").glob("*.tmp"))


@pytest.fixture
def tracing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Tracing on in this process for one test, as SWARMVLM_TRACE_DIR at start-up turns it on
    (the bus reads it at import); nothing is written at exit once the test has ended."""
    monkeypatch.setattr(trace, "_DIR", str(tmp_path))
    monkeypatch.setattr(trace, "_EVENTS", [])
    monkeypatch.setattr(shared.bus.session, "_TRACE", True)
    monkeypatch.setattr(shared.bus.lockstep, "_TRACE", True)


def _marks(names: tuple[str, ...]) -> list[str]:
    return [e for _, e in trace.events() if e in names]


def _pose(x: float) -> Pose:
    return Pose(t=0.0, tick=0, position=(x, 0.0, 1.0), velocity=(0, 0, 0), yaw=0.0)


def test_each_agent_marks_its_control_law_between_the_tick_and_its_answer(
    router: str, tracing: None
) -> None:
    """A trace splits an agent's control period at these marks: the control law runs between
    ``control in`` and ``control out``, and the answer is put after it."""
    sc = load_scenario("case1")
    goal = np.array([sc.goal.x, sc.goal.y])
    keys = Keys(fleet=f"tracemarks{os.getpid()}")
    with Bus(BusConfig(connect=(router,)), keys, "agents") as bus:
        drone = DroneNode(bus, keys, DroneNodeConfig())
        drone.agent = DroneAgent(drone.cfg.agent, sc.arena_geom, sc.tall(), goal, np.zeros(2))
        drone.drone_pose._put(_pose(0.0))
        drone.robot_pose._put(_pose(0.0))
        drone.step(0.0, 0, stale=False)
        assert _marks(("control in", "control out", "put setpoint")) == [
            "control in",
            "control out",
            "put setpoint",
        ]
        trace._EVENTS.clear()
        robot = RobotNode(bus, keys, RobotNodeConfig())
        robot.agent = RobotAgent(
            robot.cfg.agent, robot.policy.active, goal, sc.arena_geom, sc.tall()
        )
        robot.pose._put(_pose(0.0))
        robot.drone_pose._put(_pose(0.5))
        robot.step(0.0, 0, scan_due=False, world_stale=False)
        assert _marks(("control in", "control out", "put cmd")) == [
            "control in",
            "control out",
            "put cmd",
        ]


def test_discarded_marks_are_never_written(tracing: None, tmp_path: Path) -> None:
    """A process that read its own marks can drop them, so that exit writes no file."""
    trace.mark("put pose")
    assert trace.enabled() and trace.events()
    trace.discard()
    trace.mark("put pose")
    assert not trace.enabled()
    assert trace.events() == []
    trace._write()
    assert list(tmp_path.iterdir()) == []
