"""The vehicle and world processes: ``router``, ``world``, ``drone``, ``robot``, ``camera`` and
``mavlink``, each one process on the bus.

    swarmvlm router --listen tcp/0.0.0.0:7447
    swarmvlm world --scenario case4 --connect tcp/127.0.0.1:7447
    swarmvlm drone --connect tcp/127.0.0.1:7447
    swarmvlm robot --connect tcp/127.0.0.1:7447 --fallback III
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from swarmvlm.cli.common import (
    BusOptions,
    ParamsOpt,
    RtPriorityOpt,
    ScenarioOpt,
    SeedOpt,
    TimingOpt,
    check_params,
    check_timing,
    fail,
    load_scenario_or_fail,
    logger,
    serve_node,
    start_process,
    with_bus_options,
)


def register(app: typer.Typer) -> None:
    app.command()(router)
    app.command()(world)
    app.command()(drone)
    app.command()(robot)
    app.command()(mavlink)
    app.command()(camera)


def router(
    listen: Annotated[
        list[str] | None,
        typer.Option(
            "--listen", help="Endpoint to listen on; repeatable (env SWARMVLM_ZENOH_LISTEN)."
        ),
    ] = None,
    zenoh_config: Annotated[
        str | None,
        typer.Option(
            "--zenoh-config",
            help="A Zenoh JSON5 config file, applied before the flags above "
            "(env SWARMVLM_ZENOH_CONFIG).",
        ),
    ] = None,
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run a Zenoh router (the meeting point of every process and board)."""
    from shared.bus import BusError, bus_config, run_router

    stop = start_process("router", rt_priority)
    try:
        # no --listen: tcp/127.0.0.1:7447, or the config file's own endpoints
        cfg = bus_config("router", None, listen, zenoh_config)
        run_router(cfg, stop)
    except (BusError, ValueError) as exc:
        fail(str(exc))


@with_bus_options
def world(
    bus: BusOptions,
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
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the PyBullet world as a process: poses, scans, clock out; commands in."""
    stop = start_process("world", rt_priority)
    t = check_timing(timing)
    cfg, keys = bus.open()
    sc = load_scenario_or_fail(scenario, seed)
    from sim.nodes.world_node import WorldNode, WorldNodeConfig
    from sim.runner import make_config

    node_cfg = WorldNodeConfig(
        run=make_config(camera_hz=camera_hz),
        timing=t,
        record=record,
        wait_for=tuple(r for r in wait_for.split(",") if r),
        live_port=live_port,
    )
    logger.info(
        "world: %s, timing %s, camera %d Hz, waits for %s", sc.name, t, camera_hz, node_cfg.wait_for
    )
    summary = serve_node("world", cfg, keys, stop, lambda b: WorldNode(b, keys, sc, node_cfg))
    if summary is not None:
        # the run's summary, for whoever reads the world's output (docker compose logs)
        typer.echo(json.dumps(summary.as_dict()))


@with_bus_options
def drone(
    bus: BusOptions,
    timing: TimingOpt = "lockstep",
    stale_s: Annotated[float, typer.Option("--stale-s", help="Stale limit [s].")] = 0.3,
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the drone agent: APF planner, leash, ceiling and geofence; setpoints out."""
    stop = start_process("drone", rt_priority)
    t = check_timing(timing)
    cfg, keys = bus.open()
    from agents.drone.node import DroneNode, DroneNodeConfig

    node_cfg = DroneNodeConfig(timing=t, stale_s=stale_s)
    logger.info("drone: %s", node_cfg)
    serve_node("drone", cfg, keys, stop, lambda b: DroneNode(b, keys, node_cfg))


@with_bus_options
def robot(
    bus: BusOptions,
    timing: TimingOpt = "lockstep",
    params: ParamsOpt = None,
    fallback: Annotated[
        str, typer.Option("--fallback", help="Case in use until perception or an operator decides.")
    ] = "III",
    stale_s: Annotated[float, typer.Option("--stale-s", help="Stale limit [s].")] = 0.3,
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run the robot agent: impedance link, obstacle links, safety layer, PID."""
    check_params("--params", params)
    check_params("--fallback", fallback)
    stop = start_process("robot", rt_priority)
    t = check_timing(timing)
    cfg, keys = bus.open()
    from agents.robot.node import RobotNode, RobotNodeConfig

    # the defaults are the in-process runner's (sim.runner.make_config) for the Husky;
    # no simulator is imported: this runs on the robot's own computer
    node_cfg = RobotNodeConfig(timing=t, fallback=fallback, pinned=params, stale_s=stale_s)
    logger.info("robot: timing %s, fallback %s, pinned %s", t, fallback, params)
    serve_node("robot", cfg, keys, stop, lambda b: RobotNode(b, keys, node_cfg))


@with_bus_options
def mavlink(
    bus: BusOptions,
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
) -> None:
    """Fly a PX4 or ArduPilot vehicle from the drone agent's setpoints over MAVLink."""
    try:
        from agents.drone.mavlink import MavlinkConfig, MavlinkError, MavlinkNode
    except ImportError as exc:
        fail(f"mavlink needs pymavlink (pip install 'swarmvlm[mavlink]'): {exc}")
    try:
        node_cfg = MavlinkConfig(
            device=device,
            rate_hz=rate_hz,
            stale_s=stale_s,
            land_after_s=land_after_s,
            source_system=source_system,
        )
    except ValueError as exc:
        fail(str(exc))
    stop = start_process("mavlink")
    cfg, keys = bus.open()
    logger.info("mavlink: %s", node_cfg)

    def make_node(b: Any) -> Any:
        try:
            return MavlinkNode(b, keys, node_cfg)
        except MavlinkError as exc:
            fail(str(exc))

    serve_node("mavlink", cfg, keys, stop, make_node)


@with_bus_options
def camera(
    bus: BusOptions,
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
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Render top-down camera frames from a mirror of the world kept from the bus."""
    if lighting not in ("good", "poor"):
        fail(f"--lighting: expected good or poor, got {lighting!r}")
    if rate_hz <= 0:
        fail("--rate-hz: must be positive")
    if encoding not in ("jpeg", "png"):
        fail(f"--encoding: expected jpeg or png, got {encoding!r}")
    stop = start_process("camera", rt_priority)
    t = check_timing(timing)
    cfg, keys = bus.open()
    from sim.nodes.camera_node import CameraNode, CameraNodeConfig

    node_cfg = CameraNodeConfig(
        timing=t,
        rate_hz=rate_hz,
        lighting=lighting,
        appearance_seed=appearance_seed,
        encoding="png" if encoding == "png" else "jpeg",
    )
    logger.info("camera: %s", node_cfg)
    serve_node("camera", cfg, keys, stop, lambda b: CameraNode(b, keys, node_cfg))
