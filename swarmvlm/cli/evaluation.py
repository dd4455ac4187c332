"""Evaluation: ``eval`` (seeded trials in parallel), ``tune`` (parameter search on the design
range) and ``report`` (the results page and its figures). The commands live with the
evaluation harness (``evaluation.cli``); PyBullet, pyarrow and Optuna load when they run.

    swarmvlm eval --scenario case6 --trials 50 --params fixed:III
    swarmvlm report --out docs/RESULTS.md
"""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    from evaluation.cli import eval_trials, report, tune

    app.command("eval")(eval_trials)
    app.command("tune")(tune)
    app.command("report")(report)
