"""What every ``swarmvlm`` sub-command shares: the common options, the one bus-options
helper, the one logging set-up (which honours ``-v``), clear failures, and the summary
printout.

Every sub-command imports what it needs when it runs, so ``swarmvlm --help`` and the
agents' sub-commands work where only a role's extra is installed (no PyBullet, no PyTorch).
Results go to stdout, logs to stderr.
"""

from __future__ import annotations

import functools
import inspect
import logging
import threading
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, NoReturn

import typer

from shared.runtime import RT_PRIORITY_ENV
from shared.runtime import fail as _runtime_fail

logger = logging.getLogger("swarmvlm")

# ----------------------------------------------------------------- logging


class _LogState:
    """Whether ``-v`` was given: set once by the top-level callback, read by every set-up."""

    verbose: bool = False


def set_verbose(verbose: bool) -> None:
    _LogState.verbose = verbose


def is_verbose() -> bool:
    return _LogState.verbose


def setup_logging(role: str) -> None:
    """Configure logging for this process, once: every line carries ``role``; DEBUG with ``-v``."""
    from shared.runtime import setup_logging as configure

    configure(role, verbose=_LogState.verbose)


def fail(message: str) -> NoReturn:
    """One clear error line on stderr and exit status 2."""
    _runtime_fail(message)


# ----------------------------------------------------------------- options

ScenarioOpt = Annotated[
    str,
    typer.Option(
        "--scenario",
        "-s",
        help="case1..case6 (docs/DESIGN.md, Scenarios) or a path to a scenario YAML file.",
    ),
]
SeedOpt = Annotated[
    int | None,
    typer.Option(
        "--seed", help="Draw a random layout of the scenario's family; same seed, same layout."
    ),
]
ParamsOpt = Annotated[
    str | None,
    typer.Option(
        "--params",
        help="Pin impedance parameters to a case of Table I (I..VI); "
        "default: the scenario family's own row (oracle).",
    ),
]
LivePortOpt = Annotated[
    int,
    typer.Option("--live-port", help="Port of the live view's WebSocket server (with --live)."),
]
LiveOpt = Annotated[
    bool,
    typer.Option(
        "--live",
        help="Stream the run to Foxglove (ws://127.0.0.1:<live-port>) while it goes on.",
    ),
]
TimingOpt = Annotated[
    str,
    typer.Option(
        "--timing",
        envvar="SWARMVLM_TIMING",
        help="lockstep (deterministic, the world waits for every agent) or realtime (wall clock).",
    ),
]
RtPriorityOpt = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        envvar=RT_PRIORITY_ENV,
        help="Run under SCHED_FIFO at this priority, 1-99 (0: the ordinary scheduler). "
        "Needs root, CAP_SYS_NICE or an rtprio limit.",
    ),
]


def load_scenario_or_fail(scenario: str, seed: int | None) -> Any:
    """The scenario by name or file, or one clear error line."""
    from sim.scenarios import ScenarioError, load_scenario

    try:
        return load_scenario(scenario, seed)
    except ScenarioError as exc:
        fail(str(exc))


def check_params(flag: str, value: str | None, oracle_ok: bool = False) -> str | None:
    """``value`` checked as a parameter choice (a case of Table I, ``<case>@<rev>``; with
    ``oracle_ok`` also ``oracle``); a bad one fails with the flag's name."""
    from shared.params import resolve_params

    if value is None or (oracle_ok and value.lower() == "oracle"):
        return value
    try:
        resolve_params(value)
    except ValueError as exc:
        fail(f"{flag}: {exc}")
    return value


def check_timing(timing: str) -> Any:
    from shared.runtime import check_timing as check

    try:
        return check(timing)
    except ValueError as exc:
        fail(str(exc))


# ----------------------------------------------------------------- the bus


@dataclass(frozen=True)
class BusOptions:
    """The five bus flags every bus process takes, gathered by :func:`with_bus_options`."""

    mode: str | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str | None = None
    fleet: str = "default"

    def open(self) -> tuple[Any, Any]:
        """The bus configuration and the fleet's keys, or one clear error line."""
        from shared.bus import bus_config
        from shared.keys import Keys

        try:
            return bus_config(self.mode, self.connect, self.listen, self.zenoh_config), Keys(
                self.fleet
            )
        except ValueError as exc:
            fail(str(exc))


_BUS_PARAMS: dict[str, tuple[Any, Any]] = {
    "mode": (
        Annotated[
            str | None,
            typer.Option(
                "--mode",
                help="Zenoh mode: client, peer or router (env SWARMVLM_ZENOH_MODE; "
                "default client).",
            ),
        ],
        None,
    ),
    "connect": (
        Annotated[
            list[str] | None,
            typer.Option(
                "--connect",
                help="Endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable "
                "(env SWARMVLM_ZENOH_CONNECT, comma-separated).",
            ),
        ],
        None,
    ),
    "listen": (
        Annotated[
            list[str] | None,
            typer.Option(
                "--listen", help="Endpoint to listen on; repeatable (env SWARMVLM_ZENOH_LISTEN)."
            ),
        ],
        None,
    ),
    "zenoh_config": (
        Annotated[
            str | None,
            typer.Option(
                "--zenoh-config",
                help="A Zenoh JSON5 config file, applied before the flags above "
                "(env SWARMVLM_ZENOH_CONFIG).",
            ),
        ],
        None,
    ),
    "fleet": (
        Annotated[
            str,
            typer.Option(
                "--fleet",
                envvar="SWARMVLM_FLEET",
                help="Fleet name: the key-expression namespace, so two fleets can share a router.",
            ),
        ],
        "default",
    ),
}


def with_bus_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Give a command the five bus flags (``--mode --connect --listen --zenoh-config
    --fleet``), declared once here, and hand them to it as one ``bus: BusOptions``."""
    hints = typing.get_type_hints(fn, include_extras=True)
    sig = inspect.signature(fn)
    if "bus" not in sig.parameters:
        raise TypeError(f"{fn.__name__}: a bus command takes a 'bus: BusOptions' parameter")
    kept = [p.replace(annotation=hints[p.name]) for p in sig.parameters.values() if p.name != "bus"]
    added = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=ann)
        for name, (ann, default) in _BUS_PARAMS.items()
    ]

    @functools.wraps(fn)
    def command(**kwargs: Any) -> Any:
        options = BusOptions(**{name: kwargs.pop(name) for name in _BUS_PARAMS})
        return fn(bus=options, **kwargs)

    command.__signature__ = sig.replace(parameters=[*kept, *added])  # type: ignore[attr-defined]
    command.__annotations__ = {
        **{p.name: p.annotation for p in kept},
        **{name: ann for name, (ann, _) in _BUS_PARAMS.items()},
    }
    del command.__wrapped__  # typer reads our signature, not fn's
    return command


def start_process(role: str, rt_priority: int = 0) -> threading.Event:
    """Per-process set-up: the role in every log line, clean SIGINT/SIGTERM, and the
    real-time priority asked for (before any bus session starts its threads)."""
    from shared.runtime import die_with_parent, install_signal_handlers, set_rt_priority

    setup_logging(role)
    try:
        if set_rt_priority(rt_priority):
            logger.info("%s: SCHED_FIFO at priority %d", role, rt_priority)
    except (ValueError, PermissionError) as exc:
        fail(str(exc))
    die_with_parent()
    stop = threading.Event()
    install_signal_handlers(stop)
    return stop


def serve_node(role: str, bus_cfg: Any, keys: Any, stop: Any, make_node: Any) -> Any:
    """Open the bus, build the process's node on it, run it until stopped, close all; returns
    what the node's run returns."""
    from shared.bus import Bus, BusError

    try:
        with Bus(bus_cfg, keys, role) as bus:
            node = make_node(bus)
            try:
                return node.run(stop)
            finally:
                close = getattr(node, "close", None)
                if close is not None:
                    close()
    except BusError as exc:
        fail(str(exc))


# ----------------------------------------------------------------- output


def print_summary(summary: Any) -> None:
    """A run's summary (a ``RunSummary`` or its dict) as the few lines a person reads."""
    s = summary if isinstance(summary, dict) else summary.as_dict()
    p = s["params"]
    lines = [
        f"scenario        {s['scenario']} (family {s['family']}, seed {s['seed']})",
        f"outcome         {'SUCCESS' if s['success'] else 'FAILURE'} ({s['reason']}"
        f"{', clean' if s['clean_success'] else ''})",
        f"params          case {p['case_id']}: m={p['m']} k={p['k']} d={p['d']} "
        f"f_coeff={p['f_coeff']} ({p['source']})",
        f"paths           drone {s['drone_path_m']:.3f} m, robot {s['robot_path_m']:.3f} m",
        f"max deviation   {s['max_deviation_m']:.3f} m",
        f"min clearance   {s['min_clearance_m']:.3f} m",
        f"collisions      {s['collisions']}",
        f"safety layer    {s['safety_interventions']} interventions",
        f"time            {s['sim_time_s']:.2f} s simulated in "
        f"{s['wall_time_s']:.2f} s ({s['realtime_factor']}x real time)",
    ]
    perception = s.get("perception")
    if perception:
        adopted = perception.get("adopted")
        chose = (
            f"adopted case {adopted['case_id']} at t={adopted['t']:.2f} s "
            f"(distance {adopted['distance']})"
            if adopted
            else "no case adopted"
        )
        lines.append(f"perception      {perception['answers']} answers; {chose}")
    failed = s.get("failed_processes")
    if failed:
        died = ", ".join(f"{role} (status {code})" for role, code in failed.items())
        lines.append(f"exited early    {died}")
    if s.get("router_losses"):
        lines.append(f"router          lost {s['router_losses']} time(s) during the run")
    typer.echo("\n".join(lines))
