"""The MAVLink adapter on a real Zenoh router (agents/drone/mavlink/node.py).

:class:`MavlinkNode` in-process and the ``swarmvlm mavlink`` process, each against a fake
vehicle on UDP loopback (mavlink_fakes.FakeVehicle) and a drone agent publishing setpoints on
the bus. Every socket, thread, session and process is closed.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mavlink_fakes import (
    SETPOINT,
    WAIT_S,
    FakeVehicle,
    _free_port,
    _is_setpoint,
    _plan,
    _until,
)
from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink import Action, MavlinkConfig, MavlinkNode
from shared.bus import Bus, BusConfig
from shared.keys import Keys
from shared.messages import DroneSetpoint, MissionCommand, Pose

ROOT = Path(__file__).resolve().parents[1]
_fleets = itertools.count()


@pytest.fixture
def keys() -> Keys:
    return Keys(fleet=f"mav{os.getpid()}x{next(_fleets)}")


def _client(router: str) -> BusConfig:
    return BusConfig(connect=(router,), lease_ms=1000)


@contextlib.contextmanager
def _drone_agent(bus: Bus, keys: Keys, sp: DroneSetpoint) -> Iterator[None]:
    """Publishes ``sp`` and a plan that does not hold at 50 Hz, as the drone agent would."""
    stop = threading.Event()
    plan = _plan(sp)

    def loop() -> None:
        while not stop.wait(0.02):
            bus.publish(keys.drone_setpoint, sp)
            bus.publish(keys.drone_plan, plan)

    thread = threading.Thread(target=loop, name="drone-agent", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def test_the_adapter_on_a_real_zenoh_router(router: str, keys: Keys) -> None:
    """Setpoints from the bus reach the vehicle in NED, its pose comes back on the bus in
    ENU, and an emergency stop on the mission key lands it."""
    port = _free_port(socket.SOCK_DGRAM)
    cfg = MavlinkConfig(device=f"udpin:127.0.0.1:{port}")
    stop = threading.Event()
    with (
        Bus(_client(router), keys, "agent") as agent,
        Bus(_client(router), keys, "adapter") as bus,
    ):
        node = MavlinkNode(bus, keys, cfg)
        vehicle = FakeVehicle(("127.0.0.1", port))
        thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
        thread.start()
        try:
            poses = agent.latest(keys.drone_pose, Pose)
            alive = agent.alive()
            with _drone_agent(agent, keys, SETPOINT):
                assert _until(lambda: _is_setpoint(vehicle.last_target()), timeout=10.0)
                assert node.adapter.action is Action.FOLLOW
                pose = poses.wait(timeout=WAIT_S)
                assert pose is not None and pose.tick is None
                assert pose.position == (-2.25, 1.5, 1.0)
                assert pose.velocity == (0.5, 0.25, 0.125)
                assert pose.yaw == pytest.approx(math.pi / 2 - 0.5)
                assert abs(pose.t - time.time()) < 2.0
                assert alive.wait_for({"mavlink/1"}, timeout=WAIT_S)
                agent.publish(keys.mission, MissionCommand(action="estop"))
                assert _until(lambda: vehicle.commands(mavlink2.MAV_CMD_NAV_LAND) != [])
                assert _until(lambda: node.adapter.action is Action.LAND)
        finally:
            stop.set()
            thread.join(5.0)
            node.close()
            vehicle.close()
        assert not thread.is_alive()
        assert node.poses > 0
    vehicle.check_everything_decoded()


def _swarmvlm() -> str:
    return str(Path(sys.executable).with_name("swarmvlm"))


def test_mavlink_help_runs() -> None:
    out = subprocess.run(
        [_swarmvlm(), "mavlink", "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    for flag in ("--device", "--rate-hz", "--stale-s", "--land-after-s", "--source-system"):
        assert flag in out.stdout
    assert "--connect" in out.stdout and "--fleet" in out.stdout
    # bad settings are one-line errors, before anything is opened
    for args, message in [
        (["--device", "udp://:14540"], "MAVLink device 'udp://:14540' is not udpin:HOST:PORT"),
        (["--rate-hz", "1"], "rate_hz must be above 2 Hz"),
    ]:
        out = subprocess.run(
            [_swarmvlm(), "mavlink", *args], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 2 and message in out.stderr, out.stderr


def test_the_mavlink_command_streams_and_stops_cleanly_on_sigterm(
    router: str, keys: Keys, tmp_path: Path
) -> None:
    """``swarmvlm mavlink`` as a process, sending first (udpout) to a vehicle; SIGTERM stops it
    within 2 s with status 0, and its bus session is closed (its liveliness token goes)."""
    vehicle = FakeVehicle(None)
    log = (tmp_path / "mavlink.log").open("w")
    cmd = [
        _swarmvlm(),
        "mavlink",
        "--device",
        f"udpout:127.0.0.1:{vehicle.port}",
        "--connect",
        router,
        "--fleet",
        keys.fleet,
        "--rate-hz",
        "25",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        with Bus(_client(router), keys, "agent") as agent:
            alive = agent.alive()
            with _drone_agent(agent, keys, SETPOINT):
                assert _until(
                    lambda: sum(_is_setpoint(m) for m in vehicle.targets_since(0.0)) >= 5,
                    timeout=20.0,
                ), (tmp_path / "mavlink.log").read_text()
                assert alive.wait_for({"mavlink/1"}, timeout=WAIT_S)
                t0 = time.monotonic()
                proc.send_signal(signal.SIGTERM)
                rc = proc.wait(timeout=5.0)
                assert time.monotonic() - t0 < 2.0
                assert rc == 0, (tmp_path / "mavlink.log").read_text()
                assert alive.wait_gone({"mavlink/1"}, timeout=1.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        log.close()
        vehicle.close()
    text = (tmp_path / "mavlink.log").read_text()
    assert "action FOLLOW: setpoints fresh" in text and "MAVLink link on" in text
    vehicle.check_everything_decoded()
