"""The bus over real Zenoh on loopback: a router in a thread, clients as clients, scouting off.

Sessions (connecting, waiting for a router, closing), publish and subscribe into the holders
(``Latest``, ``MessageQueue``, the world's lockstep inputs and their direct readers), callbacks,
liveliness tokens and leases; then the holders without a network. The configuration is in
test_bus_config.py.
"""

from __future__ import annotations

import itertools
import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from shared.bus import (
    Bus,
    BusConfig,
    BusError,
    Latest,
    MessageQueue,
    run_router,
)
from shared.keys import Keys
from shared.messages import Ack, Clock, LidarScan, ObstaclePoses, Pose, WorldTick, drop_counts
from sim.nodes.launcher import free_port

ROOT = Path(__file__).resolve().parents[1]
# every bounded wait in this file [s]
WAIT_S = 2.0
_fleets = itertools.count()


def _pose(tick: int) -> Pose:
    return Pose(t=tick / 48, tick=tick, position=(tick, 0.0, 1.0), velocity=(0, 0, 0), yaw=0.0)


@pytest.fixture
def keys() -> Keys:
    """A fleet of its own for each test."""
    return Keys(fleet=f"test{os.getpid()}_{next(_fleets)}")


def _client(endpoint: str, **fields: Any) -> BusConfig:
    return BusConfig(connect=(endpoint,), **fields)


def _until(
    bus: Bus, key: str, latest: Latest[Pose], tick: int, timeout: float = WAIT_S
) -> Pose | None:
    """Publish ``_pose(tick)`` every 50 ms until it is received (declarations propagate
    asynchronously, so the first puts after a subscription may reach nobody)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        bus.publish(key, _pose(tick))
        got = latest.wait(lambda p: p.tick == tick, timeout=0.05)
        if got is not None:
            return got
    return None


def test_published_pose_arrives_in_latest(router: str, keys: Keys) -> None:
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        latest = sub.latest(keys.drone_pose, Pose)
        assert latest.get() is None and latest.age() is None and latest.count == 0
        t0 = time.monotonic()
        got = _until(pub, keys.drone_pose, latest, tick=7)
        assert got == _pose(7)
        assert time.monotonic() - t0 < WAIT_S
        assert latest.get() == _pose(7)
        age = latest.age()
        assert age is not None and 0.0 <= age < WAIT_S
        assert latest.count >= 1
        # a wait for something that never comes gives up on time
        t1 = time.monotonic()
        assert latest.wait(lambda p: p.tick == 99, timeout=0.2) is None
        assert 0.15 < time.monotonic() - t1 < 1.0


def test_queue_preserves_order(router: str, keys: Keys) -> None:
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        queue = sub.queue(keys.robot_pose, Pose)
        # warm up until the route exists; warm-up poses (tick -1) all come before the rest
        deadline = time.monotonic() + WAIT_S
        first: Pose | None = None
        while first is None and time.monotonic() < deadline:
            pub.publish(keys.robot_pose, _pose(-1))
            first = queue.get(timeout=0.05)
        assert first is not None, "no route within the wait"
        for tick in range(50):
            pub.publish(keys.robot_pose, _pose(tick))
        ticks: list[int] = []
        deadline = time.monotonic() + WAIT_S
        while len(ticks) < 50 and time.monotonic() < deadline:
            pose = queue.get(timeout=0.1)
            if pose is not None and pose.tick is not None and pose.tick >= 0:
                ticks.append(pose.tick)
        assert ticks == list(range(50))
        assert queue.get(timeout=0.05) is None
        assert queue.dropped == 0


def test_world_inputs_hold_a_lockstep_tick_before_its_clock(router: str, keys: Keys) -> None:
    """One WorldTick fills the pose, scan and mover holders, and its clock is queued last, so
    a reader woken by the clock finds the rest of its tick in place; the per-key route still
    feeds the same holders."""
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        world = sub.world_inputs(scan=True, obstacles=True)
        assert world.scan is not None and world.obstacles is not None
        seen: list[tuple[int | None, int | None, int | None]] = []

        def on_clock() -> None:
            clk = world.clock.get(timeout=WAIT_S)
            assert clk is not None
            p, s_ = world.robot_pose.get(), world.scan.get()
            seen.append((clk.tick, p.tick if p else None, s_.tick if s_ else None))

        def tick(n: int) -> WorldTick:
            clock = Clock(tick=n, t=n / 48, dt=1 / 48, scan=True, frame=False, timing="lockstep")
            scan = LidarScan(
                t=n / 48, tick=n, origin=(0, 0), yaw=0, angles=[0.0], ranges=[1.0], max_range=8
            )
            movers = ObstaclePoses(t=n / 48, tick=n, positions={"box": (1.0, 2.0)})
            return WorldTick(
                clock=clock, drone_pose=_pose(n), robot_pose=_pose(n), scan=scan, obstacles=movers
            )

        deadline = time.monotonic() + WAIT_S
        while world.clock.get(timeout=0.05) is None:  # until the route exists
            assert time.monotonic() < deadline, "no route within the wait"
            pub.publish(keys.world_tick, tick(0))
        time.sleep(0.3)  # let the warm-up ticks still in flight land
        world.clock.drain()
        for n in range(1, 21):
            pub.publish(keys.world_tick, tick(n))
            on_clock()
        assert seen == [(n, n, n) for n in range(1, 21)]
        assert world.drone_pose.get() == _pose(20)
        got_movers = world.obstacles.get()
        assert got_movers is not None and got_movers.tick == 20
        # realtime: the same holders, fed key by key
        got = _until(pub, keys.robot_pose, world.robot_pose, tick=77)
        assert got == _pose(77)


def _bare_tick(n: int) -> WorldTick:
    clock = Clock(tick=n, t=n / 48, dt=1 / 48, scan=False, frame=False, timing="lockstep")
    return WorldTick(clock=clock, drone_pose=_pose(n), robot_pose=_pose(n))


def test_direct_ticks_are_taken_by_the_reader_in_order(router: str, keys: Keys) -> None:
    """``world_inputs(direct=True)``: no callback stores a tick; ``ticks.receive()`` takes it
    off Zenoh's channel on the reader's thread, fills the holders before queueing the clock,
    keeps ticks that queued up behind it, in order, and drops (and counts) garbage."""
    stop = threading.Event()
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        world = sub.world_inputs(direct=True)
        assert world.ticks is not None
        # until the route exists: a receive in a thread, ticks put until it returns
        first = threading.Thread(target=world.ticks.receive, args=(stop,))
        first.start()
        deadline = time.monotonic() + WAIT_S
        while first.is_alive():
            assert time.monotonic() < deadline, "no route within the wait"
            pub.publish(keys.world_tick, _bare_tick(0))
            first.join(0.05)
        time.sleep(0.3)  # let the warm-up ticks still in flight land
        while world.ticks.subscriber.try_recv() is not None:
            pass
        world.clock.drain()
        time.sleep(0.2)
        assert world.clock.get(timeout=0.0) is None  # nothing is stored without receive()
        before = drop_counts().get(keys.world_tick, 0)
        pub.session.put(keys.world_tick, b"\xff\x00garbage")
        for n in range(1, 4):
            pub.publish(keys.world_tick, _bare_tick(n))
        time.sleep(0.3)  # all three queued behind the garbage
        assert world.ticks.receive(stop)
        assert [c.tick for c in world.clock.drain()] == [1, 2, 3]
        assert world.robot_pose.get() == _pose(3)
        assert drop_counts()[keys.world_tick] == before + 1
        pub.publish(keys.world_tick, _bare_tick(4))
        assert world.ticks.receive(stop)
        assert world.clock.get(timeout=0.0) is not None and world.drone_pose.get() == _pose(4)


def test_direct_tick_reader_returns_on_stop_and_on_close(router: str, keys: Keys) -> None:
    """A reader blocked in ``receive`` returns False soon after its stop event is set from
    another thread (a signal handler, in an agent) and when its bus is closed."""
    with Bus(_client(router), keys, "sub") as sub:
        ticks = sub.world_inputs(direct=True).ticks
        assert ticks is not None
        stop = threading.Event()
        threading.Timer(0.2, stop.set).start()
        t0 = time.monotonic()
        assert ticks.receive(stop) is False
        assert time.monotonic() - t0 < 1.0
        assert ticks.receive(stop) is False  # already stopped: at once
    sub = Bus(_client(router), keys, "sub2")
    ticks = sub.world_inputs(direct=True).ticks
    assert ticks is not None
    _returns_false_when_closed(sub, lambda: ticks.receive(threading.Event()))


def _returns_false_when_closed(bus: Bus, read: Callable[[], bool]) -> None:
    """``read()``, blocked in a thread, returns False soon after ``bus`` closes."""
    result: list[bool] = []
    reader = threading.Thread(target=lambda: result.append(read()))
    reader.start()
    time.sleep(0.2)
    bus.close()
    reader.join(WAIT_S)
    assert not reader.is_alive() and result == [False]


def test_direct_latest_waits_for_an_answer_and_gives_up_when_told(router: str, keys: Keys) -> None:
    """``latest(direct=True)``: only its reader fills the holder (``channel.poll()``,
    ``wait_until``); ``wait_until`` returns True once ``done()`` holds after a message, skipping
    the answers to older ticks and garbage (counted), and False when ``give_up()`` turns true
    while nothing comes (it is re-checked every ``recheck_s``) and when the bus closes."""
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        latest = sub.latest(keys.robot_pose, Pose, direct=True)
        assert latest.channel is not None
        deadline = time.monotonic() + WAIT_S
        while not latest.channel.poll():  # until the route exists
            assert time.monotonic() < deadline, "no route within the wait"
            pub.publish(keys.robot_pose, _pose(0))
            time.sleep(0.05)
        time.sleep(0.3)
        latest.channel.poll()
        pub.publish(keys.robot_pose, _pose(1))
        time.sleep(0.3)
        assert latest.get() == _pose(0)  # nothing is stored without the reader
        before = drop_counts().get(keys.robot_pose, 0)
        pub.session.put(keys.robot_pose, b"\xff\x00garbage")

        def at(n: int) -> Callable[[], bool]:
            return lambda: (msg := latest.get()) is not None and msg.tick == n

        threading.Timer(0.2, lambda: pub.publish(keys.robot_pose, _pose(2))).start()
        assert latest.channel.wait_until(at(2), lambda: False) is True
        assert latest.get() == _pose(2) and drop_counts()[keys.robot_pose] == before + 1
        assert latest.channel.wait_until(at(2), lambda: False) is True  # held already: at once
        checks: list[float] = []
        t0 = time.monotonic()

        def give_up() -> bool:
            checks.append(time.monotonic() - t0)
            return checks[-1] > 0.3

        assert latest.channel.wait_until(at(3), give_up, recheck_s=0.05) is False
        assert 0.3 < checks[-1] < 1.0 and len(checks) >= 4  # re-checked while blocked
    closing = Bus(_client(router), keys, "sub2")
    held = closing.latest(keys.robot_pose, Pose, direct=True)
    assert held.channel is not None
    channel = held.channel
    _returns_false_when_closed(closing, lambda: channel.wait_until(lambda: False, lambda: False))


def test_malformed_bytes_are_dropped_and_counted(router: str, keys: Keys) -> None:
    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        latest = sub.latest(keys.robot_pose, Pose)
        assert _until(pub, keys.robot_pose, latest, tick=1) is not None
        before = drop_counts().get(keys.robot_pose, 0)
        count = latest.count
        pub.session.put(keys.robot_pose, b"\xff\x00garbage")
        pub.session.put(keys.robot_pose, b'{"schema_version": 2}')
        pub.publish(keys.robot_pose, _pose(2))
        assert latest.wait(lambda p: p.tick == 2, timeout=WAIT_S) == _pose(2)
        assert drop_counts()[keys.robot_pose] == before + 2
        assert latest.count == count + 1


def test_on_callback_errors_are_caught(
    router: str, keys: Keys, caplog: pytest.LogCaptureFixture
) -> None:
    seen: list[int] = []

    def fragile(ack: Ack) -> None:
        seen.append(ack.tick)
        if ack.tick == 1:
            raise RuntimeError("boom")

    with Bus(_client(router), keys, "sub") as sub, Bus(_client(router), keys, "pub") as pub:
        latest = sub.latest(keys.camera_ack, Ack)
        sub.on(keys.camera_ack, Ack, fragile)
        deadline = time.monotonic() + WAIT_S
        while 0 not in seen and time.monotonic() < deadline:
            pub.publish(keys.camera_ack, Ack(tick=0, agent="camera"))
            latest.wait(lambda a: a.tick == 0, timeout=0.05)
        with caplog.at_level(logging.ERROR, logger="shared.bus"):
            pub.publish(keys.camera_ack, Ack(tick=1, agent="camera"))
            pub.publish(keys.camera_ack, Ack(tick=2, agent="camera"))
            assert latest.wait(lambda a: a.tick == 2, timeout=WAIT_S) is not None
            deadline = time.monotonic() + WAIT_S
            while 2 not in seen and time.monotonic() < deadline:
                time.sleep(0.01)
        assert seen[-2:] == [1, 2]
        assert "boom" in caplog.text


def test_liveliness_token_appears_and_goes(router: str, keys: Keys) -> None:
    with Bus(_client(router), keys, "watcher") as watcher:
        alive = watcher.alive()
        with Bus(_client(router), keys, "camera") as camera:
            camera.token("camera")
            camera.token("bridge", "b2")
            assert alive.wait_for({"camera/1", "bridge/b2"}, timeout=5.0)
            assert alive.is_alive("camera") and alive.is_alive("bridge", "b2")
            assert not alive.is_alive("robot")
        t0 = time.monotonic()
        assert alive.wait_gone({"camera/1", "bridge/b2"}, timeout=5.0)
        assert time.monotonic() - t0 < 5.0
        assert alive.present() == set()


def test_history_reports_tokens_already_present(router: str, keys: Keys) -> None:
    with Bus(_client(router), keys, "robot") as robot, Bus(_client(router), keys, "w") as first:
        robot.token("robot")
        assert first.alive().wait_for({"robot/1"}, timeout=5.0)  # the router knows the token
        with Bus(_client(router), keys, "late") as late:
            alive = late.alive()
            # declared before this subscriber existed; history=True still reports it
            assert alive.wait_for({"robot/1"}, timeout=WAIT_S)
            assert alive.present() == {"robot/1"}


def test_a_frozen_process_is_dropped_after_its_lease(router: str, keys: Keys) -> None:
    """SIGSTOP a process holding a token: the router stops hearing its keep-alives and removes
    the token after the client's lease (1 s here), not at once and not after Zenoh's 10 s."""
    code = textwrap.dedent(
        f"""
        import sys, time
        from shared.bus import Bus, BusConfig
        from shared.keys import Keys
        with Bus(BusConfig(connect=({router!r},), lease_ms=1000), Keys({keys.fleet!r}), "z") as b:
            b.token("frozen")
            sys.stdout.write("ready\\n"); sys.stdout.flush()
            time.sleep(30)
        """
    )
    with Bus(_client(router), keys, "watcher") as watcher:
        alive = watcher.alive()
        proc = subprocess.Popen(
            [sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        try:
            assert alive.wait_for({"frozen/1"}, timeout=15.0), "child never came alive"
            os.kill(proc.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            assert alive.wait_gone({"frozen/1"}, timeout=5.0)
            gone_after = time.monotonic() - t0
            assert 0.5 < gone_after < 3.0, gone_after
        finally:
            proc.kill()
            proc.wait(10.0)
            if proc.stdout is not None:
                proc.stdout.close()


def test_client_without_router_gives_up(caplog: pytest.LogCaptureFixture) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = BusConfig(
        connect=(endpoint,), connect_retries=2, retry_period_s=0.1, connect_timeout_ms=200
    )
    t0 = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="shared.bus"):
        with pytest.raises(BusError, match="no Zenoh router answered"):
            with Bus(cfg, Keys(), "lonely"):
                pytest.fail("opened without a router")
    elapsed = time.monotonic() - t0
    assert elapsed < 3.0
    lines = [r.getMessage() for r in caplog.records if "waiting for the Zenoh router" in r.message]
    assert lines == [
        f"lonely: waiting for the Zenoh router at {endpoint} (attempt 1/2)",
        f"lonely: waiting for the Zenoh router at {endpoint} (attempt 2/2)",
    ]


def test_client_waits_for_a_late_router(keys: Keys, caplog: pytest.LogCaptureFixture) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop, ready = threading.Event(), threading.Event()

    def late_router() -> None:
        time.sleep(0.6)
        run_router(BusConfig(mode="router", listen=(endpoint,)), stop, ready)

    thread = threading.Thread(target=late_router, daemon=True)
    thread.start()
    try:
        cfg = _client(endpoint, connect_retries=20, retry_period_s=0.1, connect_timeout_ms=200)
        with (
            caplog.at_level(logging.WARNING, logger="shared.bus"),
            Bus(cfg, keys, "patient") as bus,
        ):
            assert not bus.closed
            assert "patient: waiting for the Zenoh router" in caplog.text
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()


def test_router_on_a_busy_port_fails_clearly(router: str) -> None:
    stop = threading.Event()
    stop.set()
    with pytest.raises(BusError, match="cannot open a Zenoh router session"):
        run_router(BusConfig(mode="router", listen=(router,)), stop)


def test_close_is_idempotent_and_final(router: str, keys: Keys) -> None:
    bus = Bus(_client(router), keys, "once")
    with bus:
        bus.latest(keys.clock, Pose)
        bus.token("robot")
        bus.publish(keys.drone_pose, _pose(0))
    assert bus.closed and bus.session.is_closed()
    bus.close()
    with pytest.raises(BusError, match="closed"):
        bus.publish(keys.drone_pose, _pose(1))
    with pytest.raises(BusError, match="closed"):
        bus.latest(keys.drone_pose, Pose)


def test_a_router_config_file_keeps_its_own_listen_endpoints(tmp_path: Path, keys: Keys) -> None:
    """``swarmvlm router --zenoh-config FILE`` without ``--listen`` listens where the file says
    (as zenohd does), not on the default endpoint."""
    port = free_port()
    conf = tmp_path / "router.json5"
    conf.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmvlm.cli", "router", "--zenoh-config", str(conf)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        cfg = BusConfig(connect=(f"tcp/127.0.0.1:{port}",), connect_retries=40)
        with Bus(cfg, keys, "sub") as sub, Bus(cfg, keys, "pub") as pub:
            latest = sub.latest(keys.drone_pose, Pose)
            assert _until(pub, keys.drone_pose, latest, tick=3) == _pose(3)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err.decode()[-2000:]
    assert f"listening on the endpoints of {conf}" in err.decode()


# --- pieces without a network --------------------------------------------------------------


def test_latest_wait_blocks_until_a_message() -> None:
    latest: Latest[Pose] = Latest()
    timer = threading.Timer(0.1, latest._put, args=(_pose(3),))
    timer.start()
    try:
        assert latest.wait(timeout=WAIT_S) == _pose(3)
        assert latest.wait(lambda p: p.tick == 3, timeout=0.0) == _pose(3)  # the one held counts
    finally:
        timer.cancel()


def test_full_queue_drops_the_oldest() -> None:
    queue: MessageQueue[Pose] = MessageQueue(maxsize=5)
    for tick in range(20):
        queue._put(_pose(tick))
    assert len(queue) == 5 and queue.dropped == 15
    assert [p.tick for p in queue.drain()] == [15, 16, 17, 18, 19]
    assert queue.drain() == [] and queue.dropped == 15


def test_message_queue_get_times_out() -> None:
    queue: MessageQueue[Pose] = MessageQueue(maxsize=2)
    t0 = time.monotonic()
    assert queue.get(timeout=0.1) is None
    assert time.monotonic() - t0 >= 0.09
    with pytest.raises(ValueError):
        MessageQueue(maxsize=0)
