"""The paper's evidence, reproduced from fresh runs: ``swarmvlm report --suite paper``.

    swarmvlm report --suite paper --out docs/RESULTS.md [--workers 2] [--scale 1.0]

What the suite runs (trial counts at ``--scale 1``; a smaller scale multiplies every count, and
the report says which scale it was made at):

- the four replicas ``case1``..``case4`` with oracle parameters, recorded (MCAP) and drawn: the
  paper's Tables II (deviation) and III (trajectory lengths) and its trajectory and velocity
  figures;
- navigation over :data:`SUCCESS_TRIALS` seeded layouts per family, for oracle parameters,
  perceived parameters (lighting alternating good and poor by seed) and the best single fixed
  case, on the same seeds; the fixed case is chosen beforehand from :data:`SELECT_TRIALS` trials
  per case on separate seeds spread over the families; oracle against perceived is tested with
  an exact one-sided paired (McNemar) test at 5%;
- perception accuracy by lighting on :data:`PERCEPTION_FRAMES` fresh frames per lighting
  (``swarmvlm perception-eval``);
- the ablations over :data:`ABLATION_TRIALS` seeds per family: a rigid follow in place of the
  impedance link, and no obstacle links;
- tuning per family (:mod:`evaluation.tune`) with :data:`TUNE_BUDGET` candidates of
  :data:`TUNE_TRIALS` seeds, and the paired bootstrap interval of the score difference against
  Table I on :data:`TUNE_HOLDOUT` held-out seeds.

All rates are clean-success rates (docs/DESIGN.md, "Metrics": the comparisons are judged on
clean success) with their success rates beside them, and 95% Wilson intervals.
"""

from __future__ import annotations

import json
import logging
import platform
import shutil
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from evaluation.seeds import HELD_OUT, SELECTION
from evaluation.stats import mcnemar_one_sided
from evaluation.trials import (
    FAMILIES,
    TrialSpec,
    family_case,
    run_trials,
    summarise,
)
from shared.params import CASE_IDS

logger = logging.getLogger(__name__)

SUCCESS_TRIALS = 200
SELECT_TRIALS = 50
ABLATION_TRIALS = 100
PERCEPTION_FRAMES = 300
TUNE_BUDGET = 12
TUNE_TRIALS = 6
TUNE_HOLDOUT = 200
# docs/DESIGN.md, "Seeds": choices on selection seeds, every reported figure on held-out ones
SELECT_SEED0 = SELECTION.start
HELD_OUT_SEED0 = HELD_OUT.start
PERCEPTION_SEED0 = HELD_OUT.start
REPLICAS = ("case1", "case2", "case3", "case4")

# the paper's reported results (docs/DESIGN.md, "Scenarios")
PAPER_DEVIATION = {"case1": 0.45, "case2": 0.45, "case3": 0.45, "case4": 0.43}
PAPER_LENGTHS = {
    "case1": (4.272, 5.593),
    "case2": (4.492, 5.822),
    "case3": (4.684, 5.634),
    "case4": (4.672, 5.710),
}
PAPER_SUCCESS = (11, 12)
PAPER_PERCEPTION = {"good": 0.80, "poor": 0.60}


@dataclass(frozen=True)
class SuiteConfig:
    scale: float = 1.0
    workers: int = 2
    executor: str = "local"
    address: str | None = None

    def n(self, full: int) -> int:
        return max(1, round(full * self.scale))


def _pct(r: dict[str, Any]) -> str:
    lo, hi = r["wilson95"]
    return f"{100 * r['rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] ({r['k']}/{r['n']})"


def _run(cfg: SuiteConfig, specs: list[TrialSpec], desc: str, progress: bool) -> list[Any]:
    return run_trials(specs, cfg.workers, cfg.executor, cfg.address, progress, desc=desc)


def run_replicas(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The four replicas with oracle parameters, recorded, with their figures."""
    from sim.records.plot import plot_trajectory, plot_velocity
    from sim.records.record import read_run
    from sim.runner import run_scenario
    from sim.scenarios import load_scenario

    res: dict[str, dict[str, Any]] = {}
    for name in REPLICAS:
        record = out_dir / f"{name}.mcap"
        summary = run_scenario(load_scenario(name), record=record)
        log = read_run(record)
        res[name] = {
            "summary": summary.as_dict(),
            "trajectory": plot_trajectory(log, out_dir / f"{name}_trajectory.png"),
            "velocity": plot_velocity(log, out_dir / f"{name}_velocity.png"),
        }
        record.unlink()  # the figures are what the report keeps
    return res


def bar_figure(
    path: Path,
    groups: list[str],
    series: dict[str, list[dict[str, Any]]],
    ylabel: str,
    title: str,
    reference: float | None = None,
    size: tuple[float, float] = (8, 3.6),
    legend_below: bool = False,
) -> Path:
    """Grouped bars of rates with their 95% Wilson intervals, one bar per series and group,
    written atomically as a PNG; ``legend_below`` puts the legend in a row under the axes
    (for many series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from shared.files import atomic_write

    fig, ax = plt.subplots(figsize=size, dpi=120)
    width = (0.85 if legend_below else 0.8) / max(len(series), 1)
    x = np.arange(len(groups))
    for i, (label, rates) in enumerate(series.items()):
        vals = np.array([r["rate"] or 0.0 for r in rates])
        lo = vals - np.array([r["wilson95"][0] for r in rates])
        hi = np.array([r["wilson95"][1] for r in rates]) - vals
        ax.bar(
            x + (i - (len(series) - 1) / 2) * width,
            vals,
            width,
            yerr=[lo, hi],
            label=label,
            capsize=1.5 if legend_below else 3,
            error_kw={"lw": 0.6} if legend_below else None,
        )
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=1, label="paper")
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if legend_below:
        ax.legend(ncol=len(series), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    else:
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)
    return path


def choose_fixed(cfg: SuiteConfig, progress: bool) -> dict[str, Any]:
    """The best single case of Table I over every family, on selection seeds."""
    n = cfg.n(SELECT_TRIALS)
    specs = [
        TrialSpec(FAMILIES[i % len(FAMILIES)], SELECT_SEED0 + i, f"fixed:{case_id}")
        for case_id in CASE_IDS
        for i in range(n)
    ]
    rows = _run(cfg, specs, "choose the fixed case", progress)
    by_case = {c: summarise([r for r in rows if r["case_id"] == c]) for c in CASE_IDS}
    best = max(
        CASE_IDS, key=lambda c: (by_case[c]["clean_success"]["k"], by_case[c]["success"]["k"])
    )
    return {"best": best, "per_case": by_case, "trials_per_case": n}


def run_suite(cfg: SuiteConfig, out_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Every run of the suite; returns the figures the report is written from."""
    from evaluation.detector.cli import run_perception_eval
    from evaluation.tune import TuneConfig, run_tuning

    t0 = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"scale": cfg.scale, "workers": cfg.workers}
    res["replicas"] = run_replicas(out_dir)
    fixed = choose_fixed(cfg, progress)
    res["fixed"] = fixed
    n = cfg.n(SUCCESS_TRIALS)
    modes = {"oracle": "oracle", "perceived": "perceived", "fixed": f"fixed:{fixed['best']}"}
    nav: dict[str, dict[str, Any]] = {}
    for fam in FAMILIES:
        nav[fam] = {}
        for label, mode in modes.items():
            specs = [
                TrialSpec(fam, s, mode, lighting=("good", "poor")[s % 2])
                for s in range(HELD_OUT_SEED0, HELD_OUT_SEED0 + n)
            ]
            rows = _run(cfg, specs, f"{fam} {label}", progress)
            nav[fam][label] = {"rows": rows, "summary": summarise(rows)}
        nav[fam]["test"] = mcnemar_one_sided(
            [r["clean_success"] for r in nav[fam]["oracle"]["rows"]],
            [r["clean_success"] for r in nav[fam]["perceived"]["rows"]],
        )
    res["navigation"] = nav
    n_abl = cfg.n(ABLATION_TRIALS)
    abl: dict[str, dict[str, Any]] = {}
    for fam in FAMILIES:
        # the oracle rows of the same seeds come from the navigation runs
        base = [r for r in nav[fam]["oracle"]["rows"] if r["seed"] < HELD_OUT_SEED0 + n_abl]
        abl[fam] = {"full method": summarise(base)}
        for part in ("impedance", "obstacle-links"):
            specs = [
                TrialSpec(fam, s, "oracle", part)
                for s in range(HELD_OUT_SEED0, HELD_OUT_SEED0 + n_abl)
            ]
            abl[fam][f"no {part}"] = summarise(_run(cfg, specs, f"{fam} no {part}", progress))
    res["ablations"] = {"trials": n_abl, "families": abl}
    res["perception"] = run_perception_eval(
        frames_per_lighting=cfg.n(PERCEPTION_FRAMES),
        seed_start=PERCEPTION_SEED0,
        workers=cfg.workers,
        progress=progress,
    )
    tuning: dict[str, Any] = {}
    # fresh studies: a journal left by an earlier report would be resumed, not re-run
    shutil.rmtree(out_dir / "tune", ignore_errors=True)
    for fam in FAMILIES:
        tcfg = TuneConfig(
            scenario=fam,
            trials_per_candidate=TUNE_TRIALS,
            budget=cfg.n(TUNE_BUDGET),
            holdout=cfg.n(TUNE_HOLDOUT),
            workers=cfg.workers,
            executor=cfg.executor,
            address=cfg.address,
            study_dir=out_dir / "tune",
        )
        tuning[fam] = run_tuning(tcfg, progress=progress)
    res["tuning"] = tuning
    res["wall_s"] = time.monotonic() - t0
    # the figures of the report
    groups = [f"{f} ({family_case(f)})" for f in FAMILIES]
    res["success_figure"] = bar_figure(
        out_dir / "success_by_family.png",
        groups,
        {m: [nav[f][m]["summary"]["clean_success"] for f in FAMILIES] for m in modes},
        "clean success",
        "Navigation by family (95% Wilson intervals)",
        reference=PAPER_SUCCESS[0] / PAPER_SUCCESS[1],
    )
    light = res["perception"]["lighting"]
    res["perception_figure"] = bar_figure(
        out_dir / "perception_by_lighting.png",
        ["good", "poor"],
        {
            "this project": [
                {
                    "rate": light[x]["accuracy"],
                    "wilson95": light[x]["wilson95"],
                }
                for x in ("good", "poor")
            ],
        },
        "case accuracy",
        "Perception by lighting (paper: 80% / 60%)",
    )
    return res


def render(res: dict[str, Any], out: Path) -> str:
    """The Markdown report of a suite's results; figure links relative to ``out``."""
    fig_dir = Path(res["replicas"]["case1"]["trajectory"]).parent

    def rel(p: Any) -> str:
        return str(Path(p).resolve().relative_to(out.resolve().parent))

    scale = res["scale"]
    lines = [
        "# Results: the paper's evidence, reproduced",
        "",
        f"Generated by `swarmvlm report --suite paper --out {out.name}"
        + (f" --scale {scale}" if scale != 1.0 else "")
        + f" --workers {res['workers']}` on {datetime.now(UTC).date().isoformat()}, "
        f"{platform.platform()}, Python {platform.python_version()}, in "
        f"{res['wall_s'] / 60:.1f} min.",
    ]
    if scale != 1.0:
        lines += [
            "",
            f"**This report was made at scale {scale}**: every trial count below is "
            f"{scale:g} × the full suite's (200 navigation trials per family and mode, 100 per "
            "ablation, 300 perception frames per lighting). Its intervals are correspondingly "
            "wider; `swarmvlm report --suite paper` makes the full one.",
        ]
    lines += [
        "",
        "Rates are over seeded layouts of each family (a new layout per seed), with 95% Wilson "
        'intervals. "Clean" success is success without a single safety-layer intervention '
        '(docs/DESIGN.md, "Metrics"); the comparisons are judged on it. '
        "The paper's figures come from 12 "
        "real-world trials and its own hand-built scenes; these come from this project's "
        "simulator, so they show the method's behaviour here, not a re-run of the paper's "
        "hardware.",
        "",
        "## Tables II and III: the four replicas (oracle parameters)",
        "",
        "| replica | max deviation [m] (paper) | drone path [m] (paper) | robot path [m] (paper) | "
        "outcome |",
        "|---|---|---|---|---|",
    ]
    for name in REPLICAS:
        s = res["replicas"][name]["summary"]
        d, r = PAPER_LENGTHS[name]
        lines.append(
            f"| {name} | {s['max_deviation_m']:.3f} ({PAPER_DEVIATION[name]:.2f}) | "
            f"{s['drone_path_m']:.3f} ({d:.3f}) | {s['robot_path_m']:.3f} ({r:.3f}) | "
            f"{s['reason']}, {s['safety_interventions']} interventions |"
        )
    lines += ["", "Trajectories (drone, robot, obstacle links) and velocity profiles:", ""]
    for name in REPLICAS:
        rep = res["replicas"][name]
        lines.append(
            f"![{name} trajectory]({rel(rep['trajectory'])}) "
            f"![{name} velocity]({rel(rep['velocity'])})"
        )
    fixed = res["fixed"]
    lines += [
        "",
        "## Navigation success by family",
        "",
        f"The paper: {PAPER_SUCCESS[0]} of {PAPER_SUCCESS[1]} real trials "
        f"({100 * PAPER_SUCCESS[0] / PAPER_SUCCESS[1]:.0f}%). The best single fixed case, chosen "
        f"on {fixed['trials_per_case']} separate trials per case spread over the families, is "
        f"**{fixed['best']}**. Perceived parameters come from the detector backend's answer on "
        'each trial\'s own frames (lighting alternating good and poor by seed). "p" is the exact '
        "one-sided paired test that perceived does worse than oracle (significant below 0.05).",
        "",
        "| family | oracle clean | perceived clean | fixed clean | oracle / perceived success "
        "| p (perceived < oracle) |",
        "|---|---|---|---|---|---|",
    ]
    nav = res["navigation"]
    for fam in FAMILIES:
        o, p, f = (nav[fam][m]["summary"] for m in ("oracle", "perceived", "fixed"))
        t = nav[fam]["test"]
        lines.append(
            f"| {fam} ({family_case(fam)}) | {_pct(o['clean_success'])} | "
            f"{_pct(p['clean_success'])} | {_pct(f['clean_success'])} | "
            f"{100 * o['success']['rate']:.1f}% / {100 * p['success']['rate']:.1f}% | "
            f"{t['p_value']:.3g} |"
        )
    below = [
        fam for fam in FAMILIES if nav[fam]["oracle"]["summary"]["clean_success"]["rate"] < 0.99
    ]
    worse = [fam for fam in FAMILIES if nav[fam]["test"]["p_value"] < 0.05]
    lines += [
        "",
        f"![success by family]({rel(res['success_figure'])})",
        "",
        "Criteria: oracle clean success at least 99% in every family — "
        + ("met." if not below else f"**not met** in {', '.join(below)}.")
        + " Perceived not significantly lower than oracle — "
        + ("met in every family." if not worse else f"**not met** in {', '.join(worse)}.")
        + " Failures by reason:",
        "",
    ]
    for fam in FAMILIES:
        parts = ", ".join(
            f"{m}: {nav[fam][m]['summary']['failures'] or 'none'}"
            for m in ("oracle", "perceived", "fixed")
        )
        lines.append(f"- {fam}: {parts}")
    light = res["perception"]["lighting"]
    lines += [
        "",
        "## Perception by lighting",
        "",
        f"{light['good']['requests']} requests per lighting on fresh seeds from "
        f"{PERCEPTION_SEED0} (the detector backend; as `swarmvlm perception-eval`):",
        "",
        "| lighting | this project | paper |",
        "|---|---|---|",
    ]
    for x in ("good", "poor"):
        lo, hi = light[x]["wilson95"]
        lines.append(
            f"| {x} | {100 * light[x]['accuracy']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] "
            f"({light[x]['requests']} requests) | {100 * PAPER_PERCEPTION[x]:.0f}% |"
        )
    lines += ["", f"![perception by lighting]({rel(res['perception_figure'])})", ""]
    abl = res["ablations"]
    lines += [
        "## Ablations",
        "",
        f"{abl['trials']} seeds per family, oracle parameters, the same seeds for each column. "
        '"no impedance": the robot follows the drone rigidly (its reference is the drone\'s '
        'position plus the obstacle deflection); "no obstacle-links": the robot forms no links '
        "to short obstacles (the safety layer still keeps it off them).",
        "",
        "| family | full method clean | no impedance clean | no obstacle links clean |",
        "|---|---|---|---|",
    ]
    for fam in FAMILIES:
        a = abl["families"][fam]
        lines.append(
            f"| {fam} | {_pct(a['full method']['clean_success'])} | "
            f"{_pct(a['no impedance']['clean_success'])} | "
            f"{_pct(a['no obstacle-links']['clean_success'])} |"
        )
    lines += [
        "",
        "## Tuning",
        "",
        "`swarmvlm tune` per family (Optuna TPE over m, k, d, f_coeff, Table I's row as the first "
        "candidate; score in `evaluation/tune.py`): the best candidate against Table I on "
        "held-out seeds, "
        "paired 95% bootstrap interval of the per-seed score difference.",
        "",
        "| family | candidates × seeds | tuned m, k, d, f_coeff | score tuned / Table I | "
        "difference [95% CI] | clean success tuned / Table I |",
        "|---|---|---|---|---|---|",
    ]
    above = []
    for fam in FAMILIES:
        t = res["tuning"][fam]
        b, h = t["best"], t["holdout"]
        if h["diff"]["lo"] > 0:
            above.append(fam)
        lines.append(
            f"| {fam} | {t['candidates']} × {t['trials_per_candidate']} | "
            f"{b['m']:.2f}, {b['k']:.2f}, {b['d']:.2f}, {b['f_coeff']:.2f} | "
            f"{h['tuned_score']:.3f} / {h['table_score']:.3f} | {h['diff']['mean']:+.4f} "
            f"[{h['diff']['lo']:+.4f}, {h['diff']['hi']:+.4f}] | "
            f"{100 * h['tuned_success']:.1f}% / {100 * h['table_success']:.1f}% |"
        )
    lines += [
        "",
        "Families where the interval lies above 0: "
        + (", ".join(above) if above else "none")
        + (
            "."
            if above
            else ". Table I's rows already give (near-)perfect clean success on this simulator's "
            "layouts, so the score has little room to rise; the search only trades clearance, "
            "deviation and time, whose differences are within the held-out noise."
        ),
        "",
        f"Figures and tables above are written by `evaluation/report.py`; the raw figures are in "
        f"`{fig_dir.name}/`.",
        "",
    ]
    return "\n".join(lines)


def write_report(cfg: SuiteConfig, out: Path, progress: bool = True) -> Path:
    """Run the suite and write the report (and its figures beside it, in ``results/``)."""
    from shared.files import atomic_write

    fig_dir = out.parent / "results"
    res = run_suite(cfg, fig_dir, progress)
    text = render(res, out)
    atomic_write(out, lambda fh: fh.write(text.encode("utf-8")))
    raw = {
        k: v
        for k, v in res.items()
        if k not in ("navigation", "replicas", "success_figure", "perception_figure")
    }
    raw["navigation"] = {
        f: {m: v["summary"] if m != "test" else v for m, v in d.items()}
        for f, d in res["navigation"].items()
    }
    raw["replicas"] = {k: v["summary"] for k, v in res["replicas"].items()}
    blob = json.dumps(raw, indent=1, default=str) + "\n"
    atomic_write(fig_dir / "results.json", lambda fh: fh.write(blob.encode("utf-8")))
    return out
