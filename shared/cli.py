"""The ``swarmvlm`` command line.

    swarmvlm sim --scenario case4 --json
    swarmvlm render --scenario case2 --seed 3 --lighting poor --out frame.png
    swarmvlm plot runs/case4.mcap --out runs/case4.png

Every sub-command imports what it needs when it runs, so ``swarmvlm --help`` and the
agents' sub-commands work where only a role's extra is installed (no PyBullet, no
PyTorch). Logging is configured here, once; results go to stdout, logs to stderr.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from shared.runtime import RT_PRIORITY_ENV
from shared.runtime import fail as _fail

app = typer.Typer(
    name="swarmvlm",
    help="SwarmVLM: a drone leads a ground robot through a cluttered warehouse "
    "(APF planning, impedance links, VLM-RAG perception).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # help texts carry units in brackets ("[s]"), which rich markup would swallow
    rich_markup_mode=None,
)
logger = logging.getLogger("swarmvlm")

ScenarioOpt = Annotated[
    str,
    typer.Option(
        "--scenario", "-s", help="case1..case6 (CONTRACTS.md) or a path to a scenario YAML file."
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


def _setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def _load(scenario: str, seed: int | None) -> Any:
    from sim.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(scenario, seed)
    except ScenarioError as exc:
        _fail(str(exc))


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    _setup_logging(verbose)


@app.command()
def sim(
    scenario: ScenarioOpt = "case4",
    seed: SeedOpt = None,
    params: ParamsOpt = None,
    gui: Annotated[bool, typer.Option("--gui", help="Open the PyBullet window.")] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the summary as one JSON object on stdout.")
    ] = False,
    record: Annotated[
        Path | None,
        typer.Option("--record", help="Write the run to an MCAP file (opens in Foxglove)."),
    ] = None,
    live: LiveOpt = False,
    live_port: LivePortOpt = 8765,
) -> None:
    """Run drone and robot to the goal in one process and print the run's summary.

    With --live the run goes at real time and streams to Foxglove as it goes."""
    from shared.params import resolve_params
    from sim.runner import run_scenario

    if params is not None and params.lower() != "oracle":
        try:
            resolve_params(params)
        except ValueError as exc:
            _fail(f"--params: {exc}")
    sc = _load(scenario, seed)
    logger.info(
        "sim: scenario %s (family %s, seed %s), params %s",
        sc.name,
        sc.family,
        sc.seed,
        params or "oracle",
    )
    view = None
    if live:
        from sim.live import LiveView

        try:
            view = LiveView(port=live_port)
        except RuntimeError as exc:
            _fail(str(exc))
    try:
        summary = run_scenario(sc, params, record=record, gui=gui, live=view)
    finally:
        if view is not None:
            view.close()
    if as_json:
        typer.echo(json.dumps(summary))
        return
    _print_summary(summary)
    if record is not None:
        typer.echo(f"record: {record}")


def _print_summary(summary: dict[str, Any]) -> None:
    p = summary["params"]
    lines = [
        f"scenario        {summary['scenario']} (family {summary['family']}, "
        f"seed {summary['seed']})",
        f"outcome         {'SUCCESS' if summary['success'] else 'FAILURE'} ({summary['reason']}"
        f"{', clean' if summary['clean_success'] else ''})",
        f"params          case {p['case_id']}: m={p['m']} k={p['k']} d={p['d']} "
        f"f_coeff={p['f_coeff']} ({p['source']})",
        f"paths           drone {summary['drone_path_m']:.3f} m, robot "
        f"{summary['robot_path_m']:.3f} m",
        f"max deviation   {summary['max_deviation_m']:.3f} m",
        f"min clearance   {summary['min_clearance_m']:.3f} m",
        f"collisions      {summary['collisions']}",
        f"safety layer    {summary['safety_interventions']} interventions",
        f"time            {summary['sim_time_s']:.2f} s simulated in "
        f"{summary['wall_time_s']:.2f} s ({summary['realtime_factor']}x real time)",
    ]
    perception = summary.get("perception")
    if perception:
        adopted = perception.get("adopted")
        chose = (
            f"adopted case {adopted['case_id']} at t={adopted['t']:.2f} s "
            f"(distance {adopted['distance']})"
            if adopted
            else "no case adopted"
        )
        lines.append(f"perception      {perception['answers']} answers; {chose}")
    typer.echo("\n".join(lines))


@app.command()
def render(
    scenario: ScenarioOpt = "case1",
    seed: SeedOpt = None,
    lighting: Annotated[str, typer.Option("--lighting", help="good or poor.")] = "good",
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG file to write.")] = Path(
        "frame.png"
    ),
    appearance_seed: Annotated[
        int | None,
        typer.Option(
            "--appearance-seed",
            help="Randomise colours, textures and light from this seed "
            "(default: the layout seed; none: the fixed look).",
        ),
    ] = None,
) -> None:
    """Write one top-down camera frame (640x480) of a scenario's start."""
    if lighting not in ("good", "poor"):
        _fail(f"--lighting: expected good or poor, got {lighting!r}")
    from sim.camera import save_png
    from sim.world import World

    sc = _load(scenario, seed)
    look = appearance_seed if appearance_seed is not None else seed
    with World(sc) as world:
        world.set_appearance(look)
        import numpy as np

        frame = world.render(lighting, np.random.default_rng(look or 0))
    path = save_png(frame, out)
    typer.echo(str(path))


@app.command()
def plot(
    run: Annotated[Path, typer.Argument(help="An MCAP record written by --record.")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="PNG to write (default: beside the record).")
    ] = None,
    velocity: Annotated[
        bool,
        typer.Option("--velocity", help="Also draw the velocity profile (<out>_velocity.png)."),
    ] = False,
) -> None:
    """Draw the paper-style trajectory figure of a recorded run."""
    if not run.exists():
        _fail(f"{run}: no such file")
    from sim.plot import plot_trajectory, plot_velocity
    from sim.record import read_run

    try:
        log = read_run(run)
    except Exception as exc:  # a broken or foreign file: say so, do not trace back
        _fail(f"{run}: cannot read as a SwarmVLM record ({exc})")
    target = out or run.with_suffix(".png")
    typer.echo(str(plot_trajectory(log, target)))
    if velocity:
        typer.echo(str(plot_velocity(log, target.with_name(target.stem + "_velocity.png"))))


# ----------------------------------------------------------------- the bus
ModeOpt = Annotated[
    str | None,
    typer.Option(
        "--mode",
        help="Zenoh mode: client, peer or router (env SWARMVLM_ZENOH_MODE; default client).",
    ),
]
ConnectOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--connect",
        help="Endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable "
        "(env SWARMVLM_ZENOH_CONNECT, comma-separated).",
    ),
]
ListenOpt = Annotated[
    list[str] | None,
    typer.Option("--listen", help="Endpoint to listen on; repeatable (env SWARMVLM_ZENOH_LISTEN)."),
]
ZenohConfigOpt = Annotated[
    str | None,
    typer.Option(
        "--zenoh-config",
        help="A Zenoh JSON5 config file, applied before the flags above "
        "(env SWARMVLM_ZENOH_CONFIG).",
    ),
]
FleetOpt = Annotated[
    str,
    typer.Option(
        "--fleet",
        envvar="SWARMVLM_FLEET",
        help="Fleet name: the key-expression namespace, so two fleets can share a router.",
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


def _bus(
    mode: str | None,
    connect: list[str] | None,
    listen: list[str] | None,
    zenoh_config: str | None,
    fleet: str,
) -> tuple[Any, Any]:
    from shared.bus import bus_config
    from shared.keys import Keys

    try:
        return bus_config(mode, connect, listen, zenoh_config), Keys(fleet)
    except ValueError as exc:
        _fail(str(exc))


def _process(role: str, rt_priority: int = 0) -> Any:
    """Per-process set-up: the role in every log line, clean SIGINT/SIGTERM, and the
    real-time priority asked for (before any bus session starts its threads)."""
    import threading

    from shared.runtime import (
        die_with_parent,
        install_signal_handlers,
        set_rt_priority,
        setup_logging,
    )

    setup_logging(role)
    try:
        if set_rt_priority(rt_priority):
            logger.info("%s: SCHED_FIFO at priority %d", role, rt_priority)
    except (ValueError, PermissionError) as exc:
        _fail(str(exc))
    die_with_parent()
    stop = threading.Event()
    install_signal_handlers(stop)
    return stop


def _serve(role: str, bus_cfg: Any, keys: Any, stop: Any, make_node: Any) -> Any:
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
        _fail(str(exc))


def _timing(timing: str) -> Any:
    from shared.runtime import check_timing

    try:
        return check_timing(timing)
    except ValueError as exc:
        _fail(str(exc))


@app.command()
def router(
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run a Zenoh router (the meeting point of every process and board)."""
    from shared.bus import BusError, bus_config, run_router

    stop = _process("router", rt_priority)
    try:
        # no --listen: tcp/127.0.0.1:7447, or the config file's own endpoints
        cfg = bus_config("router", None, listen, zenoh_config)
        run_router(cfg, stop)
    except (BusError, ValueError) as exc:
        _fail(str(exc))


@app.command()
def world(
    scenario: ScenarioOpt = "case4",
    seed: SeedOpt = None,
    timing: TimingOpt = "lockstep",
    record: Annotated[
        Path | None, typer.Option("--record", help="Write the run to an MCAP file.")
    ] = None,
    camera_hz: Annotated[
        int,
        typer.Option("--camera-hz", help="Camera frames per second of sim time (0: no frames)."),
    ] = 0,
    wait_for: Annotated[
        str, typer.Option("--wait-for", help="Agents that must be alive before the run starts.")
    ] = "drone,robot",
    live_port: Annotated[
        int | None,
        typer.Option("--live-port", help="Stream the run and the camera to Foxglove on this port."),
    ] = None,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the PyBullet world as a process: poses, scans, clock out; commands in."""
    stop = _process("world", rt_priority)
    t = _timing(timing)
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    sc = _load(scenario, seed)
    from sim.runner import make_config
    from sim.world_node import WorldNode, WorldNodeConfig

    run = make_config(camera_hz=camera_hz)
    node_cfg = WorldNodeConfig(
        run=run,
        timing=t,
        record=record,
        wait_for=tuple(r for r in wait_for.split(",") if r),
        live_port=live_port,
    )
    logger.info(
        "world: %s, timing %s, camera %d Hz, waits for %s", sc.name, t, camera_hz, node_cfg.wait_for
    )
    summary = _serve("world", cfg, keys, stop, lambda bus: WorldNode(bus, keys, sc, node_cfg))
    if summary is not None:
        # the run's summary, for whoever reads the world's output (docker compose logs)
        typer.echo(json.dumps(summary))


@app.command()
def drone(
    timing: TimingOpt = "lockstep",
    stale_s: Annotated[float, typer.Option("--stale-s", help="Stale limit [s].")] = 0.3,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the drone agent: APF planner, leash, ceiling and geofence; setpoints out."""
    stop = _process("drone", rt_priority)
    t = _timing(timing)
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    from agents.drone.node import DroneNode, DroneNodeConfig

    node_cfg = DroneNodeConfig(timing=t, stale_s=stale_s)
    logger.info("drone: %s", node_cfg)
    _serve("drone", cfg, keys, stop, lambda bus: DroneNode(bus, keys, node_cfg))


@app.command()
def robot(
    timing: TimingOpt = "lockstep",
    params: ParamsOpt = None,
    fallback: Annotated[
        str, typer.Option("--fallback", help="Case in use until perception or an operator decides.")
    ] = "III",
    stale_s: Annotated[float, typer.Option("--stale-s", help="Stale limit [s].")] = 0.3,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the robot agent: impedance link, obstacle links, safety layer, PID."""
    from shared.params import resolve_params

    for name, value in (("--params", params), ("--fallback", fallback)):
        if value is not None:
            try:
                resolve_params(value)
            except ValueError as exc:
                _fail(f"{name}: {exc}")
    stop = _process("robot", rt_priority)
    t = _timing(timing)
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    from agents.robot.node import RobotNode, RobotNodeConfig

    # the defaults are the in-process runner's (sim.runner.make_config) for the Husky;
    # no simulator is imported: this runs on the robot's own computer
    node_cfg = RobotNodeConfig(timing=t, fallback=fallback, pinned=params, stale_s=stale_s)
    logger.info("robot: timing %s, fallback %s, pinned %s", t, fallback, params)
    _serve("robot", cfg, keys, stop, lambda bus: RobotNode(bus, keys, node_cfg))


@app.command()
def mavlink(
    device: Annotated[
        str,
        typer.Option(
            "--device",
            help="MAVLink link: udpin:HOST:PORT (listen; PX4 SITL sends to 14540, ArduPilot "
            "SITL's MAVProxy to 14550), udpout:HOST:PORT (send first), tcp:HOST:PORT, or a "
            "serial port /dev/ttyACM0,BAUD.",
        ),
    ] = "udpin:127.0.0.1:14540",
    rate_hz: Annotated[
        float, typer.Option("--rate-hz", help="Position targets per second (above 2).")
    ] = 20.0,
    stale_s: Annotated[
        float,
        typer.Option("--stale-s", help="Setpoints older than this hold the vehicle (seconds)."),
    ] = 0.3,
    land_after_s: Annotated[
        float,
        typer.Option(
            "--land-after-s", help="A bus silent this long lands an armed vehicle (seconds)."
        ),
    ] = 2.0,
    source_system: Annotated[
        int, typer.Option("--source-system", help="Our MAVLink system id (1..255).")
    ] = 245,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
) -> None:
    """Fly a PX4 or ArduPilot vehicle from the drone agent's setpoints over MAVLink."""
    try:
        from agents.drone.mavlink import MavlinkConfig, MavlinkError, MavlinkNode
    except ImportError as exc:
        _fail(f"mavlink needs pymavlink (pip install 'swarmvlm[mavlink]'): {exc}")
    try:
        node_cfg = MavlinkConfig(
            device=device,
            rate_hz=rate_hz,
            stale_s=stale_s,
            land_after_s=land_after_s,
            source_system=source_system,
        )
    except ValueError as exc:
        _fail(str(exc))
    stop = _process("mavlink")
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    logger.info("mavlink: %s", node_cfg)

    def make_node(bus: Any) -> Any:
        try:
            return MavlinkNode(bus, keys, node_cfg)
        except MavlinkError as exc:
            _fail(str(exc))

    _serve("mavlink", cfg, keys, stop, make_node)


@app.command()
def camera(
    timing: TimingOpt = "lockstep",
    rate_hz: Annotated[
        float,
        typer.Option(
            "--rate-hz",
            help="Frames per second in realtime (lockstep follows the world's frame ticks).",
        ),
    ] = 1.0,
    lighting: Annotated[str, typer.Option("--lighting", help="good or poor.")] = "good",
    appearance_seed: Annotated[
        int | None,
        typer.Option("--appearance-seed", help="Randomise the scene's look from this seed."),
    ] = None,
    encoding: Annotated[
        str, typer.Option("--encoding", help="jpeg (small, the default) or png (lossless).")
    ] = "jpeg",
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Render top-down camera frames from a mirror of the world kept from the bus."""
    if lighting not in ("good", "poor"):
        _fail(f"--lighting: expected good or poor, got {lighting!r}")
    if rate_hz <= 0:
        _fail("--rate-hz: must be positive")
    if encoding not in ("jpeg", "png"):
        _fail(f"--encoding: expected jpeg or png, got {encoding!r}")
    stop = _process("camera", rt_priority)
    t = _timing(timing)
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    from sim.camera_node import CameraNode, CameraNodeConfig

    node_cfg = CameraNodeConfig(
        timing=t,
        rate_hz=rate_hz,
        lighting=lighting,
        appearance_seed=appearance_seed,
        encoding="png" if encoding == "png" else "jpeg",
    )
    logger.info("camera: %s", node_cfg)
    _serve("camera", cfg, keys, stop, lambda bus: CameraNode(bus, keys, node_cfg))


@app.command("perception-bridge")
def perception_bridge(
    url: Annotated[
        str,
        typer.Option(
            "--url", envvar="SWARMVLM_PERCEPTION_URL", help="The perception service's base URL."
        ),
    ] = "http://127.0.0.1:8080",
    period_s: Annotated[
        float,
        typer.Option(
            "--period-s", help="One request per this many seconds (sim time in lockstep)."
        ),
    ] = 1.0,
    min_gap_s: Annotated[
        float,
        typer.Option("--min-gap-s", help="The two frames of a request are this far apart [s]."),
    ] = 0.5,
    timeout_s: Annotated[
        float, typer.Option("--timeout-s", help="One request may take this long [s].")
    ] = 5.0,
    timing: TimingOpt = "lockstep",
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
) -> None:
    """Send camera frames from the bus to the perception service; publish its answers."""
    if period_s <= 0 or min_gap_s < 0 or timeout_s <= 0:
        _fail("--period-s and --timeout-s must be positive, --min-gap-s not negative")
    stop = _process("bridge")
    t = _timing(timing)
    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    from services.vlm_rag.bridge import BridgeConfig, PerceptionBridge

    node_cfg = BridgeConfig(
        url=url, timing=t, period_s=period_s, min_gap_s=min_gap_s, timeout_s=timeout_s
    )
    logger.info("perception bridge: %s", node_cfg)
    _serve("bridge", cfg, keys, stop, lambda bus: PerceptionBridge(bus, keys, node_cfg))


@app.command()
def up(
    scenario: ScenarioOpt = "case4",
    seed: SeedOpt = None,
    params: ParamsOpt = None,
    timing: TimingOpt = "lockstep",
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    record: Annotated[
        Path | None, typer.Option("--record", help="Write the run to an MCAP file.")
    ] = None,
    camera_hz: Annotated[
        int,
        typer.Option(
            "--camera-hz",
            help="Camera frames per second of sim time (0: no camera; perception needs one, "
            "and gets 1 Hz unless told otherwise).",
        ),
    ] = 0,
    perception: Annotated[
        str,
        typer.Option(
            "--perception",
            help="on: start the perception service (detector backend) and its bridge; off: none.",
        ),
    ] = "on",
    live: LiveOpt = False,
    live_port: LivePortOpt = 8765,
    fleet: FleetOpt = "default",
    rt_priority: Annotated[
        int,
        typer.Option(
            "--rt-priority",
            envvar=RT_PRIORITY_ENV,
            help="Run the router, the world and both agents under SCHED_FIFO at this "
            "priority, 1-99, and the camera one below it (0: the ordinary scheduler). Needs "
            "root, CAP_SYS_NICE or an rtprio limit.",
        ),
    ] = 0,
) -> None:
    """Run the whole stack as processes on loopback (router, world, camera, perception, agents)."""
    import threading

    from shared.runtime import check_rt_priority, install_signal_handlers, setup_logging
    from sim.launcher import StackSpec, run_stack

    setup_logging("up")
    _timing(timing)
    try:
        check_rt_priority(rt_priority)  # refuse before starting anything
    except (ValueError, PermissionError) as exc:
        _fail(str(exc))
    _load(scenario, seed)  # refuse a bad scenario before starting anything
    if params is not None:
        from shared.params import resolve_params

        try:
            resolve_params(params)
        except ValueError as exc:
            _fail(f"--params: {exc}")
    if perception not in ("on", "off"):
        _fail(f"--perception: expected on or off, got {perception!r}")
    if camera_hz < 0:
        _fail("--camera-hz: must not be negative")
    stop = threading.Event()
    install_signal_handlers(stop)
    spec = StackSpec(
        scenario=scenario,
        seed=seed,
        params=params,
        timing=timing,
        record=record,
        camera_hz=camera_hz or (1 if perception == "on" else 0),
        perception=perception == "on",
        fleet=fleet,
        live_port=live_port if live else None,
        rt_priority=rt_priority,
    )
    summary = run_stack(spec, stop)
    if summary is None:
        typer.echo("error: the run produced no outcome (see the logs above)", err=True)
        raise typer.Exit(code=1)
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        _print_summary(summary)


@app.command()
def mission(
    action: Annotated[str, typer.Argument(help="goto, start, abort, estop or reset.")],
    coords: Annotated[list[float] | None, typer.Argument(help="X Y for goto [m].")] = None,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
) -> None:
    """Send a mission command: goto X Y, start, abort (stop and hold), estop, reset."""
    from pydantic import ValidationError

    from shared.messages import MissionCommand

    try:
        goal = (coords[0], coords[1]) if coords and len(coords) == 2 else None
        if coords and len(coords) != 2:
            _fail("goto takes two coordinates: X Y")
        msg = MissionCommand(action=action, goal=goal)  # type: ignore[arg-type]
    except ValidationError as exc:
        _fail(f"mission {action}: {exc.errors()[0]['msg']}")
    _publish_once(
        "mission", mode, connect, listen, zenoh_config, fleet, lambda keys: keys.mission, msg
    )


@app.command()
def params(
    action: Annotated[str, typer.Argument(help="set or clear.")],
    case_id: Annotated[str | None, typer.Argument(help="I..VI for set.")] = None,
    mode: ModeOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    fleet: FleetOpt = "default",
) -> None:
    """Pin the impedance parameters to a case (params set III) or release them (clear)."""
    from shared.messages import ParamsRequest
    from shared.params import resolve_params

    if action not in ("set", "clear"):
        _fail(f"params: expected set or clear, got {action!r}")
    if action == "set":
        if case_id is None:
            _fail("params set: name a case, I..VI")
        try:
            case_id = resolve_params(case_id or "")[0]
        except ValueError as exc:
            _fail(f"params set: {exc}")
    msg = ParamsRequest(action=action, case_id=case_id)  # type: ignore[arg-type]
    _publish_once(
        "params", mode, connect, listen, zenoh_config, fleet, lambda keys: keys.params_operator, msg
    )


def _publish_once(
    role: str,
    mode: str | None,
    connect: list[str] | None,
    listen: list[str] | None,
    zenoh_config: str | None,
    fleet: str,
    key: Any,
    msg: Any,
) -> None:
    import time

    from shared.bus import Bus, BusError

    cfg, keys = _bus(mode, connect, listen, zenoh_config, fleet)
    try:
        with Bus(cfg, keys, role) as bus:
            time.sleep(0.3)  # let the router propagate the subscriptions to this session
            bus.publish(key(keys), msg)
            time.sleep(0.2)
    except BusError as exc:
        _fail(str(exc))
    typer.echo(f"sent {msg.model_dump_json(exclude={'schema_version'})}")


@app.command()
def serve(
    backend: Annotated[
        str | None,
        typer.Option("--backend", help="detector (CPU default), vlm or openai."),
    ] = None,
    host: Annotated[str | None, typer.Option("--host", help="Address to listen on.")] = None,
    port: Annotated[int | None, typer.Option("--port", help="TCP port (0: any free).")] = None,
    backend_options: Annotated[
        str | None,
        typer.Option(
            "--backend-options",
            help='The backend options as JSON, e.g. \'{"model": "/models/Molmo2-8B"}\'.',
        ),
    ] = None,
) -> None:
    """Run the perception service (FastAPI under uvicorn); settings from SWARMVLM_PERCEPTION_*."""
    from pydantic import ValidationError

    from shared.runtime import die_with_parent, setup_logging

    setup_logging("perception")
    die_with_parent()
    from services.vlm_rag.server import serve as run_server
    from services.vlm_rag.settings import Settings

    overrides: dict[str, Any] = {}
    if backend is not None:
        overrides["backend"] = backend
    if host is not None:
        overrides["host"] = host
    if port is not None:
        overrides["port"] = port
    if backend_options is not None:
        try:
            overrides["backend_options"] = json.loads(backend_options)
        except json.JSONDecodeError as exc:
            _fail(f"--backend-options: not JSON ({exc})")
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        _fail(f"perception settings: {'.'.join(str(x) for x in first['loc'])}: {first['msg']}")
    from services.vlm_rag.backends.base import backend_names

    if settings.backend not in backend_names():
        _fail(f"--backend: {settings.backend!r} is not one of {', '.join(backend_names())}")
    run_server(settings)


def _register_perception_tools() -> None:
    """``train-detector`` and ``perception-eval`` (they import torch only when they run)."""
    from services.vlm_rag.detector.cli import perception_eval, train_detector

    app.command("train-detector")(train_detector)
    app.command("perception-eval")(perception_eval)


_register_perception_tools()


def _register_eval_tools() -> None:
    """``eval``, ``tune`` and ``report`` (PyBullet, pyarrow and Optuna load when they run)."""
    from sim.eval_cli import eval_trials, report, tune

    app.command("eval")(eval_trials)
    app.command("tune")(tune)
    app.command("report")(report)


_register_eval_tools()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
