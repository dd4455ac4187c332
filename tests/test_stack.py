"""The distributed stack: real processes talking only over a real Zenoh router on
loopback. Runs are shared between assertions (module fixtures) to keep the suite short.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shared.bus import Bus, bus_config
from shared.keys import Keys
from shared.messages import (
    ActiveParamsMsg,
    Clock,
    MissionCommand,
    ParamsRequest,
    Pose,
    RunOutcome,
    WorldTick,
)
from sim.launcher import Stack, StackSpec, await_outcome, run_stack
from sim.runner import run_scenario
from sim.scenario import load_scenario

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
    assert up["success"] and up["clean_success"], up
    assert up["success"] == sim["success"]
    for key in ("drone_path_m", "robot_path_m"):
        assert abs(up[key] - sim[key]) <= 0.01 * sim[key], (key, up[key], sim[key])
    assert up["timing"] == "lockstep"
    assert up["missed_answers"] == {"drone": 0, "robot": 0, "camera": 0, "perception": 0}
    assert up["params"]["case_id"] == load_scenario(name).family
    assert up["params"]["source"] == "operator"


def _speed(p: Pose) -> float:
    return float(np.hypot(p.velocity[0], p.velocity[1]))


class Watcher:
    """A test's own window on the bus: the sim time and both vehicles' speeds."""

    def __init__(self, endpoint: str) -> None:
        self.keys = Keys()
        self.bus = Bus(bus_config("client", [endpoint], None, None), self.keys, "test")
        # a lockstep world sends each tick as one WorldTick, a realtime one key by key
        self.ticks = self.bus.queue(self.keys.world_tick, WorldTick, maxsize=100000)
        self.clock = self.bus.latest(self.keys.clock, Clock)
        self.robot = self.bus.queue(self.keys.robot_pose, Pose, maxsize=100000)
        self.drone = self.bus.queue(self.keys.drone_pose, Pose, maxsize=100000)
        self.outcome = self.bus.latest(self.keys.outcome, RunOutcome)
        self.robot_log: list[Pose] = []
        self.drone_log: list[Pose] = []
        self._t = -1.0

    def sim_time(self) -> float:
        self.collect()
        c = self.clock.get()
        return max(self._t, -1.0 if c is None else c.t)

    def wait_sim_time(self, t: float, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while self.sim_time() < t:
            assert time.monotonic() < deadline, f"sim time never reached {t}"
            time.sleep(0.02)

    def collect(self) -> None:
        for tick in self.ticks.drain():
            self.robot_log.append(tick.robot_pose)
            self.drone_log.append(tick.drone_pose)
            self._t = tick.clock.t
        self.robot_log += self.robot.drain()
        self.drone_log += self.drone.drain()

    def close(self) -> None:
        self.bus.close()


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
    assert max(_speed(p) for p in after) < 0.05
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
    assert max(_speed(p) for p in robot_after) < 0.05
    assert max(_speed(p) for p in drone_after) < 0.1  # a hovering quadrotor never rests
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
    assert held and max(_speed(p) for p in held) < 0.05
    w.bus.publish(w.keys.mission, MissionCommand(action="start"))
    msg = w.outcome.wait(timeout=180.0)
    assert msg is not None and msg.summary["success"], None if msg is None else msg.summary


def test_garbage_on_every_key_crashes_nothing_and_is_counted(stack: Any) -> None:
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    keys = w.keys
    targets = [
        keys.drone_pose,
        keys.drone_setpoint,
        keys.drone_plan,
        keys.robot_pose,
        keys.robot_cmd,
        keys.robot_scan,
        keys.clock,
        keys.world_tick,
        keys.tall_map,
        keys.mission,
        keys.params_active,
        keys.params_operator,
        keys.params_perception,
        keys.camera_ack,
    ]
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
    got = active.wait(lambda m: m.case_id == "V", timeout=10.0)
    assert got is not None and got.source == "operator"
    w.bus.publish(keys.params_operator, ParamsRequest(action="clear"))
    back = active.wait(lambda m: m.case_id == "III", timeout=10.0)
    assert back is not None and back.source == "default" and back.version > got.version
    msg = w.outcome.wait(timeout=180.0)
    assert msg is not None
    summary = msg.summary
    assert summary["success"], summary
    assert sum(summary["dropped_messages"].values()) > 0
    for role in ("world", "drone", "robot"):
        assert s.procs[role].poll() in (None, 0), role


def test_sigterm_stops_every_process_within_two_seconds(stack: Any) -> None:
    s, w = stack
    for role in ("world", "drone", "robot"):
        s.start(role)
    w.wait_sim_time(1.0)
    for role in ("drone", "robot", "world", "router"):
        proc = s.procs[role]
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(5.0)
        assert time.monotonic() - t0 < 2.0, role
        del s.procs[role]


def test_up_on_ctrl_c_leaves_no_process_behind(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("swarmvlm")
    proc = subprocess.Popen(
        [str(exe), "up", "--scenario", "case1", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        children: set[int] = set()
        while time.monotonic() < deadline and len(children) < 4:
            out = subprocess.run(
                ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True, check=False
            )
            children = {int(x) for x in out.stdout.split()}
            time.sleep(0.2)
        assert len(children) >= 4, children
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does to the terminal's group
        proc.wait(15)
        time.sleep(0.5)
        alive = [
            pid
            for pid in children
            if Path(f"/proc/{pid}").exists()
            and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
        ]
        assert not alive, alive
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.sim
def test_up_with_perception_chooses_case_two_and_runs_on_it() -> None:
    """``swarmvlm up --scenario case2``: the perception service (detector) and its bridge
    start with the rest; perception chooses case II and the agents adopt its parameters; the
    summary has every key ``sim`` prints, and says what perception chose, when and how far."""
    exe = Path(sys.executable).with_name("swarmvlm")
    out = subprocess.run(
        [str(exe), "up", "--scenario", "case2", "--json"],
        capture_output=True,
        text=True,
        timeout=280,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    up = json.loads(out.stdout)
    sim = run_scenario(load_scenario("case2"), "II")
    assert set(sim) <= set(up)
    assert up["success"], up
    chosen = up["perception"]["adopted"]
    assert chosen is not None and chosen["case_id"] == "II", up["perception"]
    assert chosen["t"] <= 3.0 and chosen["distance"] is not None and chosen["distance"] < 0.02
    # the run ends on perception's parameters (Table I row II)
    assert up["params"]["case_id"] == "II" and up["params"]["source"] == "perception", up["params"]
    assert up["missed_answers"]["perception"] == 0
    # every process's log lines carry its name
    for role in ("router", "world", "drone", "robot", "camera", "perception", "bridge"):
        assert f"[{role}]" in out.stderr, role


def test_a_client_started_before_the_router_waits_for_it(tmp_path: Path) -> None:
    from sim.launcher import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    exe = Path(sys.executable).with_name("swarmvlm")
    log = tmp_path / "drone.log"
    with open(log, "wb") as err:
        drone = subprocess.Popen([str(exe), "drone", "--connect", endpoint], stderr=err)
    router = None
    try:
        time.sleep(1.5)
        assert "waiting for the Zenoh router" in log.read_text()
        router = subprocess.Popen(
            [str(exe), "router", "--listen", endpoint], stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 20.0
        while "session" not in log.read_text().split("waiting for the Zenoh router")[-1]:
            assert time.monotonic() < deadline, log.read_text()
            assert drone.poll() is None, log.read_text()
            time.sleep(0.1)
    finally:
        drone.send_signal(signal.SIGTERM)
        drone.wait(10)
        if router is not None:
            router.send_signal(signal.SIGTERM)
            router.wait(10)


def test_the_camera_process_publishes_a_frame_per_second_of_sim_time(tmp_path: Path) -> None:
    """Lockstep with the camera in the barrier: every frame tick answered, every frame a
    decodable 640x480 image of its tick, the run the same as without the camera, and the
    world's record of it complete."""
    import io

    from PIL import Image

    from shared.messages import CameraFrame
    from sim.record import read_run

    record = tmp_path / "up.mcap"
    spec = StackSpec(scenario="case1", params="I", camera_hz=1, timeout_s=240, record=record)
    with Stack(spec) as s:
        s.start("router")
        w = Watcher(spec.endpoint)
        try:
            frames = w.bus.queue(w.keys.camera_frame, CameraFrame, maxsize=1000)
            for role in ("world", "drone", "robot", "camera"):
                s.start(role)
            msg = w.outcome.wait(timeout=180.0)
            time.sleep(0.5)
            got = frames.drain()
        finally:
            w.close()
    assert msg is not None
    summary = msg.summary
    assert summary["missed_answers"]["camera"] == 0
    ticks = sorted(f.tick for f in got if f.tick is not None)
    assert len(ticks) >= int(summary["sim_time_s"]) - 1
    assert all(b - a == 48 for a, b in zip(ticks, ticks[1:], strict=False))
    img = Image.open(io.BytesIO(got[-1].data))
    assert img.size == (640, 480) and got[-1].encoding == "jpeg"
    sim = run_scenario(load_scenario("case1"), "I")
    assert summary["robot_path_m"] == sim["robot_path_m"]
    log = read_run(record)
    assert log.scenario["name"] == "case1" and log.outcome is not None
    assert len(log.robot_t) > 400 and log.links and log.params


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


def test_an_outcome_that_comes_after_the_world_has_exited_still_counts(router: str) -> None:
    """The world puts its outcome just before it exits; on a busy machine the launcher can see
    the exit first (seen with the stack under --rt-priority). It waits for the outcome a while
    before calling the run lost, and only then."""
    keys = Keys(f"late{os.getpid()}")
    gone = subprocess.Popen([sys.executable, "-c", "pass"])  # a world that has exited
    gone.wait(30)
    with Bus(bus_config("client", [router], None, None), keys, "up") as bus:
        latest = bus.latest(keys.outcome, RunOutcome)
        late = threading.Timer(
            0.5,
            lambda: bus.publish(keys.outcome, RunOutcome(t=9.0, summary={"success": True})),
        )
        late.start()
        try:
            msg = await_outcome(latest, lambda: gone, threading.Event(), time.monotonic() + 30)
        finally:
            late.join()
        assert msg is not None and msg.summary == {"success": True}
    # and with none coming, the run is lost once the grace is over, not before
    other = Keys(f"none{os.getpid()}")
    with Bus(bus_config("client", [router], None, None), other, "up") as bus:
        t0 = time.monotonic()
        none = await_outcome(
            bus.latest(other.outcome, RunOutcome), lambda: gone, threading.Event(),
            time.monotonic() + 30, grace_s=1.0,
        )  # fmt: skip
        assert none is None and 1.0 <= time.monotonic() - t0 < 5.0
