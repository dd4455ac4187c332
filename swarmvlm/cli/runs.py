"""The runs: ``sim`` (in one process), ``up`` (the whole stack as processes), ``render`` (one
camera frame) and ``plot`` (a recorded run's figures).

    swarmvlm sim --scenario case4 --json
    swarmvlm up --scenario case4 --camera-hz 1 --record runs/case4.mcap
    swarmvlm render --scenario case2 --seed 3 --lighting poor --out frame.png
    swarmvlm plot runs/case4.mcap --out runs/case4.png --velocity
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from shared.runtime import RT_PRIORITY_ENV
from swarmvlm.cli.common import (
    LiveOpt,
    LivePortOpt,
    ParamsOpt,
    ScenarioOpt,
    SeedOpt,
    TimingOpt,
    check_params,
    check_timing,
    fail,
    is_verbose,
    load_scenario_or_fail,
    logger,
    print_summary,
    setup_logging,
)


def register(app: typer.Typer) -> None:
    app.command()(sim)
    app.command()(render)
    app.command()(plot)
    app.command()(up)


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
    from sim.runner import run_scenario

    setup_logging("sim")
    check_params("--params", params, oracle_ok=True)
    sc = load_scenario_or_fail(scenario, seed)
    logger.info(
        "sim: scenario %s (family %s, seed %s), params %s",
        sc.name,
        sc.family,
        sc.seed,
        params or "oracle",
    )
    view = None
    if live:
        from sim.records.live import LiveView

        try:
            view = LiveView(port=live_port)
        except RuntimeError as exc:
            fail(str(exc))
    try:
        summary = run_scenario(sc, params, record=record, gui=gui, live=view)
    finally:
        if view is not None:
            view.close()
    if as_json:
        typer.echo(json.dumps(summary.as_dict()))
        return
    print_summary(summary)
    if record is not None:
        typer.echo(f"record: {record}")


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
        fail(f"--lighting: expected good or poor, got {lighting!r}")
    import numpy as np

    from sim.physics.camera import save_png
    from sim.physics.world import World

    sc = load_scenario_or_fail(scenario, seed)
    look = appearance_seed if appearance_seed is not None else seed
    with World(sc) as world:
        world.set_appearance(look)
        frame = world.render(lighting, np.random.default_rng(look or 0))
    path = save_png(frame, out)
    typer.echo(str(path))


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
        fail(f"{run}: no such file")
    from sim.records.plot import plot_trajectory, plot_velocity
    from sim.records.record import read_run

    try:
        log = read_run(run)
    except Exception as exc:  # a broken or foreign file: say so, do not trace back
        fail(f"{run}: cannot read as a SwarmVLM record ({exc})")
    target = out or run.with_suffix(".png")
    typer.echo(str(plot_trajectory(log, target)))
    if velocity:
        typer.echo(str(plot_velocity(log, target.with_name(target.stem + "_velocity.png"))))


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
    fleet: Annotated[
        str,
        typer.Option(
            "--fleet",
            envvar="SWARMVLM_FLEET",
            help="Fleet name: the key-expression namespace, so two fleets can share a router.",
        ),
    ] = "default",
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

    from shared.runtime import check_rt_priority, install_signal_handlers
    from sim.nodes.launcher import StackSpec, run_stack

    setup_logging("up")
    check_timing(timing)
    try:
        check_rt_priority(rt_priority)  # refuse before starting anything
    except (ValueError, PermissionError) as exc:
        fail(str(exc))
    load_scenario_or_fail(scenario, seed)  # refuse a bad scenario before starting anything
    check_params("--params", params)
    if perception not in ("on", "off"):
        fail(f"--perception: expected on or off, got {perception!r}")
    if camera_hz < 0:
        fail("--camera-hz: must not be negative")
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
        verbose=is_verbose(),
    )
    summary = run_stack(spec, stop)
    if summary is None:
        typer.echo("error: the run produced no outcome (see the logs above)", err=True)
        raise typer.Exit(code=1)
    if as_json:
        typer.echo(json.dumps(summary.as_dict()))
    else:
        print_summary(summary)
    if summary.failed_processes:
        for role, code in summary.failed_processes.items():
            typer.echo(f"error: {role} exited during the run with status {code}", err=True)
        raise typer.Exit(code=1)
