"""Bus overhead: the pose-to-command round trip through the agents, against a bare
zenoh-python ping-pong through the same router, side by side in one run.

    .venv/bin/python bench/bus_latency.py [--pings 1000] [--rounds 3] [--pin]

The round trip is what the world waits for each lockstep tick: from the moment the
tick's messages start to go out (the drone's and the robot's poses, the lidar scan on
scan ticks, the clock), to holding both agents' answers (the drone's setpoint and the
robot's command), with the real drone and robot agent processes computing in between
(replica case4, the whole run). The baseline is a second process echoing 200-byte
payloads, through the same router on the same machine, with the same publisher settings
as the project's bus (express, no batching)."""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PONG = textwrap.dedent("""
    import sys, time, zenoh
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", '["%s"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    pub = s.declare_publisher("bench/pong", express=%s)
    sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
    sys.stdin.read()
    s.close()
""")


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def bare_ping_pong(endpoint: str, n: int, express: bool = True) -> list[float]:
    import zenoh

    pong = subprocess.Popen(
        [sys.executable, "-c", PONG % (endpoint, express)], stdin=subprocess.PIPE
    )
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", f'["{endpoint}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    got = threading.Event()
    sub = s.declare_subscriber("bench/pong", lambda smp: got.set())
    pub = s.declare_publisher("bench/ping", express=express)
    payload = b"x" * 200
    out: list[float] = []
    try:
        time.sleep(1.0)
        for i in range(n + 100):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if not got.wait(2.0):
                continue
            if i >= 100:  # warm-up
                out.append(time.perf_counter() - t0)
    finally:
        sub.undeclare()
        s.close()
        pong.communicate(b"", timeout=10)
    return out


def agents_round_trip(endpoint: str, pin: bool = False) -> tuple[list[float], dict[str, object]]:
    """The world's per-tick round trips [s] through both agent processes. ``pin``: the robot
    agent alone on CPU 1; the drone agent and this process (the world) on CPU 0."""
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from sim.launcher import Stack, StackSpec
    from sim.scenario import load_scenario
    from sim.world_node import WorldNode, WorldNodeConfig

    spec = StackSpec(scenario="case4", params="IV", endpoint=endpoint)
    trips: list[float] = []
    with Stack(spec) as stack:
        drone = stack.start("drone")
        robot = stack.start("robot")
        if pin:
            os.sched_setaffinity(robot.pid, {1})
            os.sched_setaffinity(drone.pid, {0})
            os.sched_setaffinity(0, {0})
        keys = Keys()
        with Bus(bus_config("client", [endpoint], None, None), keys, "world") as bus:
            node = WorldNode(bus, keys, load_scenario("case4"), WorldNodeConfig())
            await_ = node._await

            def timed_await(*a: object, **k: object) -> None:
                await_(*a, **k)  # type: ignore[arg-type]
                trips.append(time.perf_counter() - node.burst_t0)

            node._await = timed_await  # type: ignore[method-assign]
            summary = node.run(threading.Event()) or {}
            node.close()
    return trips, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=1000, help="Bare round trips per round.")
    ap.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="Rounds of (bare ping-pong, one case4 run through the agents), pooled.",
    )
    ap.add_argument(
        "--compare-express",
        action="store_true",
        help="Only the bare ping-pong, with and without express publishers.",
    )
    ap.add_argument(
        "--pin",
        action="store_true",
        help="Pin the robot agent to CPU 1, the drone agent and the world to CPU 0.",
    )
    args = ap.parse_args()
    if args.compare_express:
        from sim.launcher import Stack, StackSpec

        spec = StackSpec()
        with Stack(spec) as stack:
            stack.start("router")
            time.sleep(0.5)
            for express in (False, True):
                xs = bare_ping_pong(spec.endpoint, args.pings, express)
                print(
                    f"express={express}: p50 {pct(xs, 0.5) * 1e6:.0f} us, "
                    f"p99 {pct(xs, 0.99) * 1e6:.0f} us"
                )
        return
    from sim.launcher import Stack, StackSpec

    spec = StackSpec()
    bare: list[float] = []
    trips: list[float] = []
    rows: list[tuple[float, float]] = []
    summary: dict[str, object] = {}
    with Stack(spec) as stack:
        stack.start("router")
        time.sleep(0.5)
        # alternate the two, so that a slow spell of the machine falls on both alike
        for _ in range(args.rounds):
            b = bare_ping_pong(spec.endpoint, args.pings)
            a, summary = agents_round_trip(spec.endpoint, args.pin)
            rows.append((pct(b, 0.5), pct(a, 0.5)))
            bare += b
            trips += a
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    for i, (b50, a50) in enumerate(rows, 1):
        print(
            f"round {i}: bare p50 {b50 * 1e6:.0f} us, agents p50 {a50 * 1e6:.0f} us, "
            f"ratio {a50 / b50:.2f}x"
        )
    print("| round trip (all rounds) | n | p50 us | p99 us |")
    print("|---|---|---|---|")
    print(
        f"| bare zenoh ping-pong (200 B) | {len(bare)} | {pct(bare, 0.5) * 1e6:.0f} | "
        f"{pct(bare, 0.99) * 1e6:.0f} |"
    )
    print(
        f"| pose -> command through both agents | {len(trips)} | "
        f"{pct(trips, 0.5) * 1e6:.0f} | {pct(trips, 0.99) * 1e6:.0f} |"
    )
    print(
        f"ratio of p50s: {pct(trips, 0.5) / pct(bare, 0.5):.2f}x; last run success "
        f"{summary.get('success')}, mean trip {statistics.mean(trips) * 1e6:.0f} us"
    )


if __name__ == "__main__":
    main()
