"""Bus overhead: the lockstep round trip through the agents against a bare Zenoh ping-pong.

Both go through the same router, side by side in one run.

    .venv/bin/python bench/bus_latency.py [--pings 1000] [--rounds 3] [--rt-priority N]

The round trip is what the world waits for each lockstep tick: from the moment the tick's
message starts to go out (both poses, the lidar scan on scan ticks, the clock, in one
``WorldTick``) to holding both agents' answers (the drone's setpoint and the robot's command),
with the real drone and robot agent processes computing in between (replica case4, the whole
run; the world runs in this process).

The baseline is zenoh-python's own ``z_ping``/``z_pong``: a second process echoing 200-byte
payloads from its subscriber's callback, and this one taking each pong off its subscriber's
channel with a blocking ``recv``, through the same router on the same machine, with the same
publisher settings as the project's bus (express, no batching). It is measured two ways:

- back to back: the next ping as soon as the pong is in;
- paced: between pings the pinging process computes for as long as the world does between its
  ticks in the agents' run just before (the median gap, physics and bookkeeping), so the
  echoing process sleeps between pings as the agents do. On a virtual machine a process that
  has slept runs its first tens of microseconds from cold caches, so this is the like-for-like
  baseline of a lockstep loop.

Each round runs the three in turn (back-to-back, agents, paced), so that a slow spell of the
machine falls on all alike, and the rounds are pooled. The ratio printed at the end is the
agents' median round trip over each baseline's median: how many bare Zenoh round trips one
lockstep tick costs. Both cross the router on the way out and on the way back, so 1 would be
a tick no dearer than a bare ping; what lies above it is the two agents' control, the fan-out to
two agents and back, the messages' encoding and decoding, and the bus's own code.

``--rt-priority N`` runs the agents' runs as ``swarmvlm up --rt-priority N`` would: both
agents, the world (this process, every thread of it) and the router under ``SCHED_FIFO`` at
``N`` (root or ``CAP_SYS_NICE``). The router and this process go back to the ordinary scheduler
for the bare ping-pongs, which are faster so (the stricter baseline); each round also runs one
more back-to-back ping-pong with the router and both its ends at ``N``, printed beside it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.bus import ENV_PREFIX  # noqa: E402
from shared.summary import RunSummary  # noqa: E402

PONG = textwrap.dedent("""
    import os, sys, time, zenoh
    conf = os.environ.get(%r)  # the run's Zenoh config file, as the stack's processes read it
    c = zenoh.Config.from_file(conf) if conf else zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", '["%s"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    pub = s.declare_publisher("bench/pong", express=True)
    sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload))
    sys.stdin.read()
    s.close()
""")

# the variable every process of the stack reads its Zenoh config file from
ZENOH_CONFIG_ENV = ENV_PREFIX + "CONFIG"
# a bare ping whose pong takes longer than this fails the run [s]
PONG_TIMEOUT_S = 2.0


def zenoh_base_config() -> zenoh.Config:
    """A bare ping-pong session's config before its own settings: the run's Zenoh config file
    (``ZENOH_CONFIG_ENV``), which the stack's processes start from too."""
    conf = os.environ.get(ZENOH_CONFIG_ENV)
    return zenoh.Config.from_file(conf) if conf else zenoh.Config()


def schedule_process(pid: int, priority: int) -> None:
    """Every thread of process ``pid`` under ``SCHED_FIFO`` at ``priority``, or back under
    the ordinary scheduler with 0 (threads it starts later inherit it from theirs)."""
    policy = os.SCHED_FIFO if priority else os.SCHED_OTHER
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(ProcessLookupError):  # a thread that has ended since
            os.sched_setscheduler(int(tid), policy, os.sched_param(priority))


@contextlib.contextmanager
def rt_phase(router_pid: int, priority: int) -> Iterator[None]:
    """The router and this process (the world's) under ``SCHED_FIFO`` at ``priority`` for the
    body, then back under the ordinary scheduler; nothing with 0.

    Every thread of this process, not this one alone: Zenoh's runtime threads (the ones that
    send the tick and take the answers off the socket) are started with the first session
    and outlive it, so those of the bare ping-pong before are the world's too. In
    ``swarmvlm up --rt-priority N`` the world sets its priority before any session opens, so
    all of its threads have it."""
    if not priority:
        yield
        return
    schedule_process(router_pid, priority)
    schedule_process(os.getpid(), priority)
    try:
        yield
    finally:
        schedule_process(os.getpid(), 0)
        schedule_process(router_pid, 0)


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def bare_ping_pong(endpoint: str, n: int, gap_s: float = 0.0) -> list[float]:
    """Round trips [s] of ``n`` pings (after 100 of warm-up); ``gap_s``: between a pong and
    the next ping this process computes (spins) that long.

    The pinger is zenoh-python's own ``z_ping``: the pong is taken off the subscriber's
    default channel with a blocking ``recv`` on this thread, as the agents take their ticks
    (``shared.bus.DirectChannel``). A pong that does not come within ``PONG_TIMEOUT_S`` fails
    the run (a watchdog wakes the wait)."""
    pong = subprocess.Popen(
        [sys.executable, "-c", PONG % (ZENOH_CONFIG_ENV, endpoint)], stdin=subprocess.PIPE
    )
    c = zenoh_base_config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", f'["{endpoint}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    sub = s.declare_subscriber("bench/pong")
    pub = s.declare_publisher("bench/ping", express=True)
    payload = b"x" * 200
    out: list[float] = []
    # the watchdog: the time of the ping in flight (0 while none is), and a stop
    in_flight = [0.0]
    done = threading.Event()

    def watchdog() -> None:
        while not done.wait(0.25):
            if in_flight[0] and time.perf_counter() - in_flight[0] > PONG_TIMEOUT_S:
                # an empty sample for this Zenoh session alone wakes the recv: no pong is empty
                s.put("bench/pong", b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
                in_flight[0] = 0.0

    guard = threading.Thread(target=watchdog, name="ping-watchdog", daemon=True)
    try:
        time.sleep(1.0)
        guard.start()
        for i in range(n + 100):
            t0 = time.perf_counter()
            in_flight[0] = t0
            pub.put(payload)
            sample = sub.recv()
            t1 = time.perf_counter()
            in_flight[0] = 0.0
            if not len(sample.payload):
                raise RuntimeError(f"bare ping-pong: no pong within {PONG_TIMEOUT_S:.0f} s")
            if i >= 100:  # warm-up
                out.append(t1 - t0)
            if gap_s > 0:
                until = time.perf_counter() + gap_s
                while time.perf_counter() < until:
                    pass
    finally:
        done.set()
        if guard.is_alive():
            guard.join()
        sub.undeclare()
        s.close()
        pong.communicate(b"", timeout=10)
    return out


@dataclass
class AgentsRun:
    # the world's per-tick round trips [s], and whether the tick carried a scan
    trips: list[float] = field(default_factory=list)
    scans: list[bool] = field(default_factory=list)
    # the world's time between holding one tick's answers and sending the next [s]
    gaps: list[float] = field(default_factory=list)
    summary: RunSummary | None = None


def agents_round_trip(endpoint: str, rt_priority: int = 0) -> AgentsRun:
    """One case4 run through both agent processes, the world in this process.
    ``rt_priority``: the agents started with ``--rt-priority`` (the caller puts the router
    and this process under it, :func:`rt_phase`)."""
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from sim.nodes.launcher import Stack, StackSpec
    from sim.nodes.world_node import WorldNode, WorldNodeConfig
    from sim.scenarios import load_scenario

    spec = StackSpec(scenario="case4", params="IV", endpoint=endpoint, rt_priority=rt_priority)
    run = AgentsRun()
    with Stack(spec) as stack:
        stack.start("drone")
        stack.start("robot")
        keys = Keys()
        with Bus(bus_config("client", [endpoint], None, None), keys, "world") as bus:
            node = WorldNode(bus, keys, load_scenario("case4"), WorldNodeConfig())
            await_, publish_state = node._await, node._publish_state
            done = [0.0]

            def timed_publish(tick: int | None, scan_due: bool, frame_due: bool) -> None:
                publish_state(tick, scan_due, frame_due)
                if tick is not None:
                    if done[0]:
                        run.gaps.append(node.burst_t0 - done[0])
                    run.scans.append(scan_due)

            def timed_await(*a: object, **k: object) -> None:
                await_(*a, **k)  # type: ignore[arg-type]
                done[0] = time.perf_counter()
                run.trips.append(done[0] - node.burst_t0)

            node._await = timed_await  # type: ignore[method-assign]
            node._publish_state = timed_publish  # type: ignore[method-assign]
            run.summary = node.run(threading.Event())
            node.close()
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=1000, help="Bare round trips per round.")
    ap.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="Rounds of (bare ping-pong, one case4 run through the agents, paced), pooled.",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help=(
            "Run the agents, the world and the router under SCHED_FIFO at N for the agents' "
            "runs (as swarmvlm up --rt-priority N does); the bare ping-pongs run as they are, "
            "and once more each round with every process at N (root or CAP_SYS_NICE)."
        ),
    )
    args = ap.parse_args()
    rt = args.rt_priority
    if rt:
        from shared.runtime import check_rt_priority

        try:
            check_rt_priority(rt)
        except (ValueError, PermissionError) as exc:
            ap.error(str(exc))
    from sim.nodes.launcher import Stack, StackSpec

    spec = StackSpec()
    bare: list[float] = []
    paced: list[float] = []
    trips: list[float] = []
    scans: list[bool] = []
    bare_rt: list[float] = []  # --rt-priority: every process of the ping-pong at it
    rows: list[tuple[float, float, float, float]] = []
    run = AgentsRun()
    with Stack(spec) as stack:
        router = stack.start("router")
        time.sleep(0.5)
        for _ in range(args.rounds):
            b = bare_ping_pong(spec.endpoint, args.pings)
            if rt:
                with rt_phase(router.pid, rt):
                    bare_rt += bare_ping_pong(spec.endpoint, args.pings)
            with rt_phase(router.pid, rt):
                run = agents_round_trip(spec.endpoint, rt_priority=rt)
            gap = statistics.median(run.gaps)
            p = bare_ping_pong(spec.endpoint, args.pings, gap_s=gap)
            rows.append((pct(b, 0.5), pct(run.trips, 0.5), pct(p, 0.5), gap))
            bare += b
            paced += p
            trips += run.trips
            scans += run.scans
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    for i, (b50, a50, p50, gap) in enumerate(rows, 1):
        print(
            f"round {i}: bare p50 {b50 * 1e6:.0f} us, agents p50 {a50 * 1e6:.0f} us "
            f"({a50 / b50:.2f}x), paced bare p50 {p50 * 1e6:.0f} us with a "
            f"{gap * 1e3:.2f} ms gap ({a50 / p50:.2f}x)"
        )
    table = [
        ("bare zenoh ping-pong (200 B), back to back", bare),
        ("bare zenoh ping-pong (200 B), paced like the world's ticks", paced),
    ]
    if bare_rt:
        table += [(f"bare ping-pong, back to back, all at SCHED_FIFO {rt}", bare_rt)]
    table += [
        ("pose -> command through both agents", trips),
        ("... ticks without a scan", [t for t, sc in zip(trips, scans, strict=True) if not sc]),
        ("... ticks with a scan", [t for t, sc in zip(trips, scans, strict=True) if sc]),
    ]
    print("| round trip (all rounds) | n | p50 us | p99 us |")
    print("|---|---|---|---|")
    for label, xs in table:
        print(f"| {label} | {len(xs)} | {pct(xs, 0.5) * 1e6:.0f} | {pct(xs, 0.99) * 1e6:.0f} |")
    print(
        f"ratio of p50s: {pct(trips, 0.5) / pct(bare, 0.5):.2f}x the back-to-back ping-pong, "
        f"{pct(trips, 0.5) / pct(paced, 0.5):.2f}x the paced one; last run success "
        f"{run.summary.success if run.summary else None}, "
        f"mean trip {statistics.mean(trips) * 1e6:.0f} us"
    )
    if bare_rt:
        print(
            f"--rt-priority {rt}: the agents, the world and the router under SCHED_FIFO for "
            f"the agents' runs; {pct(trips, 0.5) / pct(bare_rt, 0.5):.2f}x the back-to-back "
            "ping-pong with its router and both ends at the same priority"
        )


if __name__ == "__main__":
    main()
