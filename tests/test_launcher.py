"""The stack launcher (``swarmvlm up``, ``sim.nodes.launcher``) and its processes as a user
starts them: Ctrl-C, a client before its router, the camera process, perception through the
stack, and an outcome that comes after the world has exited."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import Watcher, example_summary

from shared.bus import Bus, bus_config
from shared.keys import Keys
from shared.messages import (
    RunOutcome,
)
from sim.nodes.launcher import Stack, StackSpec, await_outcome
from sim.runner import run_scenario
from sim.scenarios import load_scenario

pytestmark = [pytest.mark.stack, pytest.mark.timeout(300)]

# an outcome as a world puts it (its figures do not matter here)
LATE = example_summary()


def _living(pids: set[int]) -> list[int]:
    """Those of ``pids`` still running (a zombie has exited)."""
    out = []
    for pid in pids:
        try:
            status = Path(f"/proc/{pid}/status").read_text().lower()
        except OSError:
            continue
        if "zombie" not in status:
            out.append(pid)
    return out


def test_up_on_ctrl_c_leaves_no_process_behind(tmp_path: Path) -> None:
    """Ctrl-C on ``swarmvlm up`` (router, world, camera and both agents) ends every child. The
    perception service and its bridge are left out to keep this quick: the perception test
    below runs them to the end of a run, and the stack stops them the same way."""
    exe = Path(sys.executable).with_name("swarmvlm")
    proc = subprocess.Popen(
        [
            str(exe),
            "up",
            "--scenario",
            "case1",
            "--camera-hz",
            "1",
            "--perception",
            "off",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        # generous bounds: on a busy machine the stack may be slow to start and to stop; the
        # test waits for each event, never for a fixed time
        deadline = time.monotonic() + 240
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
        proc.wait(180)
        deadline = time.monotonic() + 60
        while (alive := _living(children)) and time.monotonic() < deadline:
            time.sleep(0.2)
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
    assert set(sim.as_dict()) <= set(up)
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
    from sim.nodes.launcher import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    exe = Path(sys.executable).with_name("swarmvlm")
    log = tmp_path / "drone.log"
    with open(log, "wb") as err:
        drone = subprocess.Popen([str(exe), "drone", "--connect", endpoint], stderr=err)
    router = None
    try:
        deadline = time.monotonic() + 120.0
        while "waiting for the Zenoh router" not in log.read_text():
            assert time.monotonic() < deadline, log.read_text()
            assert drone.poll() is None, log.read_text()
            time.sleep(0.1)
        router = subprocess.Popen(
            [str(exe), "router", "--listen", endpoint], stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 120.0
        while "session" not in log.read_text().split("waiting for the Zenoh router")[-1]:
            assert time.monotonic() < deadline, log.read_text()
            assert drone.poll() is None, log.read_text()
            time.sleep(0.1)
    finally:
        drone.send_signal(signal.SIGTERM)
        drone.wait(120)
        if router is not None:
            router.send_signal(signal.SIGTERM)
            router.wait(120)


def test_the_camera_process_publishes_a_frame_per_second_of_sim_time(tmp_path: Path) -> None:
    """Lockstep with the camera in the barrier: every frame tick answered, every frame a
    decodable 640x480 image of its tick, the run the same as without the camera, and the
    world's record of it complete."""
    import io

    from PIL import Image

    from shared.messages import CameraFrame
    from sim.records.record import read_run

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
            lambda: bus.publish(keys.outcome, RunOutcome(t=9.0, summary=LATE)),
        )
        late.start()
        try:
            msg = await_outcome(latest, lambda: gone, threading.Event(), time.monotonic() + 30)
        finally:
            late.join()
        assert msg is not None and msg.summary == LATE
    # and with none coming, the run is lost once the grace is over, not before
    other = Keys(f"none{os.getpid()}")
    with Bus(bus_config("client", [router], None, None), other, "up") as bus:
        t0 = time.monotonic()
        none = await_outcome(
            bus.latest(other.outcome, RunOutcome), lambda: gone, threading.Event(),
            time.monotonic() + 30, grace_s=1.0,
        )  # fmt: skip
        assert none is None and 1.0 <= time.monotonic() - t0 < 5.0
