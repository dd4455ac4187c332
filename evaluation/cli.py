"""The ``eval``, ``tune`` and ``report`` sub-commands (``swarmvlm.cli.evaluation`` registers
them).

    swarmvlm eval --scenario case4 --trials 200 --workers 2 --params perceived --out runs/eval
    swarmvlm tune --scenario case6 --trials-per-candidate 8 --budget 30 --write
    swarmvlm report --suite paper --out docs/RESULTS.md

PyBullet, the pipeline, pyarrow and Optuna are imported inside the bodies, so ``swarmvlm --help``
stays fast and works where only the agents' extra is installed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from shared.runtime import fail as _fail

WorkersOpt = Annotated[
    int, typer.Option("--workers", "-j", help="Worker processes (local) or CPUs (local Ray).")
]
ExecutorOpt = Annotated[
    str,
    typer.Option("--executor", help="local (spawned processes) or ray (needs the ray extra)."),
]
AddressOpt = Annotated[
    str | None,
    typer.Option("--address", help="A Ray cluster's address (with --executor ray)."),
]


def r_of(x: dict[str, Any]) -> str:
    """A rate with its interval: ``k/n = 0.500 [0.300, 0.700]``."""
    return f"{x['k']}/{x['n']} = {x['rate']:.3f} [{x['wilson95'][0]:.3f}, {x['wilson95'][1]:.3f}]"


def _format_summary(name: str, s: dict[str, Any]) -> str:
    def r(key: str) -> str:
        return r_of(s[key])

    m = s["mean"]
    lines = [
        f"{name}: {s['trials']} trials",
        f"  success        {r('success')}",
        f"  clean success  {r('clean_success')}",
        f"  failures       {s['failures'] or 'none'}",
        f"  mean path      drone {m['drone_path_m']} m, robot {m['robot_path_m']} m",
        f"  mean deviation {m['max_deviation_m']} m, clearance {m['min_clearance_m']} m, "
        f"interventions {m['safety_interventions']}, time to goal {m['time_to_goal_s']} s",
        f"  smoothness     RMS jerk {m['rms_jerk_mps3']} m/s^3, formation error RMS "
        f"{m['formation_rms_m']} m (largest {m['formation_max_m']} m), "
        f"near misses {m['near_misses']}",
    ]
    if "perception" in s:
        p = s["perception"]
        lines.append(
            f"  perception     right {r_of(p['right'])}, confident but wrong "
            f"{r_of(p['wrong'])}, fallback {r_of(p['miss'])}; flown {p['cases']}"
        )
    return "\n".join(lines)


def eval_trials(
    scenario: Annotated[
        str,
        typer.Option(
            "--scenario",
            "-s",
            help="A family: case1..case6 or a stress family (cross, aisle, agile, clutter, "
            "degraded, mixed); a layout per seed.",
        ),
    ],
    trials: Annotated[int, typer.Option("--trials", "-n", help="Trials (seeds).")] = 200,
    workers: WorkersOpt = 1,
    params: Annotated[
        str,
        typer.Option(
            "--params",
            help="oracle (Table I's row of the family), oracle-experience (the experience "
            "database queried with the true scene), perceived or fixed:<case_id>.",
        ),
    ] = "oracle",
    cases: Annotated[
        str,
        typer.Option(
            "--cases",
            help="Where perceived answers take their parameters: experience (the shipped "
            "experience database) or paper (Table I's rows).",
        ),
    ] = "experience",
    ablate: Annotated[
        str | None,
        typer.Option(
            "--ablate",
            help="impedance (rigid follow instead of the link) or obstacle-links (off).",
        ),
    ] = None,
    follower: Annotated[
        str,
        typer.Option(
            "--follower", help="impedance (the method) or dwb (the baseline local planner)."
        ),
    ] = "impedance",
    seed_start: Annotated[int, typer.Option("--seed-start", help="First seed.")] = 0,
    lighting: Annotated[
        str,
        typer.Option("--lighting", help="good, poor or mixed (by seed), for --params perceived."),
    ] = "good",
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Directory for trials.parquet and summary.json."),
    ] = None,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
) -> None:
    """Run seeded trials of a family in parallel; one row per trial, rates with intervals."""
    from evaluation.trials import run_trials, specs_for, summarise, write_rows

    if lighting not in ("good", "poor", "mixed"):
        _fail(f"--lighting must be good, poor or mixed, got {lighting!r}")
    try:
        specs = specs_for(scenario, trials, params, ablate, seed_start, lighting, follower, cases)
        rows = run_trials(specs, workers, executor, address, progress, desc=f"eval {scenario}")
    except (ValueError, RuntimeError) as exc:
        _fail(str(exc))
    summary = {
        "scenario": scenario,
        "params": specs[0].params_mode,
        "cases": cases,
        "ablate": ablate,
        "follower": follower,
        "seeds": [seed_start, seed_start + trials - 1],
        **summarise(rows),
    }
    if out is not None:
        from shared.files import atomic_write

        out.mkdir(parents=True, exist_ok=True)
        write_rows(rows, out / "trials.parquet")
        text = json.dumps(summary, indent=2) + "\n"
        atomic_write(out / "summary.json", lambda fh: fh.write(text.encode()))
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(_format_summary(f"{scenario} ({summary['params']}, ablate {ablate})", summary))
        if out is not None:
            typer.echo(f"rows: {out / 'trials.parquet'}")


def tune(
    scenario: Annotated[str, typer.Option("--scenario", "-s", help="A family: case1..case6.")],
    trials_per_candidate: Annotated[
        int, typer.Option("--trials-per-candidate", help="Seeds each candidate is flown on.")
    ] = 8,
    budget: Annotated[int, typer.Option("--budget", help="Candidates to evaluate.")] = 30,
    holdout: Annotated[
        int, typer.Option("--holdout", help="Held-out seeds for the final comparison.")
    ] = 200,
    workers: WorkersOpt = 1,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    study_dir: Annotated[
        Path, typer.Option("--study-dir", help="Where the study lives (resumable).")
    ] = Path("runs/tune"),
    write: Annotated[
        bool,
        typer.Option("--write", help="Store the best as a new revision of the family's case."),
    ] = False,
    cases_path: Annotated[
        Path | None,
        typer.Option("--cases", help="The case database to write (default: the packaged one)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json")] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
) -> None:
    """Search m, k, d and f_coeff for a family with Optuna; compare the best with Table I."""
    from evaluation.tune import TuneConfig, run_tuning, write_tuned

    try:
        cfg = TuneConfig(
            scenario=scenario,
            trials_per_candidate=trials_per_candidate,
            budget=budget,
            holdout=holdout,
            workers=workers,
            executor=executor,
            address=address,
            study_dir=study_dir,
        )
        result = run_tuning(cfg, progress=progress)
    except (ValueError, RuntimeError) as exc:
        _fail(str(exc))
    if write:
        try:
            result["written"] = write_tuned(result, cases_path)
        except (ValueError, OSError) as exc:
            _fail(f"--write: {exc}")
    if as_json:
        typer.echo(json.dumps(result))
        return
    b, cmp_ = result["best"], result["holdout"]
    typer.echo(
        f"{scenario}: best of {result['candidates']} candidates: m={b['m']:.3f} k={b['k']:.3f} "
        f"d={b['d']:.3f} f_coeff={b['f_coeff']:.3f} (search score {b['score']:.3f})"
    )
    typer.echo(
        f"held-out seeds ({cmp_['n']}): score tuned {cmp_['tuned_score']:.3f} vs Table I "
        f"{cmp_['table_score']:.3f}; difference {cmp_['diff']['mean']:+.4f} "
        f"[{cmp_['diff']['lo']:+.4f}, {cmp_['diff']['hi']:+.4f}] (paired bootstrap 95%)"
    )
    if write:
        typer.echo(f"written: {result['written']}")


def report(
    suite: Annotated[
        str,
        typer.Option(
            "--suite",
            help="paper: the paper's evidence; stress: the sensitivity study over every family; "
            "method: perceived parameters from experience against Table I, the best fixed row "
            "and the truth, on held-out seeds.",
        ),
    ] = "paper",
    out: Annotated[Path | None, typer.Option("--out", help="The Markdown report.")] = None,
    workers: WorkersOpt = 2,
    scale: Annotated[
        float,
        typer.Option(
            "--scale",
            help="paper: fraction of the suite's trial counts (1.0: the full suite).",
        ),
    ] = 1.0,
    trials: Annotated[
        int, typer.Option("--trials", help="stress: held-out seeds per family and setting.")
    ] = 50,
    select: Annotated[
        int, typer.Option("--select", help="stress: selection seeds per family and row.")
    ] = 20,
    families: Annotated[
        str | None,
        typer.Option("--families", help="stress: a comma-separated subset of the families."),
    ] = None,
    smoke: Annotated[
        bool,
        typer.Option("--smoke", help="stress: cut every time limit to seconds (a pipeline check)."),
    ] = False,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    dwb: Annotated[
        bool, typer.Option("--dwb", help="method: fly the baseline planner on the same seeds too.")
    ] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
) -> None:
    """Reproduce the paper's tables and figures, or run the stress suite, into Markdown."""
    if suite == "method":
        import shlex
        import sys

        from evaluation.method_report import MethodConfig, run_method, write_method
        from evaluation.trials import ALL_FAMILIES

        fams = tuple(f.strip() for f in families.split(",")) if families else ALL_FAMILIES
        try:
            result = run_method(
                MethodConfig(fams, trials, workers, executor, address, dwb), progress
            )
        except (ValueError, RuntimeError) as exc:
            _fail(str(exc))
        target = out or Path("docs/METHOD.md")
        write_method(result, target, "swarmvlm " + shlex.join(sys.argv[1:]))
        typer.echo(f"wrote {target}")
        return
    if suite == "stress":
        import shlex
        import sys

        from evaluation.stress import StressConfig
        from evaluation.stress_render import write_stress
        from evaluation.trials import ALL_FAMILIES

        fams = tuple(f.strip() for f in families.split(",")) if families else ALL_FAMILIES
        try:
            scfg = StressConfig(
                trials=trials,
                select=select,
                workers=workers,
                executor=executor,
                address=address,
                families=fams,
                smoke=smoke,
            )
        except ValueError as exc:
            _fail(str(exc))
        command = "swarmvlm " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        path = write_stress(scfg, out or Path("docs/STRESS.md"), command, progress=progress)
        typer.echo(f"report: {path}")
        return
    from evaluation.report import SuiteConfig, write_report

    if suite != "paper":
        _fail(f"--suite must be paper, stress or method, got {suite!r}")
    if not 0.0 < scale <= 1.0:
        _fail(f"--scale must lie in (0, 1], got {scale}")
    cfg = SuiteConfig(scale=scale, workers=workers, executor=executor, address=address)
    path = write_report(cfg, out or Path("docs/RESULTS.md"), progress=progress)
    typer.echo(f"report: {path}")
