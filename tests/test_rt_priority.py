"""``--rt-priority``: the router, the world and the agents under ``SCHED_FIFO``.

Where the kernel grants it (root, ``CAP_SYS_NICE`` or an ``rtprio`` limit), a process asked for
a priority runs every thread under ``SCHED_FIFO``, Zenoh's included; where it does not, the
process refuses with one clear line, and ``swarmvlm up`` refuses before it starts anything.
Each test checks whichever of the two this machine gives, with a real probe of the kernel.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from shared.runtime import RT_PRIORITY_ENV, check_rt_priority, set_rt_priority
from sim.nodes.launcher import RT_ROLES, Stack, StackSpec, free_port


def _granted(priority: int = 5) -> bool:
    """Whether this machine lets a process run under SCHED_FIFO at ``priority`` (a probe on a
    thread of its own: this process keeps its scheduling)."""
    try:
        check_rt_priority(priority)
    except PermissionError:
        return False
    return True


def _swarmvlm(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("swarmvlm")), *args]


@pytest.mark.parametrize("priority", [-1, 100, 1000])
def test_a_priority_out_of_range_is_refused(priority: int) -> None:
    with pytest.raises(ValueError, match="--rt-priority must be 0 .off. or 1-99"):
        set_rt_priority(priority)
    with pytest.raises(ValueError, match="--rt-priority"):
        check_rt_priority(priority)


def test_priority_zero_changes_nothing() -> None:
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert set_rt_priority(0) is False
    check_rt_priority(0)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_the_check_leaves_the_calling_thread_as_it_was() -> None:
    before = os.sched_getscheduler(0)
    try:
        check_rt_priority(5)
    except PermissionError as exc:
        assert "CAP_SYS_NICE" in str(exc) and "--rt-priority 0" in str(exc)
    assert os.sched_getscheduler(0) == before


def test_the_process_and_the_threads_it_starts_after_run_under_sched_fifo() -> None:
    """In a process of its own, so this one keeps its scheduling."""
    script = textwrap.dedent("""
        import os, threading
        from shared.runtime import set_rt_priority
        try:
            set_rt_priority(7)
        except PermissionError as exc:
            print("refused:", exc)
            raise SystemExit(0)
        seen = []
        t = threading.Thread(target=lambda: seen.append(
            (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)))
        t.start()
        t.join()
        print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority,
              seen[0] == (os.SCHED_FIFO, 7))
    """)
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=30, check=True
    )
    if _granted(7):
        assert out.stdout.split() == ["True", "7", "True"], out.stdout + out.stderr
    else:
        assert out.stdout.startswith("refused:") and "CAP_SYS_NICE" in out.stdout


def test_the_launcher_asks_it_for_the_round_trip_processes_and_the_camera_below() -> None:
    with Stack(StackSpec(rt_priority=7, camera_hz=1)) as stack:
        for role in RT_ROLES:
            argv = stack.argv(role)
            assert argv[-2:] == ["--rt-priority", "7"], (role, argv)
        assert stack.argv("camera")[-2:] == ["--rt-priority", "6"]
        for role in ("bridge", "perception"):
            assert "--rt-priority" not in stack.argv(role), role
    with Stack(StackSpec(rt_priority=1, camera_hz=1)) as stack:
        assert "--rt-priority" not in stack.argv("camera")  # nothing below 1
    with Stack(StackSpec(camera_hz=1)) as stack:
        assert not any("--rt-priority" in stack.argv(r) for r in (*RT_ROLES, "camera"))


def test_a_router_with_a_priority_runs_every_thread_under_it(tmp_path: Path) -> None:
    """A real router process: once it listens, each of its threads (Zenoh's runtime too) is
    under SCHED_FIFO at the priority asked for; SIGTERM still stops it within 2 s. Where the
    kernel refuses, the router exits 2 with the reason on one line, before opening anything."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            _swarmvlm("router", "--listen", endpoint, "--rt-priority", "6"), stderr=err
        )
    try:
        if not _granted(6):
            assert proc.wait(30) == 2
            assert "error: --rt-priority 6: the kernel refused SCHED_FIFO" in log.read_text()
            return
        deadline = time.monotonic() + 30
        while "listening on" not in log.read_text():
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()
            time.sleep(0.1)
        assert "router: SCHED_FIFO at priority 6" in log.read_text()
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        assert len(tids) > 1  # Zenoh's own threads, not just Python's
        for tid in tids:
            assert os.sched_getscheduler(tid) == os.SCHED_FIFO, tid
            assert os.sched_getparam(tid).sched_priority == 6, tid
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
        assert time.monotonic() - t0 < 2.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_up_refuses_a_priority_it_cannot_have_before_starting_anything() -> None:
    out = subprocess.run(
        _swarmvlm("up", "--rt-priority", "100"),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2
    assert "--rt-priority must be 0 (off) or 1-99, got 100" in out.stderr
    assert "started router" not in out.stderr


def test_the_launcher_passes_no_priority_through_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``SWARMVLM_RT_PRIORITY`` in the launcher's environment reaches no child: each gets the
    spec's priority as a flag or none (so the camera is never put level with the loop)."""
    monkeypatch.setenv(RT_PRIORITY_ENV, "5")
    show = f"import os, sys; sys.stderr.write(repr(os.environ.get({RT_PRIORITY_ENV!r})))"
    with Stack(StackSpec(log_dir=tmp_path)) as stack:
        assert stack.start("camera", [sys.executable, "-c", show]).wait(30) == 0
    assert (tmp_path / "camera.log").read_text() == "None"


def test_the_bus_benchmark_runs_the_world_wholly_at_the_priority(tmp_path: Path) -> None:
    """``bench/bus_latency.py --rt-priority``: its process plays the world, and Zenoh's runtime
    threads in it were started by an earlier session (the bare ping-pong's) at the ordinary
    scheduler. ``rt_phase`` must put those under SCHED_FIFO too, as ``swarmvlm up`` has every
    thread of the world, and the router's; and give both back after. In a process of its own,
    with a real router and a real client session."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1] / "bench")!r})
        import zenoh
        from bus_latency import rt_phase
        from sim.nodes.launcher import Stack, StackSpec

        def policies(pid):
            return {{os.sched_getscheduler(int(t)) for t in os.listdir(f"/proc/{{pid}}/task")}}

        with Stack(StackSpec(endpoint={endpoint!r})) as stack:
            router = stack.start("router")
            c = zenoh.Config()
            c.insert_json5("mode", '"client"')
            c.insert_json5("connect/endpoints", '["{endpoint}"]')
            c.insert_json5("scouting/multicast/enabled", "false")
            c.insert_json5("connect/timeout_ms", "10000")
            s = zenoh.open(c)  # as the first bare ping-pong: Zenoh's threads start here
            try:
                before = len(os.listdir("/proc/self/task"))
                with rt_phase(router.pid, 4):
                    during = policies(os.getpid()), policies(router.pid)
                after = policies(os.getpid()), policies(router.pid)
            except PermissionError:
                print("refused")
                raise SystemExit(0)
            finally:
                s.close()
        print(before > 1, during == ({{os.SCHED_FIFO}}, {{os.SCHED_FIFO}}),
              after == ({{os.SCHED_OTHER}}, {{os.SCHED_OTHER}}))
    """)
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )
    assert out.returncode == 0, out.stderr
    if not _granted(4):
        assert out.stdout.strip() == "refused"
        return
    assert out.stdout.strip() == "True True True", out.stdout + out.stderr
