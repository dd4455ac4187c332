"""``swarmvlm experience build``: the experience database, flown on design seeds.

    swarmvlm experience build --families case1,case2,cross --budget 1300 --workers 2 \
        --out services/vlm_rag/data/experiences.json

Resumable: every trial goes to ``--journal`` as it finishes, and a second run flies only what
is missing (``--budget`` counts the journal's trials too). ``--executor ray`` spreads the
trials over a Ray cluster. The method is ``evaluation/experience.py``'s docstring.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from shared.runtime import fail as _fail

app = typer.Typer(help="The experience database: scenes and the sets that flew best on them.")


@app.command("build")
def build_cmd(
    families: Annotated[
        str, typer.Option("--families", help="Comma-separated families (case1..case6, cross, ...).")
    ],
    budget: Annotated[
        int, typer.Option("--budget", help="Trials in all, the journal's included.")
    ] = 1300,
    kinds: Annotated[int, typer.Option("--kinds", help="Kinds of scene per family.")] = 2,
    trials: Annotated[int, typer.Option("--trials", help="Seeds per kind and candidate.")] = 6,
    extra: Annotated[
        int, typer.Option("--extra", help="Drawn candidates beside Table I's six.")
    ] = 3,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 1,
    executor: Annotated[str, typer.Option("--executor", help="local or ray.")] = "local",
    address: Annotated[
        str | None, typer.Option("--address", help="A Ray cluster's address.")
    ] = None,
    journal: Annotated[
        Path, typer.Option("--journal", help="The resumable journal (JSON lines).")
    ] = Path("runs/experience/journal.jsonl"),
    out: Annotated[
        Path, typer.Option("--out", help="Where the database is written (atomically).")
    ] = Path("runs/experience/experiences.json"),
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
) -> None:
    """Fly the candidates on each family's kinds of scene and write the database."""
    from evaluation.experience import BuildConfig, build

    try:
        cfg = BuildConfig(
            tuple(f.strip() for f in families.split(",") if f.strip()),
            budget,
            kinds,
            trials,
            extra,
            workers,
            executor,
            address,
            journal,
            out,
        )
        db = build(cfg, progress)
    except (ValueError, RuntimeError) as exc:
        _fail(str(exc))
    typer.echo(f"{len(db.experiences)} experiences written to {out}")
    for e in db.experiences:
        ev = e.evidence
        typer.echo(
            f"  {e.id:24s} m={e.params.m} k={e.params.k} d={e.params.d} F={e.params.f_coeff}"
            f"  clean {ev.clean}/{ev.trials}  score {ev.score}"
        )
