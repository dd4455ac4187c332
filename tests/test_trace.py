"""shared.trace: off by default; with SWARMVLM_TRACE_DIR set, a real process marks its bus
events and writes them at exit, in one time base with its neighbours."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from shared import trace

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
