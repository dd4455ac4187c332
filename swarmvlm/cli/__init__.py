"""The ``swarmvlm`` command line: one Typer app, its commands split by group.

    swarmvlm --version
    swarmvlm sim --scenario case4 --json
    swarmvlm -v up --scenario case4 --camera-hz 1

``runs`` holds sim, up, render and plot; ``vehicles`` the router, world, camera, drone,
robot and MAVLink processes; ``operator`` mission and params; ``perception`` serve, the
perception bridge and the detector's tools; ``evaluation`` eval, tune and report. ``common``
holds what they share: the options, the bus flags, logging and the summary printout.
"""

from __future__ import annotations

import logging
import sys
from typing import Annotated

import typer

from swarmvlm.cli import evaluation, experience, operator, perception, runs, vehicles
from swarmvlm.cli.common import set_verbose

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


def _print_version(value: bool) -> None:
    if value:
        from swarmvlm import __version__

        typer.echo(f"swarmvlm {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    set_verbose(verbose)
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


runs.register(app)
vehicles.register(app)
operator.register(app)
perception.register(app)
evaluation.register(app)
app.add_typer(experience.app, name="experience")


def main() -> None:
    app()


__all__ = ["app", "main"]
