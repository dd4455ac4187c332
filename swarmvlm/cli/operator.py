"""The operator's commands: ``mission`` (goto, start, abort, estop, reset) and ``params``
(pin a case of Table I or release it), each one message on the bus.

    swarmvlm mission goto 4.0 0.5 --connect tcp/127.0.0.1:7447
    swarmvlm params set III --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

from typing import Annotated, Any

import typer

from swarmvlm.cli.common import BusOptions, check_params, fail, with_bus_options


def register(app: typer.Typer) -> None:
    app.command()(mission)
    app.command()(params)


@with_bus_options
def mission(
    bus: BusOptions,
    action: Annotated[str, typer.Argument(help="goto, start, abort, estop or reset.")],
    coords: Annotated[list[float] | None, typer.Argument(help="X Y for goto [m].")] = None,
) -> None:
    """Send a mission command: goto X Y, start, abort (stop and hold), estop, reset."""
    from pydantic import ValidationError

    from shared.messages import MissionCommand

    if coords and len(coords) != 2:
        fail("goto takes two coordinates: X Y")
    goal = (coords[0], coords[1]) if coords else None
    try:
        msg = MissionCommand(action=action, goal=goal)  # type: ignore[arg-type]
    except ValidationError as exc:
        fail(f"mission {action}: {exc.errors()[0]['msg']}")
    publish_once("mission", bus, lambda keys: keys.mission, msg)


@with_bus_options
def params(
    bus: BusOptions,
    action: Annotated[str, typer.Argument(help="set or clear.")],
    case_id: Annotated[str | None, typer.Argument(help="I..VI for set.")] = None,
) -> None:
    """Pin the impedance parameters to a case (params set III) or release them (clear)."""
    from shared.messages import ParamsRequest
    from shared.params import resolve_params

    if action not in ("set", "clear"):
        fail(f"params: expected set or clear, got {action!r}")
    if action == "set":
        if case_id is None:
            fail("params set: name a case, I..VI")
        check_params("params set", case_id)
        case_id = resolve_params(case_id)[0]
    msg = ParamsRequest(action=action, case_id=case_id)  # type: ignore[arg-type]
    publish_once("params", bus, lambda keys: keys.params_operator, msg)


def publish_once(role: str, bus: BusOptions, key: Any, msg: Any) -> None:
    """Open the bus, publish ``msg`` once on ``key(keys)``, close; say what was sent."""
    import time

    from shared.bus import Bus, BusError

    cfg, keys = bus.open()
    try:
        with Bus(cfg, keys, role) as session:
            time.sleep(0.3)  # let the router propagate the subscriptions to this Zenoh session
            session.publish(key(keys), msg)
            time.sleep(0.2)
    except BusError as exc:
        fail(str(exc))
    typer.echo(f"sent {msg.model_dump_json(exclude={'schema_version'})}")
