"""Does choosing parameters from experience help, on held-out seeds? (``report --suite method``)

    swarmvlm report --suite method --out docs/METHOD.md --trials 50 --workers 2

For every family, on the same held-out seeds (from 20,000; lighting alternates good and poor by
seed, as in the stress suite), the method flies with:

- ``perceived``: perception on the trial's frames, parameters from the experience database;
- ``perceived (Table I)``: the same perception, parameters from Table I's row of the case;
- ``oracle-experience``: the experience database queried with the layout's true scene;
- for the families on the stress suite's frozen list, that family's best fixed row (chosen on
  the selection seeds by the stress suite's first full run, ``evaluation/frozen``);
- with ``dwb``, the baseline planner with the settings it had in that run.

Clean success (success with no safety-layer intervention and no collision) carries 95% Wilson
intervals; paired comparisons are exact two-sided McNemar tests on the same seeds. Nothing
here was tuned on these seeds: the experience database was built on design seeds, the best
fixed rows were chosen on selection seeds.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Any

from evaluation.seeds import HELD_OUT
from evaluation.stats import mcnemar_exact, wilson_interval
from evaluation.trials import ALL_FAMILIES, TrialSpec, run_trials

FROZEN = Path(__file__).resolve().parent / "frozen" / "stress_matters.json"
STRESS_JSON = Path(__file__).resolve().parents[1] / "docs" / "stress" / "stress.json"
SETTINGS: tuple[str, ...] = ("perceived", "perceived (Table I)", "oracle-experience")


@dataclass(frozen=True)
class MethodConfig:
    families: tuple[str, ...] = ALL_FAMILIES
    trials: int = 50
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    dwb: bool = False


def stress_families() -> dict[str, Any]:
    """The stress suite's first full run, per family (its best rows and settings)."""
    families: dict[str, Any] = json.loads(STRESS_JSON.read_text())["families"]
    return families


def frozen_best(stress: dict[str, Any] | None = None) -> dict[str, str]:
    """The frozen list's families and their best fixed row (from the stress suite's run)."""
    matters = json.loads(FROZEN.read_text())["matters"]
    stress = stress_families() if stress is None else stress
    return {f: stress[f]["best"] for f in matters}


def _spec(family: str, seed: int, setting: str) -> TrialSpec:
    light = ("good", "poor")[seed % 2]
    if setting == "perceived":
        return TrialSpec(family, seed, "perceived", lighting=light)
    if setting == "perceived (Table I)":
        return TrialSpec(family, seed, "perceived", lighting=light, params_from="paper")
    if setting == "oracle-experience":
        return TrialSpec(family, seed, "oracle-experience")
    if setting.startswith("fixed:"):
        return TrialSpec(family, seed, setting)
    if setting.startswith("dwb:"):
        return TrialSpec(family, seed, "fixed:" + setting[4:], follower="dwb")
    raise ValueError(f"unknown setting {setting!r}")


def run_method(cfg: MethodConfig, progress: bool = False) -> dict[str, Any]:
    stress = stress_families()
    best = frozen_best(stress)
    seeds = list(range(HELD_OUT.start, HELD_OUT.start + cfg.trials))
    plan: list[tuple[str, str]] = []
    for family in cfg.families:
        settings = list(SETTINGS)
        if family in best:
            settings.append(f"fixed:{best[family]}")
        if cfg.dwb:
            settings.append(f"dwb:{stress[family]['best']}")
        plan += [(family, s) for s in settings]
    specs = [_spec(f, seed, s) for f, s in plan for seed in seeds]
    t0 = time.perf_counter()
    rows = run_trials(specs, cfg.workers, cfg.executor, cfg.address, progress, "method")
    wall = time.perf_counter() - t0
    out: dict[str, Any] = {"families": {}, "seeds": [seeds[0], seeds[-1]], "wall_s": wall}
    for i, (family, setting) in enumerate(plan):
        chunk = rows[i * len(seeds) : (i + 1) * len(seeds)]
        fam = out["families"].setdefault(family, {"settings": {}, "rows": {}})
        fam["settings"][setting] = summary(chunk)
        fam["rows"][setting] = [bool(r["clean_success"]) for r in chunk]
    for family, fam in out["families"].items():
        r = fam["rows"]
        tests = {"vs Table I": mcnemar_exact(r["perceived"], r["perceived (Table I)"])}
        tests["vs oracle-experience"] = mcnemar_exact(r["perceived"], r["oracle-experience"])
        if family in best:
            tests["vs best fixed"] = mcnemar_exact(r["perceived"], r[f"fixed:{best[family]}"])
        fam["tests"] = tests
        fam["dwb_stress_run"] = stress.get(family, {}).get("settings", {}).get("dwb")
    return out


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        xs = [float(r[key]) for r in rows if r.get(key) is not None]
        return round(sum(xs) / len(xs), 4) if xs else None

    n = len(rows)
    clean = sum(bool(r["clean_success"]) for r in rows)
    ok = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_interval(clean, n)
    return {
        "n": n,
        "clean": clean,
        "clean_wilson95": [round(lo, 4), round(hi, 4)],
        "success": ok,
        "collisions": sum(int(r.get("collisions") or 0) > 0 for r in rows),
        "min_clearance_m": mean("min_clearance_m"),
        "rms_jerk_mps3": mean("rms_jerk_mps3"),
        "formation_rms_m": mean("formation_rms_m"),
        "time_to_goal_s": mean("time_to_goal_s"),
    }


def _pct(k: int, n: int, ci: list[float]) -> str:
    return f"{100 * k / n:.0f}% [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def _cell(settings: dict[str, Any], key: str) -> str:
    x = settings[key]
    return _pct(x["clean"], x["n"], x["clean_wilson95"])


def _pv(tests: dict[str, Any], name: str) -> str:
    if name not in tests:
        return "–"
    x = tests[name]
    return f"{x['p_value']:.3g} ({x['only_first']}/{x['only_second']})"


def render(result: dict[str, Any], command: str) -> str:
    lines = [
        "# The method on held-out seeds: crossing traffic and parameters from experience",
        "",
        f"Written by `{command}` on {date.today().isoformat()}, {platform.platform()}, "
        f"Python {platform.python_version()}; {result['wall_s'] / 60:.1f} min.",
        "",
        f"Held-out seeds {result['seeds'][0]:,}–{result['seeds'][1]:,} for every family and "
        "setting; lighting alternates good and poor by seed. Clean success with 95% Wilson "
        "intervals; p: exact two-sided McNemar on the same seeds (discordant pairs: perceived "
        "only / other only). The settings are defined in docs/EVALUATION.md.",
        "",
        "| family | perceived | perceived (Table I) | oracle-experience | best fixed row "
        "| p vs Table I | p vs best fixed | collisions (perceived / oracle-exp.) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for family, fam in result["families"].items():
        s, t = fam["settings"], fam["tests"]
        fixed = next((k for k in s if k.startswith("fixed:")), None)

        best_cell = "–" if fixed is None else f"{fixed[6:]}: {_cell(s, fixed)}"
        lines.append(
            f"| {family} | {_cell(s, 'perceived')} | {_cell(s, 'perceived (Table I)')} "
            f"| {_cell(s, 'oracle-experience')} | {best_cell} | {_pv(t, 'vs Table I')} "
            f"| {_pv(t, 'vs best fixed')} | {s['perceived']['collisions']} / "
            f"{s['oracle-experience']['collisions']} |"
        )
    lines += [
        "",
        "## Success, clearance, smoothness and time beside the baseline planner",
        "",
        "The DWB planner's figures are from the stress suite's run on the same seeds "
        "(docs/STRESS.md); its code has not changed since.",
        "",
        "| family | setting | success | clean | min clearance [m] | RMS jerk [m/s³] "
        "| formation RMS [m] | time to goal [s] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for family, fam in result["families"].items():
        for key in ("perceived", "oracle-experience"):
            x = fam["settings"][key]
            lines.append(
                f"| {family} | {key} | {x['success']}/{x['n']} | {x['clean']}/{x['n']} "
                f"| {x['min_clearance_m']} | {x['rms_jerk_mps3']} | {x['formation_rms_m']} "
                f"| {x['time_to_goal_s']} |"
            )
        d = fam.get("dwb_stress_run")
        if d:
            m = d["mean"]
            lines.append(
                f"| {family} | DWB planner (stress run) | {d['success']['k']}/{d['success']['n']} "
                f"| {d['clean_success']['k']}/{d['clean_success']['n']} | {m['min_clearance_m']} "
                f"| {m['rms_jerk_mps3']} | {m['formation_rms_m']} | {m['time_to_goal_s']} |"
            )
    return "\n".join(lines) + "\n"


def write_method(result: dict[str, Any], out: Path, command: str) -> None:
    from shared.files import atomic_write

    text = render(result, command)
    atomic_write(out, lambda fh: fh.write(text.encode()))
    data = out.parent / "method" / "method.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    body = json.dumps({"command": command, **result}, indent=1) + "\n"
    atomic_write(data, lambda fh: fh.write(body.encode()))
