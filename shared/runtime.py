"""What every SwarmVLM process shares at run time: its name in the logs, clean
shutdown on SIGINT/SIGTERM, the timing mode, and an optional real-time priority.

    stop = threading.Event()
    install_signal_handlers(stop)      # SIGINT, SIGTERM -> stop.set()
    setup_logging("robot")             # "... [robot] INFO agents.robot.node: ..."
    set_rt_priority(10)                # SCHED_FIFO 10, before the bus opens its threads
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
from types import FrameType
from typing import Literal, NoReturn

Timing = Literal["lockstep", "realtime"]
TIMINGS: tuple[str, ...] = ("lockstep", "realtime")


def fail(message: str) -> NoReturn:
    """A command-line error: one line ``error: ...`` on stderr, exit code 2."""
    import typer

    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def setup_logging(role: str, verbose: bool = False) -> None:
    """Configure logging once for a process; every line carries the process's role."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        logging.Formatter(f"%(asctime)s [{role}] %(levelname)s %(name)s: %(message)s")
    )
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    logging.getLogger(__name__).debug("logging at DEBUG")


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``; a second one exits at once."""

    def handler(signum: int, frame: FrameType | None) -> None:
        if stop.is_set():
            raise SystemExit(128 + signum)
        logging.getLogger(__name__).info("signal %d: shutting down", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def check_timing(timing: str) -> Timing:
    if timing not in TIMINGS:
        raise ValueError(f"--timing must be lockstep or realtime, got {timing!r}")
    return timing  # type: ignore[return-value]


def is_stale(
    timing: Timing, msg_t: float, now_t: float, age_s: float | None, limit_s: float
) -> bool:
    """docs/DESIGN.md, "Timing": in lockstep staleness is judged on sim time (the message's
    stamp against now), in realtime on the time since the message was received, so clock
    skew between boards does not matter."""
    if timing == "lockstep":
        return now_t - msg_t > limit_s
    return age_s is None or age_s > limit_s


# --rt-priority of a router, world, agent or camera process, from the environment
RT_PRIORITY_ENV = "SWARMVLM_RT_PRIORITY"


def set_rt_priority(priority: int) -> bool:
    """Run the calling thread, and every thread it starts afterwards (Zenoh's among them,
    so call this before the bus opens), under ``SCHED_FIFO`` at ``priority`` (1-99; 0
    leaves the scheduling as it is). A woken thread then takes a core from any ordinary
    process at once instead of waiting for the scheduler's turn, which is what shortens the
    lockstep round trip on a machine with fewer cores than busy processes (docs/BENCHMARKS.md,
    "Bus overhead"). Returns whether a priority was set.

    Raises ``ValueError`` for a priority out of range, ``PermissionError`` when the kernel
    refuses (it takes ``CAP_SYS_NICE``, which root has outside a container that drops it, or
    an ``rtprio`` limit of at least ``priority``), each with a message that says what to do."""
    if priority == 0:
        return False
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    if not 1 <= priority <= top:
        raise ValueError(f"--rt-priority must be 0 (off) or 1-{top}, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise PermissionError(
            f"--rt-priority {priority}: the kernel refused SCHED_FIFO; it takes CAP_SYS_NICE "
            "(root has it, except in a container without cap_add SYS_NICE) or an rtprio limit "
            f"of at least {priority} (ulimit -r, /etc/security/limits.conf); or run with "
            "--rt-priority 0"
        ) from None
    return True


def check_rt_priority(priority: int) -> None:
    """Raise what :func:`set_rt_priority` would, without changing this process: the
    priority is tried on a thread of its own, which then ends (a launcher's check before it
    starts processes that will ask for it)."""
    errors: list[Exception] = []

    def attempt() -> None:
        try:
            set_rt_priority(priority)
        except (ValueError, PermissionError) as exc:
            errors.append(exc)

    probe = threading.Thread(target=attempt, name="rt-priority-check")
    probe.start()
    probe.join()
    if errors:
        raise errors[0]


# set by a launcher for the processes it starts
PARENT_ENV = "SWARMVLM_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """If a launcher started us (``SWARMVLM_PARENT_PID``), ask the kernel for SIGTERM
    when it dies (Linux ``PR_SET_PDEATHSIG``), so no process outlives ``swarmvlm up``
    even when it is killed outright. Done here rather than between fork and exec, so
    the launcher can start processes safely while its own threads run."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != parent:  # the launcher died before we asked
        raise SystemExit(1)
