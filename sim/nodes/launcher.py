"""``swarmvlm up``: the whole stack on one machine, as separate OS processes.

A Zenoh router on a free loopback port, the world, the drone agent and the robot
agent (and the camera when frames are asked for), each a ``swarmvlm`` sub-command
connected to the router as a client. The launcher waits for the world's outcome on
the bus, prints the same summary as ``swarmvlm sim``, and stops every process it
started: SIGTERM, then SIGKILL after a grace period. Each child also asks the kernel
to be terminated if the launcher itself dies (``shared.runtime.die_with_parent``), so no
process outlives it, even on Ctrl-C or a kill. Processes are started before the
launcher opens its own Zenoh session: nothing forks while a session's threads run.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.runtime import PARENT_ENV, RT_PRIORITY_ENV

if TYPE_CHECKING:
    from shared.bus import Latest
    from shared.messages import RunOutcome
    from shared.summary import RunSummary

logger = logging.getLogger(__name__)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# the processes on the lockstep round trip, which --rt-priority runs under SCHED_FIFO
RT_ROLES = ("router", "world", "drone", "robot")


def role_priority(role: str, priority: int) -> int:
    """The ``SCHED_FIFO`` priority a stack run with ``--rt-priority priority`` gives ``role``
    (0: the ordinary scheduler)."""
    if role == "camera":
        # below the loop: a render never holds a core against the world, the router or an
        # agent, and ordinary processes never hold one against a render the world waits for
        return max(priority - 1, 0)
    return priority if role in RT_ROLES else 0


@dataclass
class StackSpec:
    scenario: str = "case4"
    seed: int | None = None
    params: str | None = None
    timing: str = "lockstep"
    record: Path | None = None
    # stream the run to Foxglove from the world process on this port (None: off)
    live_port: int | None = None
    camera_hz: int = 0
    # start the perception service (detector backend) and the bridge; needs camera_hz > 0
    perception: bool = False
    # the service's port (0: a free one)
    perception_port: int = 0
    fleet: str = "default"
    endpoint: str = ""
    extra_env: dict[str, str] = field(default_factory=dict)
    # write each process's log lines to <log_dir>/<role>.log instead of our stderr
    log_dir: Path | None = None
    # how long the whole run may take [s, wall]
    timeout_s: float = 600.0
    # SCHED_FIFO priority of the router, the world and the agents (0: the ordinary
    # scheduler); the camera gets one below it, perception and its bridge never any
    rt_priority: int = 0
    # every process logs at DEBUG (``swarmvlm -v up``)
    verbose: bool = False


class Stack:
    """The processes of one stack; a context manager that always stops them."""

    def __init__(self, spec: StackSpec) -> None:
        self.spec = spec
        if not spec.endpoint:
            spec.endpoint = f"tcp/127.0.0.1:{free_port()}"
        if spec.perception and not spec.camera_hz:
            raise ValueError("perception needs camera frames: set camera_hz")
        if spec.perception and not spec.perception_port:
            spec.perception_port = free_port()
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: dict[str, Any] = {}
        self._state_dir = tempfile.TemporaryDirectory(prefix="swarmvlm-up-")

    def log_file(self, role: str) -> Any:
        """Where a child's log lines go: the spec's log folder, else our stderr."""
        if self.spec.log_dir is None:
            return None
        self.spec.log_dir.mkdir(parents=True, exist_ok=True)
        f = open(self.spec.log_dir / f"{role}.log", "ab")  # noqa: SIM115 - closed in stop()
        self._logs.setdefault(role, []).append(f)
        return f

    def _cmd(self, role: str, *args: str) -> list[str]:
        verbose = ["-v"] if self.spec.verbose else []
        return [sys.executable, "-m", "swarmvlm.cli", *verbose, role, *args]

    def _common(self) -> list[str]:
        return [
            "--connect",
            self.spec.endpoint,
            "--fleet",
            self.spec.fleet,
            "--timing",
            self.spec.timing,
        ]

    def start(self, role: str, argv: list[str] | None = None) -> subprocess.Popen[bytes]:
        spec = self.spec
        if argv is None:
            argv = self.argv(role)
        env = {
            # the spec's rt_priority, given as a flag where it applies, is the only one
            **{k: v for k, v in os.environ.items() if k != RT_PRIORITY_ENV},
            # the service keeps its case database in this run's own folder
            "SWARMVLM_PERCEPTION_CASES_PATH": str(Path(self._state_dir.name) / "cases.json"),
            **spec.extra_env,
            "PYTHONUNBUFFERED": "1",
            PARENT_ENV: str(os.getpid()),
        }
        # a child's stdout goes to our stderr: our stdout carries only the summary
        proc = subprocess.Popen(
            argv, env=env, stdin=subprocess.DEVNULL, stdout=sys.stderr, stderr=self.log_file(role)
        )
        self.procs[role] = proc
        logger.info("started %s (pid %d)", role, proc.pid)
        return proc

    def argv(self, role: str) -> list[str]:
        argv = self._argv(role)
        priority = role_priority(role, self.spec.rt_priority)
        if priority:
            argv += ["--rt-priority", str(priority)]
        return argv

    def _argv(self, role: str) -> list[str]:
        spec = self.spec
        if role == "router":
            return self._cmd("router", "--listen", spec.endpoint)
        if role == "world":
            args = [
                "--scenario",
                spec.scenario,
                *self._common(),
                "--camera-hz",
                str(spec.camera_hz),
            ]
            if spec.seed is not None:
                args += ["--seed", str(spec.seed)]
            if spec.record is not None:
                args += ["--record", str(spec.record)]
            if spec.live_port is not None:
                args += ["--live-port", str(spec.live_port)]
            if spec.camera_hz:
                wait = "drone,robot,camera" + (",perception" if spec.perception else "")
                args += ["--wait-for", wait]
            return self._cmd("world", *args)
        if role == "robot":
            args = self._common()
            if spec.params is not None:
                args += ["--params", spec.params]
            return self._cmd("robot", *args)
        if role == "drone":
            return self._cmd("drone", *self._common())
        if role == "camera":
            return self._cmd("camera", *self._common(), "--rate-hz", str(spec.camera_hz))
        if role == "perception":
            return self._cmd(
                "serve",
                "--backend",
                "detector",
                "--host",
                "127.0.0.1",
                "--port",
                str(spec.perception_port),
            )
        if role == "bridge":
            args = [*self._common(), "--url", self.perception_url]
            route = self._route()
            if route is not None:
                args += ["--route", route]
            return self._cmd("perception-bridge", *args)
        raise ValueError(f"unknown role {role!r}")

    def _route(self) -> str | None:
        """The scenario's start and goal as ``x0,y0,x1,y1``, for the bridge's requests."""
        from sim.scenarios import load_scenario

        try:
            sc = load_scenario(self.spec.scenario, self.spec.seed)
        except (ValueError, OSError) as exc:
            logger.warning("no route for the bridge: %s", exc)
            return None
        return f"{sc.start.x:.3f},{sc.start.y:.3f},{sc.goal.x:.3f},{sc.goal.y:.3f}"

    @property
    def perception_url(self) -> str:
        return f"http://127.0.0.1:{self.spec.perception_port}"

    def exited(self, but: tuple[str, ...] = ("world",)) -> dict[str, int]:
        """The processes (other than ``but``) that have exited, by role, with their status."""
        out = {}
        for role, proc in self.procs.items():
            code = proc.poll()
            if code is not None and role not in but:
                out[role] = code
        return out

    def start_all(self) -> None:
        self.start("router")
        if self.spec.perception:
            self.start("perception")  # first: it takes the longest to load
        roles = ["world", "drone", "robot"] + (["camera"] if self.spec.camera_hz else [])
        roles += ["bridge"] if self.spec.perception else []
        for role in roles:
            self.start(role)

    def stop(self, role: str, grace_s: float = 2.0) -> int | None:
        proc = self.procs.pop(role, None)
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                logger.warning("%s (pid %d) ignored SIGTERM; killing it", role, proc.pid)
                proc.kill()
                proc.wait(5.0)
        return proc.returncode

    def kill(self, role: str) -> None:
        """Kill a process outright (a fault test's crashed board)."""
        proc = self.procs.pop(role)
        proc.kill()
        proc.wait(5.0)

    def stop_all(self) -> None:
        # agents and world first, the router last
        for role in [r for r in list(self.procs) if r != "router"] + ["router"]:
            self.stop(role)
        for files in self._logs.values():
            for f in files:
                f.close()
        self._logs.clear()
        self._state_dir.cleanup()

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def run_stack(spec: StackSpec, stop: threading.Event | None = None) -> RunSummary | None:
    """Start the stack, wait for the run's outcome, stop everything; the summary."""
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from shared.messages import RunOutcome

    stop = stop or threading.Event()
    keys = Keys(spec.fleet)
    wall0 = time.perf_counter()
    with Stack(spec) as stack:
        stack.start_all()
        with Bus(bus_config("client", [spec.endpoint], None, None), keys, "up") as bus:
            outcome = bus.latest(keys.outcome, RunOutcome)
            deadline = time.monotonic() + spec.timeout_s
            deaths = DeathWatch(stack)
            msg = await_outcome(
                outcome, lambda: stack.procs.get("world"), stop, deadline, on_poll=deaths.check
            )
            deaths.check()
            if msg is None:
                return None
            summary = msg.summary.model_copy()
            summary.stack_wall_time_s = round(time.perf_counter() - wall0, 3)
            summary.failed_processes = dict(deaths.seen)
            summary.router_losses = bus.router.losses if bus.router is not None else 0
            return summary


class DeathWatch:
    """The stack's processes that exit while the run goes on, each logged once as it is seen
    (the world exits at the end by design and is not counted)."""

    def __init__(self, stack: Stack) -> None:
        self.stack = stack
        self.seen: dict[str, int] = {}

    def check(self) -> None:
        for role, code in self.stack.exited().items():
            if role not in self.seen:
                self.seen[role] = code
                logger.error(
                    "%s exited during the run with status %d; the run goes on without it",
                    role,
                    code,
                )


# how long the outcome may still take to arrive once the world has exited [s]: the world puts
# it just before it exits, and on a busy machine (real-time processes holding the cores while
# the launcher's own threads wait their turn) the message can come after the exit is seen
OUTCOME_GRACE_S = 3.0


def await_outcome(
    outcome: Latest[RunOutcome],
    world: Callable[[], subprocess.Popen[bytes] | None],
    stop: threading.Event,
    deadline: float,
    grace_s: float = OUTCOME_GRACE_S,
    on_poll: Callable[[], None] | None = None,
) -> RunOutcome | None:
    """The run's outcome from ``outcome``, or None with the reason logged: ``stop`` set,
    ``deadline`` (``time.monotonic()``) passed, or the world process (``world()``) gone and no
    outcome within ``grace_s`` after. ``on_poll`` is called on every turn of the wait."""
    while not stop.is_set() and time.monotonic() < deadline:
        msg = outcome.wait(timeout=0.2)
        if msg is not None:
            return msg
        if on_poll is not None:
            on_poll()
        proc = world()
        if proc is not None and proc.poll() is not None:
            msg = outcome.wait(timeout=grace_s)
            if msg is None:
                logger.error("the world exited (code %s) without an outcome", proc.returncode)
            return msg
    logger.error("no outcome (stopped or timed out)")
    return None
