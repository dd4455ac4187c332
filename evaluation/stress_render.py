"""The sensitivity study's report as Markdown, its figure, and ``write_stress``, which runs the
study (``evaluation.stress``) and writes them."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from evaluation.stress import (
    ALPHA,
    FROZEN,
    METRICS,
    ROWS,
    StressConfig,
    freeze,
    machine,
    run_stress,
)

LABELS = {
    **{r: r.split(":")[1] for r in ROWS},
    "oracle": "oracle",
    "rigid": "rigid",
    "no links": "no links",
    "dwb": "DWB planner",
    "perceived": "perceived",
}


def _pct(r: dict[str, Any]) -> str:
    lo, hi = r["wilson95"]
    return f"{100 * r['rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _p(test: dict[str, Any] | None) -> str:
    if test is None:
        return "–"
    return f"{test['p_value']:.3g} ({test['only_first']}/{test['only_second']})"


def _num(x: Any, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def figure(res: dict[str, Any], path: Path) -> Path:
    """Clean success per family and setting, with 95 % Wilson intervals."""
    from evaluation.report import bar_figure

    fams = list(res["families"])
    settings = [s for s in LABELS if s != "oracle"]
    return bar_figure(
        path,
        fams,
        {
            LABELS[s]: [res["families"][f]["settings"][s]["clean_success"] for f in fams]
            for s in settings
        },
        "clean success",
        "Clean success per family and setting (held-out seeds, 95% Wilson intervals)",
        size=(14, 4.2),
        legend_below=True,
    )


def _family_table(name: str, d: dict[str, Any]) -> list[str]:
    lines = [
        f"### {name}",
        "",
        f"Best fixed row on the selection seeds: **{d['best']}**. Held-out seeds "
        f"{d['seeds'][0]:,}–{d['seeds'][1]:,}.",
        "",
        "| setting | clean success | success | failures | min clearance [m] | near misses "
        "| RMS jerk [m/s³] | formation RMS [m] | time to goal [s] | vs oracle p | vs best p |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s, summ in d["settings"].items():
        m = summ["mean"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(summ["failures"].items())) or "none"
        vs_o = None if d["vs_oracle"] is None else d["vs_oracle"].get(s)
        vs_b = d["vs_best"].get(s)
        cells = [
            LABELS[s],
            _pct(summ["clean_success"]),
            _pct(summ["success"]),
            fails,
            *(_num(m[k]) for k in METRICS),
            _p(vs_o),
            _p(vs_b),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if "perception" in d["settings"].get("perceived", {}):
        p = d["settings"]["perceived"]["perception"]
        lines += [
            "",
            f"Perception (strict): right {_pct(p['right'])}, confident but wrong "
            f"{_pct(p['wrong'])}, fallback {_pct(p['miss'])}; cases flown {p['cases']}.",
        ]
    return [*lines, ""]


def render(res: dict[str, Any], out: Path) -> str:
    """The report; the figure's link is relative to ``out``."""
    fams = res["families"]
    b = res["budget"]
    frozen = res["frozen"]
    cfg = res["config"]
    fig = Path(res["figure"])
    try:
        fig_rel = fig.relative_to(out.parent)
    except ValueError:
        fig_rel = fig
    lines = [
        "# Stress suite: does the choice of parameters matter, and does the method beat a "
        "standard planner?",
        "",
        f"Written by `{res['command']}` on {res['date']}, {res['machine']}.",
        "",
        "Every figure below comes from the held-out seeds (20,000 and up), the same seeds for "
        "every setting of a family; the best fixed row was chosen on selection seeds "
        "(10,000 and up). Rates are clean success (success without any safety-layer "
        "intervention) with 95% Wilson intervals; p-values are exact two-sided McNemar tests "
        "on the same seeds, with the discordant pairs (first only / second only) in brackets. "
        "The settings and families are defined in docs/EVALUATION.md and docs/DESIGN.md.",
        "",
    ]
    if cfg["smoke"]:
        lines += [
            "**A smoke run** (time limits cut to a few seconds): nothing here measures the "
            "method, and nothing was frozen.",
            "",
        ]
    lines += [
        "## Budget",
        "",
        f"{b['trials']} trials ({cfg['trials']} held-out seeds per family and setting, "
        f"{cfg['select']} selection seeds per family and row) in {b['wall_min']} min with "
        f"`--workers {cfg['workers']}` ({cfg['executor']} executor): {b['trials_per_minute']} "
        f"trials per minute. At that pace a {b['budget_min']:.0f}-minute budget holds "
        f"{b['seeds_per_setting_in_budget']} held-out seeds per family and setting.",
        "",
        "| family | " + " | ".join(fams) + " |",
        "| --- | " + " | ".join("---" for _ in fams) + " |",
        "| trials per minute | " + " | ".join(str(b["per_family"][f]) for f in fams) + " |",
        "",
        "## Does the choice of parameters matter?",
        "",
        f"Cochran's Q across the six rows of Table I on clean success, per family; Holm's "
        f"correction over the {len(fams)} families, α = {ALPHA}.",
        "",
        "| family | Q | df | informative seeds | p | Holm-adjusted p | matters |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for f, d in fams.items():
        c, h = d["cochran"], res["holm"][f]
        lines.append(
            f"| {f} | {c['q']:.2f} | {c['df']} | {c['informative_trials']} | "
            f"{c['p_value']:.3g} | {h['adjusted']:.3g} | {'yes' if h['rejected'] else 'no'} |"
        )
    now = ", ".join(res["matters"]) or "none"
    lines += ["", f"This run: the choice matters in **{now}**.", ""]
    if frozen.get("matters") is not None:
        listed = ", ".join(frozen["matters"]) or "none"
        lines += [
            f"**Frozen list** (first full run, {frozen['date']}, `{frozen['command']}`, "
            f"{frozen['trials_per_setting']} seeds per setting): **{listed}**. It is kept in "
            f"`{FROZEN.relative_to(FROZEN.parents[2])}` and later work is judged against it.",
            "",
        ]
    else:
        lines += [f"Frozen list: {frozen.get('note', 'none')}.", ""]
    lines += ["## Clean success per family and setting", "", f"![clean success]({fig_rel})", ""]
    lines += ["| family | " + " | ".join(LABELS[s] for s in LABELS) + " |"]
    lines += ["| --- | " + " | ".join("---" for _ in LABELS) + " |"]
    for f, d in fams.items():
        cells = [
            _pct(d["settings"][s]["clean_success"]) if s in d["settings"] else "–" for s in LABELS
        ]
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    lines += ["", "## Per family", ""]
    for f, d in fams.items():
        lines += _family_table(f, d)
    return "\n".join(lines)


def write_stress(cfg: StressConfig, out: Path, command: str, progress: bool = True) -> Path:
    """Run the study and write the report, its figure and its raw figures."""
    from shared.files import atomic_write

    res = run_stress(cfg, progress)
    res["frozen"] = freeze(res, command)
    res["command"] = command
    res["machine"] = machine()
    res["date"] = datetime.now(UTC).strftime("%Y-%m-%d")
    fig_dir = out.parent / "stress"
    fig_dir.mkdir(parents=True, exist_ok=True)
    res["figure"] = str(figure(res, fig_dir / "clean_success.png"))
    text = render(res, out)
    atomic_write(out, lambda fh: fh.write(text.encode("utf-8")))
    blob = json.dumps(res, indent=1, default=str) + "\n"
    atomic_write(fig_dir / "stress.json", lambda fh: fh.write(blob.encode("utf-8")))
    return out
