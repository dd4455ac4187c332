"""The distributed stack: real processes talking only over a real Zenoh router on
loopback. Runs are shared between assertions (module fixtures) to keep the suite short.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from helpers import Watcher, flooding, speed

from shared.messages import (
    ActiveParamsMsg,
    MissionCommand,
    ParamsRequest,
)
from sim.nodes.launcher import Stack, StackSpec, run_stack
from sim.runner import run_scenario
from sim.scenarios import load_scenario

pytestmark = [pytest.mark.stack, pytest.mark.timeout(300)]

REPLICAS = ("case1", "case2", "case3", "case4")


@pytest.fixture(scope="module")
def lockstep_runs(replica_runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each replica through the whole stack in lockstep, with the oracle parameters."""
    out = {}
    for name in REPLICAS:
        family = load_scenario(name).family
        summary = run_stack(StackSpec(scenario=name, params=family, timeout_s=240))
        assert summary is not None, name
        out[name] = summary
    return out


@pytest.mark.parametrize("name", REPLICAS)
def test_replicas_succeed_through_the_stack_like_the_in_process_runner(
    name: str, lockstep_runs: dict[str, dict[str, Any]]
) -> None:
    up = lockstep_runs[name]
    sim = run_scenario(load_scenario(name), load_scenario(name).family)
    assert up["success"] and up["collisions"] == 0, up
    assert (up["success"], up["clean_success"]) == (sim["success"], sim["clean_success"])
    for key in ("drone_path_m", "robot_path_m"):
        assert abs(up[key] - sim[key]) <= 0.01 * sim[key], (key, up[key], sim[key])
    assert up["timing"] == "lockstep"
    assert up["missed_answers"] == {"drone": 0, "robot": 0, "camera": 0, "perception": 0}
    assert up["params"]["case_id"] == load_scenario(name).family
    assert up["params"]["source"] == "operator"


@pytest.fixture()
def stack(tmp_path: Path) -> Any:
    spec = StackSpec(scenario="case1", params="I", timeout_s=240)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        try:
            yield s, w
        finally:
            w.close()


def test_killing_the_drone_agent_brakes_the_robot_and_a_restart_completes_the_run(
    stack: Any,
) -> None:
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(4.0)
    s.kill("drone")  # a crashed board: no clean shutdown, its token goes with the lease
    t_kill = w.sim_time()
    w.wait_sim_time(t_kill + 1.5)
    w.collect()
    after = [p for p in w.robot_log if p.t >= t_kill + 0.5 and p.t <= t_kill + 1.5]
    assert after, "no robot poses after the kill"
    assert max(speed(p) for p in after) < 0.05
    s.start("drone")  # the board comes back
    msg = w.outcome.wait(timeout=180.0)
    assert msg is not None
    summary = msg.summary
    assert summary["success"] and summary["collisions"] == 0, summary


def test_emergency_stop_halts_both_and_reset_resumes(stack: Any) -> None:
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(4.0)
    w.bus.publish(w.keys.mission, MissionCommand(action="estop"))
    time.sleep(0.5)  # wall time: the world may run on meanwhile; we measure in sim time
    w.collect()
    t_stop = next(p.t for p in w.robot_log if p.t >= 4.0)
    w.wait_sim_time(t_stop + 2.0)
    w.collect()
    robot_after = [p for p in w.robot_log if t_stop + 0.5 <= p.t <= t_stop + 2.0]
    drone_after = [p for p in w.drone_log if t_stop + 0.5 <= p.t <= t_stop + 2.0]
    assert robot_after and drone_after
    assert max(speed(p) for p in robot_after) < 0.05
    assert max(speed(p) for p in drone_after) < 0.1  # a hovering quadrotor never rests
    w.bus.publish(w.keys.mission, MissionCommand(action="reset"))
    w.wait_sim_time(t_stop + 4.0)
    # abort holds both as well, until start
    w.bus.publish(w.keys.mission, MissionCommand(action="abort"))
    time.sleep(0.5)
    w.collect()
    t_abort = max(p.t for p in w.robot_log)
    w.wait_sim_time(t_abort + 2.0)
    w.collect()
    held = [p for p in w.robot_log if t_abort + 1.0 <= p.t <= t_abort + 2.0]
    assert held and max(speed(p) for p in held) < 0.05
    w.bus.publish(w.keys.mission, MissionCommand(action="start"))
    msg = w.outcome.wait(timeout=180.0)
    assert msg is not None and msg.summary["success"], None if msg is None else msg.summary


def test_garbage_on_every_key_crashes_nothing_and_is_counted(stack: Any) -> None:
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    keys = w.keys
    targets = keys.data_keys()
    bad = [
        b"\xff\xfe\x00garbage",
        b'{"schema_version": 1, "nonsense": true}',
        b'{"schema_version": 99}',
        b"[]",
    ]
    for key in targets:
        for payload in bad:
            w.bus.session.put(key, payload)
    # the operator's parameter commands still work after all that
    active = w.bus.latest(keys.params_active, ActiveParamsMsg)
    w.bus.publish(keys.params_operator, ParamsRequest(action="set", case_id="V"))
    got = active.wait(lambda m: m.case_id == "V", timeout=60.0)
    assert got is not None and got.source == "operator"
    w.bus.publish(keys.params_operator, ParamsRequest(action="clear"))
    back = active.wait(lambda m: m.case_id == "III", timeout=60.0)
    assert back is not None and back.source == "default" and back.version > got.version
    msg = w.outcome.wait(timeout=180.0)
    assert msg is not None
    summary = msg.summary
    assert summary["success"], summary
    assert sum(summary["dropped_messages"].values()) > 0
    for role in ("world", "drone", "robot"):
        assert s.procs[role].poll() in (None, 0), role


# perception answers outside the parameter envelope (shared.params.PARAM_BOUNDS), each
# confident so that the robot's policy would adopt it on its second coming
OUT_OF_RANGE: list[dict[str, float]] = [
    {"m": 0.0},
    {"k": -1.0},
    {"f_coeff": 5.0},
    {"m": 1e-9, "k": 1e9, "d": 1e-9},
    {"d": 1e6},
]


def _answer(t: float, **bad: float) -> bytes:
    fields = {"m": 1.0, "k": 5.0, "d": 2.5, "f_coeff": 0.68, **bad}
    return json.dumps(
        {"schema_version": 1, "t": t, "case_id": "I", "confident": True, "distance": 0.1, **fields}
    ).encode()


def test_a_stream_of_out_of_range_parameters_leaves_the_robot_driving(stack: Any) -> None:
    """Out-of-range parameter sets on the bus, again and again while the robot drives: each is
    dropped where it enters the robot's process, the robot keeps its fallback set (III) and
    its loop, and the run reaches the goal."""
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    keys = w.keys
    active = w.bus.latest(keys.params_active, ActiveParamsMsg)
    # unpin the robot (the stack pins row I): perception's answers decide from here
    w.bus.publish(keys.params_operator, ParamsRequest(action="clear"))
    back = active.wait(lambda m: m.case_id == "III" and m.source == "default", timeout=30.0)
    assert back is not None
    sent = 0

    def flood() -> None:
        nonlocal sent
        for bad in OUT_OF_RANGE:
            w.bus.session.put(keys.params_perception, _answer(w.sim_time(), **bad))
            sent += 1

    with flooding(flood, 0.02, 800):
        t0 = w.sim_time()
        w.wait_sim_time(t0 + 4.0, timeout=240.0)
        w.collect()
        moving = [p for p in w.robot_log if p.t >= t0 + 1.0]
        assert moving and max(speed(p) for p in moving) > 0.1, "the robot stopped driving"
        seen = active.get()
        assert seen is not None and seen.case_id == "III" and seen.source == "default", seen
        assert seen.version == back.version, "an out-of-range set was adopted"
    assert sent > 0
    # the channel itself works: an answer inside the envelope, twice, is adopted
    for _ in range(2):
        w.bus.session.put(keys.params_perception, _answer(w.sim_time(), f_coeff=0.15))
        time.sleep(0.2)
    adopted = active.wait(lambda m: m.source == "perception", timeout=30.0)
    assert adopted is not None and adopted.case_id == "I" and adopted.f_coeff == 0.15
    msg = w.outcome.wait(timeout=240.0)
    assert msg is not None
    summary = msg.summary
    assert summary.success, summary
    assert summary.dropped_messages and summary.dropped_messages.get(keys.params_perception, 0)
    for role in ("world", "drone", "robot"):
        assert s.procs[role].poll() in (None, 0), role


def test_sigterm_stops_every_process_by_itself(stack: Any) -> None:
    """SIGTERM ends each process of a running stack on its own, cleanly (no SIGKILL): the
    bound is generous, since a busy machine may take its time."""
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    for role in ("drone", "robot", "world", "router"):
        proc = s.procs[role]
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(120.0)
        assert code in (0, -signal.SIGTERM, 128 + signal.SIGTERM), (role, code)
        del s.procs[role]


def test_stale_world_poses_make_both_agents_command_zero_motion() -> None:
    """Realtime: freeze the world's process (SIGSTOP) for 1.5 s. Its poses go stale, so
    the robot commands zero and the drone holds; on SIGCONT the run goes on to the goal."""
    from shared.messages import DronePlan
    from shared.messages import RobotCommand as RobotCommandMsg

    spec = StackSpec(scenario="case1", params="I", timing="realtime", timeout_s=240)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        try:
            cmds = w.bus.queue(w.keys.robot_cmd, RobotCommandMsg, maxsize=100000)
            plans = w.bus.queue(w.keys.drone_plan, DronePlan, maxsize=100000)
            for role in ("world", "drone", "robot"):
                s.start(role)
            w.wait_sim_time(3.0, timeout=60.0)
            world = s.procs["world"]
            world.send_signal(signal.SIGSTOP)
            time.sleep(0.8)  # the stale limit is 0.3 s: from here on all must be still
            cmds.drain()
            plans.drain()
            time.sleep(0.7)
            frozen_cmds, frozen_plans = cmds.drain(), plans.drain()
            world.send_signal(signal.SIGCONT)
            msg = w.outcome.wait(timeout=120.0)
        finally:
            w.close()
    assert frozen_cmds and frozen_plans
    assert all(c.v == 0.0 and c.omega == 0.0 for c in frozen_cmds)
    assert all(c.mode.startswith("zero") for c in frozen_cmds)
    assert all(p.holding and "stale" in p.reason for p in frozen_plans)
    assert all(p.velocity == (0.0, 0.0, 0.0) for p in frozen_plans)
    assert msg is not None and msg.summary["success"], None if msg is None else msg.summary


def test_perception_failing_mid_run_stops_nothing() -> None:
    """The perception service dies after the robot adopted its case: the bridge's requests fail
    (it retries with backoff), nothing else changes, and the run completes on the last good
    parameters."""
    spec = StackSpec(scenario="case2", camera_hz=1, perception=True, timeout_s=240)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        active = w.bus.latest(w.keys.params_active, ActiveParamsMsg)
        try:
            s.start("perception")
            for role in ("world", "drone", "robot", "camera", "bridge"):
                s.start(role)
            got = active.wait(lambda m: m.source == "perception", timeout=180.0)
            assert got is not None and got.case_id == "II", got
            s.kill("perception")  # the server goes away without a word
            t_kill = w.sim_time()
            msg = w.outcome.wait(timeout=180.0)
            assert msg is not None, "no outcome after the service died"
            summary = msg.summary
            assert summary["success"] and summary["collisions"] == 0, summary
            assert summary["sim_time_s"] > t_kill + 2.0  # the run went on well past the kill
            assert summary["params"]["case_id"] == "II"
            assert summary["params"]["source"] == "perception"
            assert summary["missed_answers"]["perception"] == 0  # the bridge kept answering
        finally:
            w.close()


def _wait_for_line(path: Path, text: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not (path.exists() and text in path.read_text(errors="replace")):
        assert time.monotonic() < deadline, f"{path.name} never said {text!r}"
        time.sleep(0.1)


# how long the router stays away [s, wall]: long enough for a world that ticked on without
# its agents to run out the scenario's clock
PAUSE_S = 8.0


def test_losing_the_router_is_said_once_and_so_is_its_return(tmp_path: Path) -> None:
    """Kill the router mid-run: every process says it lost the router (the lockstep world
    that it is paused), once; start the router again on the same endpoint: each says it is
    back, once, and the run goes on to the goal: the world waited for them."""
    spec = StackSpec(scenario="case1", params="I", timeout_s=240, log_dir=tmp_path)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        try:
            for role in ("world", "drone", "robot"):
                s.start(role)
            w.wait_sim_time(1.0)
            s.kill("router")
            for role in ("world", "drone", "robot"):
                _wait_for_line(tmp_path / f"{role}.log", "lost the Zenoh router")
            _wait_for_line(tmp_path / "world.log", "lockstep paused")
            # paused, not ticking on without its agents: the clock would run out in this time
            time.sleep(PAUSE_S)
            s.start("router")
            for role in ("world", "drone", "robot"):
                _wait_for_line(tmp_path / f"{role}.log", "reconnected to the Zenoh router")
            msg = w.outcome.wait(timeout=240.0)
            assert msg is not None and msg.summary.success, msg
            for role in ("world", "drone", "robot"):
                text = (tmp_path / f"{role}.log").read_text(errors="replace")
                assert text.count("lost the Zenoh router") == 1, role
                assert text.count("reconnected to the Zenoh router") == 1, role
        finally:
            w.close()


def test_up_names_a_process_that_died_and_exits_non_zero() -> None:
    """A robot agent killed during ``swarmvlm up``: up says which process exited and with
    what status, puts it in the summary, and exits with status 1."""
    exe = Path(sys.executable).with_name("swarmvlm")
    proc = subprocess.Popen(
        # case6: the longest replica, so the run is still going when the robot is killed
        [str(exe), "up", "--scenario", "case6", "--perception", "off", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 240
        robot = None
        while robot is None and time.monotonic() < deadline:
            out = subprocess.run(
                ["pgrep", "-P", str(proc.pid), "-f", "swarmvlm.cli robot"],
                capture_output=True,
                text=True,
                check=False,
            )
            pids = [int(x) for x in out.stdout.split()]
            robot = pids[0] if pids else None
            time.sleep(0.2)
        assert robot is not None, "no robot process"
        time.sleep(3.0)
        os.kill(robot, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr[-2000:]
    assert f"error: robot exited during the run with status {-signal.SIGKILL}" in stderr
    summary = json.loads(stdout)
    assert summary["failed_processes"] == {"robot": -signal.SIGKILL}


# the promise: a robot whose drone board freezes or dies is still within this [s]
STOP_WITHIN_S = 0.5


def test_a_frozen_drone_board_stops_the_robot_within_half_a_second() -> None:
    """Realtime: freeze the drone agent's process (SIGSTOP) while the robot drives. Its token
    stays (the connection is open), so only the plan's age tells; the robot is below
    0.05 m/s within 0.5 s of the freeze, measured in the world's own time."""
    spec = StackSpec(scenario="case1", params="I", timing="realtime", timeout_s=240)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        try:
            for role in ("world", "drone", "robot"):
                s.start(role)
            deadline = time.monotonic() + 120.0
            while True:  # wait until the robot is under way
                w.collect()
                if w.robot_log and speed(w.robot_log[-1]) > 0.3:
                    break
                assert time.monotonic() < deadline, "the robot never got under way"
                time.sleep(0.02)
            drone = s.procs["drone"]
            drone.send_signal(signal.SIGSTOP)
            t_freeze = w.sim_time()
            w.wait_sim_time(t_freeze + 2.0, timeout=60.0)
            drone.send_signal(signal.SIGCONT)
            w.collect()
        finally:
            w.close()
    after = [p for p in w.robot_log if p.t >= t_freeze]
    stopped = [p.t for p in after if speed(p) < 0.05]
    assert stopped, "the robot never stopped"
    print(f"the robot was below 0.05 m/s {stopped[0] - t_freeze:.3f} s after the freeze")
    assert stopped[0] - t_freeze <= STOP_WITHIN_S, stopped[0] - t_freeze


def _hostile_plan(t: float, tick: int, huge: float) -> bytes:
    """A drone plan that the schema admits and no drone would send: targets and a path at
    the edge of a float, the path as long as a plan may be."""
    return json.dumps(
        {
            "schema_version": 1,
            "t": t,
            "tick": tick,
            "target": [huge, -huge, huge],
            "velocity": [huge, huge, 0.0],
            "robot_position": [-huge, huge],
            "path": [[huge * (i % 3 - 1), huge] for i in range(4096)],
            "at_goal": False,
            "leashed": False,
        }
    ).encode()


def test_schema_valid_but_absurd_inputs_never_stop_the_robot_s_loop(stack: Any) -> None:
    """Plans at the edge of a float, far goals and absurd parameters on the robot's own keys:
    the robot's process lives and keeps answering the world's ticks (a control period that
    fails is answered with a stop), and once the flood ends the run goes on to the goal."""
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    keys = w.keys
    far_goal = {"schema_version": 1, "action": "goto", "goal": [1e308, -1e308]}

    def flood() -> None:
        t, tick = w.sim_time(), int(w.sim_time() * 48)
        for huge in (1e300, 1.7e308, 1e-300):
            w.bus.session.put(keys.drone_plan, _hostile_plan(t, tick, huge))
        w.bus.session.put(keys.mission, json.dumps(far_goal).encode())

    with flooding(flood, 0.01, 3000):
        t0 = w.sim_time()
        w.wait_sim_time(t0 + 3.0, timeout=240.0)  # the world's ticks are still answered
        assert s.procs["robot"].poll() is None, "the robot's process died"
    goal = load_scenario("case1").goal
    w.bus.publish(keys.mission, MissionCommand(action="goto", goal=(goal.x, goal.y)))
    msg = w.outcome.wait(timeout=240.0)
    assert msg is not None
    for role in ("world", "drone", "robot"):
        assert s.procs[role].poll() in (None, 0), role
