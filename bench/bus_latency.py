"""Bus overhead: the pose-to-command round trip through the agents, against a bare
zenoh-python ping-pong through the same router, side by side in one run.

    .venv/bin/python bench/bus_latency.py [--pings 1000] [--rounds 3] [--rt-priority N] [--pin]
        [--trace]

The round trip is what the world waits for each lockstep tick: from the moment the
tick's message starts to go out (both poses, the lidar scan on scan ticks, the clock, in one
``WorldTick``), to holding both agents' answers (the drone's setpoint and the
robot's command), with the real drone and robot agent processes computing in between
(replica case4, the whole run). The baseline is zenoh-python's own ``z_ping``/``z_pong``:
a second process echoing 200-byte payloads from its subscriber's callback, and this one
taking each pong off its subscriber's channel with a blocking ``recv``, through the same
router on the same machine, with the same publisher settings as the project's bus (express,
no batching), measured two ways:

- back to back: the next ping as soon as the pong is in (the issue's baseline);
- paced: between pings the pinging process computes for as long as the world does between
  its ticks in the agents' run just before (the median gap, physics and bookkeeping), so
  the echoing process sleeps between pings as the agents do. On a virtual machine a process
  that has slept runs its first tens of microseconds from cold caches, so this is the
  like-for-like baseline of a lockstep loop.

Each round runs the three in turn (back-to-back, agents, paced), and the rounds are pooled.
``--pm-qos`` holds a CPU wake-up latency request of 0 µs (``/dev/cpu_dma_latency``, root
only) for the whole run, bare ping-pongs and agents alike: idle cores then poll instead of
halting, which shows how much of each round trip is the machine waking its cores.
``--rt-priority N`` runs the agents' runs as ``swarmvlm up --rt-priority N`` would: both
agents, the world (this process, every thread of it) and the router under ``SCHED_FIFO`` at
``N``. The router and this process go back to the ordinary scheduler for the bare ping-pongs,
which are faster so (the stricter baseline); each round also runs one more back-to-back
ping-pong with the router and both its ends at ``N``, printed beside it.
``--trace`` records the bus's events in every process (``shared.trace``) and prints where
the round trip's time goes, hop by hop along each agent's path, for ticks with and without a
scan, and how often each agent was the last to answer. ``--floor`` adds to each round a run
with the robot agent replaced by a process that computes nothing: it takes each tick off the
bus with the project's own code and answers it with a zero command at once (the drone agent
stays real), which is what the world, the bus and the drone cost before the robot's control
period adds anything; and a run with the drone agent replaced too, by a process that answers
each tick with a setpoint at its own pose: what the world and the bus cost with two answers
and no control at all.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import math
import os
import platform
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.bus import ENV_PREFIX  # noqa: E402

PONG = textwrap.dedent("""
    import os, sys, time, zenoh
    conf = os.environ.get(%r)  # the run's Zenoh config file, as the stack's processes read it
    c = zenoh.Config.from_file(conf) if conf else zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", '["%s"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    pub = s.declare_publisher("bench/pong", express=%s)
    sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload))
    sys.stdin.read()
    s.close()
""")


# an agent's stand-in for --floor (argv: endpoint, role, rt priority): the project's bus and
# messages, no control at all. The robot answers each tick with a zero command; the drone with a
# setpoint at its own pose, and no plan.
ECHO_AGENT = textwrap.dedent("""
    import signal, sys, threading
    sys.path.insert(0, %r)
    from shared.runtime import set_rt_priority
    set_rt_priority(int(sys.argv[3]))  # the real agents' --rt-priority, before the bus opens
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from shared.messages import DroneSetpoint, RobotCommand
    endpoint, role = sys.argv[1], sys.argv[2]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    keys = Keys()
    with Bus(bus_config("client", [endpoint], None, None), keys, role) as bus:
        world = bus.world_inputs(direct=True)
        bus.token(role, keys.drone_id if role == "drone" else keys.robot_id)
        while world.ticks.receive(stop):
            clk = world.clock.drain()[-1]
            if role == "drone":
                bus.publish(keys.drone_setpoint, DroneSetpoint(
                    t=clk.t, tick=clk.tick, position=world.drone_pose.get().position,
                    velocity=(0.0, 0.0, 0.0), yaw=0.0))
            else:
                bus.publish(keys.robot_cmd, RobotCommand(
                    t=clk.t, tick=clk.tick, v=0.0, omega=0.0, wheel_left=0.0, wheel_right=0.0,
                    x_ref=(0.0, 0.0), delta=(0.0, 0.0), dx=(0.0, 0.0)))
""")


# set (to the folder) when --trace made its trace folder itself, and so removes it at exit
TRACE_OWNED_ENV = "SWARMVLM_BENCH_TRACE_OWNED"


def remove_trace_dir(path: Path) -> None:
    """Remove --trace's own folder, with this process's marks unwritten."""
    from shared import trace

    trace.discard()
    shutil.rmtree(path, ignore_errors=True)


# the variable every process of the stack reads its Zenoh config file from
ZENOH_CONFIG_ENV = ENV_PREFIX + "CONFIG"
# --lowlatency: Zenoh's low-latency unicast transport (it needs QoS off)
LOWLATENCY_JSON5 = "{transport: {unicast: {lowlatency: true, qos: {enabled: false}}}}\n"


def zenoh_base_config() -> zenoh.Config:
    """A bare ping-pong session's config before its own settings: the run's Zenoh config file
    (``ZENOH_CONFIG_ENV``), which the stack's processes start from too."""
    conf = os.environ.get(ZENOH_CONFIG_ENV)
    return zenoh.Config.from_file(conf) if conf else zenoh.Config()


@contextlib.contextmanager
def cpu_latency_request(on: bool) -> Iterator[bool]:
    """While open, ask the kernel for 0 µs CPU wake-up latency (PM QoS); yields whether it
    holds (False when not asked, or when ``/dev/cpu_dma_latency`` cannot be opened)."""
    if not on:
        yield False
        return
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
    except OSError as exc:
        print(f"--pm-qos: no latency request ({exc}); measuring without it", flush=True)
        yield False
        return
    try:
        os.write(fd, struct.pack("i", 0))
        yield True
    finally:
        os.close(fd)  # closing the file withdraws the request


# a bare ping whose pong takes longer than this fails the run [s]
PONG_TIMEOUT_S = 2.0

# --pin: the router and the robot agent on one CPU, the world and the drone agent on the other
ROUTER_CPU, WORLD_CPU = 1, 0


@contextlib.contextmanager
def restore_affinity(cpus: set[int]) -> Iterator[None]:
    """Give the calling thread back ``cpus`` on the way out."""
    try:
        yield
    finally:
        os.sched_setaffinity(0, cpus)


def pin_process(pid: int, cpus: set[int]) -> int:
    """Every thread of process ``pid`` onto ``cpus`` (threads it starts later inherit it from
    theirs); returns how many threads were moved."""
    tids = os.listdir(f"/proc/{pid}/task")
    for tid in tids:
        os.sched_setaffinity(int(tid), cpus)
    return len(tids)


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


def bare_ping_pong(
    endpoint: str, n: int, express: bool = True, gap_s: float = 0.0, event: bool = False
) -> list[float]:
    """Round trips [s] of ``n`` pings (after 100 of warm-up); ``gap_s``: between a pong and
    the next ping this process computes (spins) that long.

    The pinger is zenoh-python's own ``z_ping``: the pong is taken off the subscriber's
    default channel with a blocking ``recv`` on this thread, as the agents take their ticks
    (``shared.bus.DirectChannel``). ``event``: instead, a callback sets an event that this
    thread waits on (this benchmark's pinger until the eighth session), one hand-over more
    (``--compare-pinger``). A pong that does not come within ``PONG_TIMEOUT_S`` fails the run
    (a watchdog wakes the wait)."""
    pong = subprocess.Popen(
        [sys.executable, "-c", PONG % (ZENOH_CONFIG_ENV, endpoint, express)], stdin=subprocess.PIPE
    )
    c = zenoh_base_config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", f'["{endpoint}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    # event: the callback keeps the pong and sets ``got``; else ``recv`` takes it off the channel
    got = threading.Event()
    last: list[zenoh.Sample] = []
    recv: Callable[[], zenoh.Sample] | None = None
    if event:

        def on_pong(sample: zenoh.Sample) -> None:
            last[:] = [sample]
            got.set()

        sub: zenoh.Subscriber[Any] = s.declare_subscriber("bench/pong", on_pong)
    else:
        channel = s.declare_subscriber("bench/pong")
        sub, recv = channel, channel.recv
    pub = s.declare_publisher("bench/ping", express=express)
    payload = b"x" * 200
    out: list[float] = []
    # the watchdog: the time of the ping in flight (0 while none is), and a stop
    in_flight = [0.0]
    done = threading.Event()

    def watchdog() -> None:
        while not done.wait(0.25):
            if in_flight[0] and time.perf_counter() - in_flight[0] > PONG_TIMEOUT_S:
                # an empty sample for this session alone wakes the recv: no pong is empty
                s.put("bench/pong", b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
                in_flight[0] = 0.0

    guard = threading.Thread(target=watchdog, name="ping-watchdog", daemon=True)
    try:
        time.sleep(1.0)
        guard.start()
        for i in range(n + 100):
            t0 = time.perf_counter()
            in_flight[0] = t0
            if recv is not None:
                pub.put(payload)
                sample = recv()
            else:
                got.clear()
                pub.put(payload)
                got.wait()
                sample = last[0]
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
    summary: dict[str, object] = field(default_factory=dict)


def agents_round_trip(
    endpoint: str,
    pin: bool = False,
    echo_robot: bool = False,
    echo_drone: bool = False,
    rt_priority: int = 0,
) -> AgentsRun:
    """One case4 run through both agent processes, the world in this process. ``pin``: the
    robot agent on ``ROUTER_CPU`` (with the router, which ``main`` pins), the drone agent and
    this thread (the world) on ``WORLD_CPU``.
    ``echo_robot``, ``echo_drone``: that agent replaced by :data:`ECHO_AGENT` (with the robot's
    stand-in the robot stands still, and the run goes on to the scenario's time limit).
    ``rt_priority``: the agents started with ``--rt-priority`` (the caller puts the router
    and this process under it, :func:`rt_phase`)."""
    from shared import trace
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from sim.launcher import Stack, StackSpec
    from sim.scenario import load_scenario
    from sim.world_node import WorldNode, WorldNodeConfig

    spec = StackSpec(scenario="case4", params="IV", endpoint=endpoint, rt_priority=rt_priority)
    run = AgentsRun()
    with Stack(spec) as stack:
        root = str(Path(__file__).resolve().parents[1])
        echo_argv = [sys.executable, "-c", ECHO_AGENT % root, endpoint]
        drone = stack.start(
            "drone",
            echo_argv + ["drone", str(rt_priority)] if echo_drone else None,
        )
        robot = stack.start(
            "robot",
            echo_argv + ["robot", str(rt_priority)] if echo_robot else None,
        )
        # the world's thread: this one, given back its CPUs after the run
        cpus = os.sched_getaffinity(0)
        if pin:
            os.sched_setaffinity(robot.pid, {ROUTER_CPU})
            os.sched_setaffinity(drone.pid, {WORLD_CPU})
            os.sched_setaffinity(0, {WORLD_CPU})
        keys = Keys()
        with (
            restore_affinity(cpus),
            Bus(bus_config("client", [endpoint], None, None), keys, "world") as bus,
        ):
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
                trace.mark("answers in")
                run.trips.append(done[0] - node.burst_t0)

            node._await = timed_await  # type: ignore[method-assign]
            node._publish_state = timed_publish  # type: ignore[method-assign]
            run.summary = node.run(threading.Event()) or {}
            node.close()
    return run


def agent_hops(agent: str, law: str, key: str, answer: str) -> list[tuple[str, str, str]]:
    """``agent``'s hops from the world's sending the tick to its own answer (on ``key``) sent:
    (label, from event, to event)."""
    a = f"{agent}: "
    return [
        (f"{a}tick in transit, world -> router -> {agent}", "world: sent tick", a + "rx tick"),
        (f"{agent} decodes and stores the tick", a + "rx tick", a + "stored tick"),
        (f"{a}from the stored tick to its control law", a + "stored tick", a + "control in"),
        (f"{agent}'s control law ({law})", a + "control in", a + "control out"),
        (f"{a}from its control law to its put", a + "control out", a + f"put {key}"),
        (f"{agent} encodes and puts the {answer}", a + f"put {key}", a + f"sent {key}"),
    ]


# each agent's path through a tick, from the trace: (label, from event, to event); events are
# "process: mark", the first of each in the tick's window. The world takes the drone's setpoint
# before the robot's command (WorldNode._await), so the command's last hop includes any wait
# behind the setpoint; the setpoint's is its transit alone.
HOPS = [
    ("world encodes and puts the tick", "world: put tick", "world: sent tick"),
    *agent_hops("robot", "RobotAgent.tick", "cmd", "command"),
    (
        "command to the world's loop (transit, and any wait behind the setpoint)",
        "robot: sent cmd",
        "world: rx cmd",
    ),
    ("world decodes and stores the command", "world: rx cmd", "world: stored cmd"),
    ("world's barrier sees it", "world: stored cmd", "world: answers in"),
    *agent_hops("drone", "DroneAgent.tick", "setpoint", "setpoint"),
    ("setpoint in transit, drone -> router -> world", "drone: sent setpoint", "world: rx setpoint"),
    ("world decodes and stores the setpoint", "world: rx setpoint", "world: stored setpoint"),
]

# the robot's answer went out after the drone's: the robot was the last to answer
LAST_TO_ANSWER = ("drone: sent setpoint", "robot: sent cmd")


# pairs of events whose distance apart, either way round, tells how evenly the router's
# fan-out and the world's taking of the two answers go: (label, event, event)
SPREADS = [
    ("the tick reaches one agent after the other", "drone: rx tick", "robot: rx tick"),
    ("the world takes the two answers apart", "world: rx setpoint", "world: rx cmd"),
]


# the traced ticks of a run: each one's first time [ns] of every "process: mark", and its scan
Ticks = list[tuple[dict[str, int], bool]]


def _tick_marks(trace_dir: Path, scans: list[bool]) -> Ticks:
    """Each traced tick of the last run: the first time [ns] of each "process: mark" in its
    window (from the world's put to its barrier), and whether it carried a scan."""
    from shared import trace

    marks = [
        (t, f"{proc}: {event}")
        for proc, rows in trace.read_dir(trace_dir).items()
        for t, event in rows
    ]
    marks += [(t, f"world: {event}") for t, event in trace.events()]
    marks.sort()
    ticks: list[dict[str, int]] = []
    current: dict[str, int] | None = None
    for t, name in marks:
        if name == "world: put tick":
            current = {name: t}
            ticks.append(current)
        elif current is not None:
            current.setdefault(name, t)
            if name == "world: answers in":
                current = None
    # the world's trace holds every round's ticks; the files only this round's processes
    ticks = [tk for tk in ticks if "robot: rx tick" in tk][-len(scans) :]
    return list(zip(ticks, scans[-len(ticks) :], strict=False))


def breakdown(ticks: Ticks) -> list[tuple[str, float, float]]:
    """Median [us] of each hop of ``HOPS`` over the traced ticks, without and with a scan."""
    rows = []
    for label, a, b in HOPS:
        cols = []
        for with_scan in (False, True):
            xs = [
                (tk[b] - tk[a]) / 1e3 for tk, sc in ticks if sc == with_scan and a in tk and b in tk
            ]
            cols.append(statistics.median(xs) if xs else float("nan"))
        rows.append((label, cols[0], cols[1]))
    return rows


def robot_last(ticks: Ticks) -> tuple[float, float]:
    """The share of traced ticks, without and with a scan, whose robot command was sent after
    the drone's setpoint (both marks in one machine's monotonic clock)."""
    a, b = LAST_TO_ANSWER
    shares = []
    for with_scan in (False, True):
        xs = [tk[b] > tk[a] for tk, sc in ticks if sc == with_scan and a in tk and b in tk]
        shares.append(sum(xs) / len(xs) if xs else math.nan)
    return shares[0], shares[1]


def spreads(ticks: Ticks) -> list[tuple[str, float, float]]:
    """p50 and p90 [us] over all traced ticks of how far apart each pair of ``SPREADS`` is."""
    rows = []
    for label, a, b in SPREADS:
        xs = [abs(tk[b] - tk[a]) / 1e3 for tk, _ in ticks if a in tk and b in tk]
        rows.append((label, pct(xs, 0.5), pct(xs, 0.9)) if xs else (label, math.nan, math.nan))
    return rows


def compare_bare(
    pings: int, rounds: int, variants: dict[str, dict[str, bool]]
) -> dict[str, list[float]]:
    """Bare ping-pongs alone through one router: each round runs every variant (keyword
    arguments of :func:`bare_ping_pong`, by name), in an order that turns round each round;
    prints and returns each variant's round trips [s], pooled over the rounds."""
    from sim.launcher import Stack, StackSpec

    spec = StackSpec()
    names = list(variants)
    pooled: dict[str, list[float]] = {name: [] for name in names}
    with Stack(spec) as stack:
        stack.start("router")
        time.sleep(0.5)
        for r in range(rounds):
            for name in names if r % 2 == 0 else names[::-1]:
                pooled[name] += bare_ping_pong(spec.endpoint, pings, **variants[name])
    for name, xs in pooled.items():
        print(
            f"{name}: p50 {pct(xs, 0.5) * 1e6:.0f} us, p99 {pct(xs, 0.99) * 1e6:.0f} us "
            f"({len(xs)} pings, {rounds} alternating rounds)"
        )
    return pooled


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
        help="Only the bare ping-pong, with and without express publishers (--rounds of each).",
    )
    ap.add_argument(
        "--compare-pinger",
        action="store_true",
        help=(
            "Only the bare ping-pong, its pinger taking the pong off the subscriber's channel "
            "(zenoh-python's z_ping, the baseline) and from a callback setting an event."
        ),
    )
    ap.add_argument(
        "--pin",
        action="store_true",
        help=(
            "Pin the router and the robot agent to CPU 1, the world and the drone agent to "
            "CPU 0 (the router for the whole run: the bare ping-pongs go through it pinned)."
        ),
    )
    ap.add_argument(
        "--lowlatency",
        action="store_true",
        help="Zenoh's low-latency unicast transport (QoS off) for every session of the run.",
    )
    ap.add_argument(
        "--floor",
        action="store_true",
        help=(
            "Also run each round with a robot that answers every tick at once, computing "
            "nothing, and with both agents replaced so."
        ),
    )
    ap.add_argument(
        "--pm-qos",
        action="store_true",
        help="Hold a 0 us CPU wake-up latency request (root) for the whole run.",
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
    ap.add_argument(
        "--trace",
        action="store_true",
        help="Trace the bus in every process and print the round trip hop by hop.",
    )
    args = ap.parse_args()
    if args.rt_priority:
        from shared.runtime import check_rt_priority

        try:
            check_rt_priority(args.rt_priority)
        except (ValueError, PermissionError) as exc:
            ap.error(str(exc))
    if args.compare_express:
        compare_bare(
            args.pings,
            args.rounds,
            {"express=False": {"express": False}, "express=True": {"express": True}},
        )
        return
    if args.compare_pinger:
        recv_name, event_name = "recv on the channel (z_ping)", "callback + event"
        pooled = compare_bare(
            args.pings, args.rounds, {recv_name: {"event": False}, event_name: {"event": True}}
        )
        ratio = pct(pooled[event_name], 0.5) / pct(pooled[recv_name], 0.5)
        print(f"callback + event / recv: {ratio:.2f}x")
        return
    from sim.launcher import Stack, StackSpec

    trace_dir: Path | None = None
    if args.trace:
        from shared import trace

        if not trace.enabled():
            # the bus reads the variable at import: start again with it set, in a folder of
            # this run's own
            tmp = tempfile.mkdtemp(prefix="swarmvlm-trace-")
            os.environ[trace.ENV] = os.environ[TRACE_OWNED_ENV] = tmp
            os.execv(sys.executable, [sys.executable, *sys.argv])
        trace_dir = Path(os.environ[trace.ENV])
        if os.environ.pop(TRACE_OWNED_ENV, None) == str(trace_dir):
            # the run's own folder goes at exit, however the run ends. atexit runs this before
            # shared.trace writes this process's marks (registered earlier, at its import),
            # which it stops: else they would make the folder again
            atexit.register(remove_trace_dir, trace_dir)
        else:
            print(f"--trace: the trace files stay in {trace_dir}", flush=True)
    spec = StackSpec()
    bare: list[float] = []
    paced: list[float] = []
    trips: list[float] = []
    scans: list[bool] = []
    floor: list[float] = []
    floor_scans: list[bool] = []
    bare_floor: list[float] = []
    bare_rt: list[float] = []  # --rt-priority: every process of the ping-pong at it
    rows: list[tuple[float, float, float, float]] = []
    run = AgentsRun()
    run_files = contextlib.ExitStack()  # what the run writes for itself, removed after it
    if args.lowlatency:
        # every process of the run reads it: the router, the agents, this one's world and the
        # bare ping-pong's two ends
        conf_dir = run_files.enter_context(tempfile.TemporaryDirectory(prefix="swarmvlm-zenoh-"))
        conf = Path(conf_dir) / "lowlatency.json5"
        conf.write_text(LOWLATENCY_JSON5)
        os.environ[ZENOH_CONFIG_ENV] = str(conf)
    with run_files, cpu_latency_request(args.pm_qos) as qos, Stack(spec) as stack:
        router = stack.start("router")
        time.sleep(0.5)
        if args.pin:
            print(
                f"--pin: {pin_process(router.pid, {ROUTER_CPU})} router threads on CPU "
                f"{ROUTER_CPU}",
                flush=True,
            )
        # alternate the three, so that a slow spell of the machine falls on all alike
        rt = args.rt_priority
        for _ in range(args.rounds):
            b = bare_ping_pong(spec.endpoint, args.pings)
            if rt:
                with rt_phase(router.pid, rt):
                    bare_rt += bare_ping_pong(spec.endpoint, args.pings)
            if args.floor:
                with rt_phase(router.pid, rt):
                    echo = agents_round_trip(
                        spec.endpoint, args.pin, echo_robot=True, rt_priority=rt
                    )
                floor += echo.trips
                floor_scans += echo.scans
                with rt_phase(router.pid, rt):
                    both = agents_round_trip(
                        spec.endpoint, args.pin, echo_robot=True, echo_drone=True, rt_priority=rt
                    )
                bare_floor += both.trips
                print(
                    f"robot computing nothing: p50 {pct(echo.trips, 0.5) * 1e6:.0f} us "
                    f"({pct(echo.trips, 0.5) / pct(b, 0.5):.2f}x this round's back-to-back); "
                    f"neither agent computing: {pct(both.trips, 0.5) * 1e6:.0f} us "
                    f"({pct(both.trips, 0.5) / pct(b, 0.5):.2f}x)",
                    flush=True,
                )
            with rt_phase(router.pid, rt):
                run = agents_round_trip(spec.endpoint, args.pin, rt_priority=rt)
            gap = statistics.median(run.gaps)
            p = bare_ping_pong(spec.endpoint, args.pings, gap_s=gap)
            rows.append((pct(b, 0.5), pct(run.trips, 0.5), pct(p, 0.5), gap))
            bare += b
            paced += p
            trips += run.trips
            scans += run.scans
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    if args.pm_qos:
        print(f"CPU wake-up latency request of 0 us held for the whole run: {qos}")
    if args.lowlatency:
        print("Zenoh low-latency transport (QoS off) in every session, bare ping-pongs included")
    for i, (b50, a50, p50, gap) in enumerate(rows, 1):
        print(
            f"round {i}: bare p50 {b50 * 1e6:.0f} us, agents p50 {a50 * 1e6:.0f} us "
            f"({a50 / b50:.2f}x), paced bare p50 {p50 * 1e6:.0f} us with a "
            f"{gap * 1e3:.2f} ms gap ({a50 / p50:.2f}x)"
        )
    no_scan = [t for t, sc in zip(trips, scans, strict=True) if not sc]
    with_scan = [t for t, sc in zip(trips, scans, strict=True) if sc]
    table = [
        ("bare zenoh ping-pong (200 B), back to back", bare),
        ("bare zenoh ping-pong (200 B), paced like the world's ticks", paced),
    ]
    if bare_rt:
        table += [(f"bare ping-pong, back to back, all at SCHED_FIFO {args.rt_priority}", bare_rt)]
    table += [
        ("pose -> command through both agents", trips),
        ("... ticks without a scan", no_scan),
        ("... ticks with a scan", with_scan),
    ]
    if floor:
        table += [
            ("pose -> command, the robot computing nothing (--floor)", floor),
            (
                "... ticks without a scan",
                [t for t, sc in zip(floor, floor_scans, strict=True) if not sc],
            ),
            ("pose -> answers, neither agent computing (--floor)", bare_floor),
        ]
    print("| round trip (all rounds) | n | p50 us | p99 us |")
    print("|---|---|---|---|")
    for label, xs in table:
        print(f"| {label} | {len(xs)} | {pct(xs, 0.5) * 1e6:.0f} | {pct(xs, 0.99) * 1e6:.0f} |")
    print(
        f"ratio of p50s: {pct(trips, 0.5) / pct(bare, 0.5):.2f}x the back-to-back ping-pong, "
        f"{pct(trips, 0.5) / pct(paced, 0.5):.2f}x the paced one; last run success "
        f"{run.summary.get('success')}, mean trip {statistics.mean(trips) * 1e6:.0f} us"
    )
    if bare_rt:
        print(
            f"--rt-priority {args.rt_priority}: the agents, the world and the router under "
            f"SCHED_FIFO for the agents' runs; {pct(trips, 0.5) / pct(bare_rt, 0.5):.2f}x the "
            "back-to-back ping-pong with its router and both ends at the same priority"
        )
    if floor:
        print(
            f"the robot computing nothing: {pct(floor, 0.5) / pct(bare, 0.5):.2f}x the "
            f"back-to-back ping-pong, {pct(floor, 0.5) / pct(paced, 0.5):.2f}x the paced one; "
            f"neither agent computing: {pct(bare_floor, 0.5) / pct(bare, 0.5):.2f}x and "
            f"{pct(bare_floor, 0.5) / pct(paced, 0.5):.2f}x"
        )
    if trace_dir is not None:
        print("\nwhere the time goes (last round, median us per tick):")
        print("| hop | no scan | scan |")
        print("|---|---|---|")
        ticks = _tick_marks(trace_dir, run.scans)
        for label, no, yes in breakdown(ticks):
            print(f"| {label} | {no:.0f} | {yes:.0f} |")
        no, yes = robot_last(ticks)
        print(
            f"\nthe robot answered after the drone (its command sent after the setpoint) on "
            f"{no:.0%} of the ticks without a scan and {yes:.0%} of those with one"
        )
        print("\nhow evenly the two agents go (last round, us per tick, either way round):")
        print("| between | p50 | p90 |")
        print("|---|---|---|")
        for label, p50, p90 in spreads(ticks):
            print(f"| {label} | {p50:.0f} | {p90:.0f} |")


if __name__ == "__main__":
    main()
