"""Perception: ``serve`` (the FastAPI service under uvicorn), ``perception-bridge`` (camera
frames from the bus to the service, its answers back), and the detector's ``train-detector``
and ``perception-eval``.

    swarmvlm serve --backend detector --port 8080
    swarmvlm perception-bridge --url http://127.0.0.1:8080 --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from swarmvlm.cli.common import (
    BusOptions,
    TimingOpt,
    check_timing,
    fail,
    logger,
    serve_node,
    setup_logging,
    start_process,
    with_bus_options,
)


def register(app: typer.Typer) -> None:
    app.command()(serve)
    app.command("perception-bridge")(perception_bridge)
    # the detector's tools import torch and the simulator only when they run
    from evaluation.detector.cli import perception_eval, train_detector

    app.command("train-detector")(train_detector)
    app.command("perception-eval")(perception_eval)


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

    from shared.runtime import die_with_parent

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
            fail(f"--backend-options: not JSON ({exc})")
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        fail(f"perception settings: {'.'.join(str(x) for x in first['loc'])}: {first['msg']}")
    from services.vlm_rag.backends.registry import backend_names

    if settings.backend not in backend_names():
        fail(f"--backend: {settings.backend!r} is not one of {', '.join(backend_names())}")
    run_server(settings)


@with_bus_options
def perception_bridge(
    bus: BusOptions,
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
    route: Annotated[
        str | None,
        typer.Option(
            "--route",
            help="The team's start and goal x0,y0,x1,y1 [m], sent with each request so the "
            "scene's features are measured against the route.",
        ),
    ] = None,
) -> None:
    """Send camera frames from the bus to the perception service; publish its answers."""
    if period_s <= 0 or min_gap_s < 0 or timeout_s <= 0:
        fail("--period-s and --timeout-s must be positive, --min-gap-s not negative")
    route_xy: tuple[float, float, float, float] | None = None
    if route is not None:
        try:
            x0, y0, x1, y1 = (float(v) for v in route.split(","))
        except ValueError:
            fail(f"--route must be four numbers x0,y0,x1,y1, got {route!r}")
        route_xy = (x0, y0, x1, y1)
    stop = start_process("bridge")
    t = check_timing(timing)
    cfg, keys = bus.open()
    from services.vlm_rag.bridge import BridgeConfig, PerceptionBridge

    node_cfg = BridgeConfig(
        url=url,
        timing=t,
        period_s=period_s,
        min_gap_s=min_gap_s,
        timeout_s=timeout_s,
        route=route_xy,
    )
    logger.info("perception bridge: %s", node_cfg)
    serve_node("bridge", cfg, keys, stop, lambda b: PerceptionBridge(b, keys, node_cfg))
