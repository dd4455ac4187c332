"""The sensitivity study: ``swarmvlm report --suite stress --out docs/STRESS.md``.

For every family (the paper's six and the stress families of docs/DESIGN.md, "Scenarios"),
on the same held-out seeds (20,000 and up) for every setting:

- each row of Table I (``fixed:I`` .. ``fixed:VI``);
- ``oracle``: the layout's own row, where the family has one (the six, and ``degraded``);
  for the six it is the same trials as the fixed row of the family's case;
- ``rigid``: a rigid follow in place of the impedance link, with the family's best fixed row;
- ``no links``: the obstacle links switched off, with the family's best fixed row;
- ``dwb``: the baseline local planner (``agents.robot.local_planner``) on the robot;
- ``perceived``: the parameters perception chooses from the trial's own frames (lighting
  alternating good and poor by seed).

The best fixed row is chosen per family on selection seeds (10,000 and up) before any
held-out trial is flown. Every setting's clean success carries a 95 % Wilson interval, and
exact two-sided McNemar tests compare it, seed by seed, with the oracle and with the best
fixed row. Whether the choice of parameters matters in a family is Cochran's Q test across
the six rows on clean success, Holm-corrected over the families at alpha = 0.05. The list of
families where it matters is frozen (``FROZEN``) the first time the full suite runs; later
runs print their own list beside it, and later work is judged against the frozen one.

The study measures the trials per minute of every family and setting and prints the budget:
the wall time of the run and the seeds per setting that 90 minutes would buy on this machine.
"""

from __future__ import annotations

import json
import logging
import platform
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from evaluation.seeds import HELD_OUT, SELECTION, take
from evaluation.stats import cochran_q, holm, mcnemar_exact
from evaluation.trials import ALL_FAMILIES, TrialSpec, has_oracle, run_trials, summarise
from shared.params import CASE_IDS

logger = logging.getLogger(__name__)

# the frozen list of families where the choice of parameters matters, with how it was made
FROZEN = Path(__file__).resolve().parent / "frozen" / "stress_matters.json"
ROWS: tuple[str, ...] = tuple(f"fixed:{c}" for c in CASE_IDS)
SETTINGS: tuple[str, ...] = (*ROWS, "oracle", "rigid", "no links", "dwb", "perceived")
ALPHA = 0.05
BUDGET_MIN = 90.0
# a smoke run cuts every layout's time limit to this [s]
SMOKE_LIMIT_S = 0.25
# the metrics the tables show, beside the rates
METRICS: tuple[str, ...] = (
    "min_clearance_m",
    "near_misses",
    "rms_jerk_mps3",
    "formation_rms_m",
    "time_to_goal_s",
)


@dataclass(frozen=True)
class StressConfig:
    # held-out trials per family and setting
    trials: int = 50
    # selection trials per family and row of Table I
    select: int = 20
    workers: int = 2
    executor: str = "local"
    address: str | None = None
    families: tuple[str, ...] = ALL_FAMILIES
    # a smoke run: every time limit cut to SMOKE_LIMIT_S; nothing is frozen
    smoke: bool = False

    def __post_init__(self) -> None:
        if self.trials < 1 or self.select < 1:
            raise ValueError("--trials and --select must be at least 1")
        for f in self.families:
            if f not in ALL_FAMILIES:
                raise ValueError(f"unknown family {f!r}: expected one of {', '.join(ALL_FAMILIES)}")


def _spec(cfg: StressConfig, family: str, seed: int, setting: str, best: str) -> TrialSpec:
    limit = SMOKE_LIMIT_S if cfg.smoke else None
    light = ("good", "poor")[seed % 2]
    if setting in ROWS or setting in ("oracle", "perceived"):
        return TrialSpec(family, seed, setting, lighting=light, time_limit_s=limit)
    if setting == "rigid":
        return TrialSpec(family, seed, f"fixed:{best}", "impedance", time_limit_s=limit)
    if setting == "no links":
        return TrialSpec(family, seed, f"fixed:{best}", "obstacle-links", time_limit_s=limit)
    if setting == "dwb":
        return TrialSpec(family, seed, f"fixed:{best}", follower="dwb", time_limit_s=limit)
    raise ValueError(f"unknown setting {setting!r}")


def _settings_for(family: str) -> list[str]:
    return [s for s in SETTINGS if s != "oracle" or has_oracle(family)]


def _oracle_row(family: str) -> str | None:
    """The fixed row whose trials are the family's oracle trials (the six families' own
    case), or None where the oracle flies on its own (``degraded``: per layout) or not at all."""
    from sim.scenarios import FAMILY_OF

    return f"fixed:{FAMILY_OF[family]}" if family in FAMILY_OF else None


def _run(cfg: StressConfig, specs: list[TrialSpec], desc: str, progress: bool) -> list[Any]:
    return run_trials(specs, cfg.workers, cfg.executor, cfg.address, progress, desc=desc)


def choose_best(
    cfg: StressConfig, family: str, progress: bool
) -> tuple[str, dict[str, Any], float]:
    """The family's best fixed row on selection seeds (clean successes, then successes, then
    fewer safety interventions); with the per-row summaries and the wall time taken."""
    seeds = take(SELECTION, cfg.select)
    specs = [_spec(cfg, family, s, row, "III") for row in ROWS for s in seeds]
    t0 = time.monotonic()
    rows = _run(cfg, specs, f"{family}: select", progress)
    wall = time.monotonic() - t0
    per = {c: summarise([r for r in rows if r["case_id"] == c]) for c in CASE_IDS}

    def key(c: str) -> tuple[int, int, float]:
        s = per[c]
        return (
            s["clean_success"]["k"],
            s["success"]["k"],
            -(s["mean"]["safety_interventions"] or 0.0),
        )

    return max(CASE_IDS, key=key), per, wall


def run_family(cfg: StressConfig, family: str, progress: bool) -> dict[str, Any]:
    """Selection, then every setting on the held-out seeds, then the tests."""
    best, select, select_wall = choose_best(cfg, family, progress)
    seeds = take(HELD_OUT, cfg.trials)
    out: dict[str, Any] = {"best": best, "selection": select, "settings": {}, "seconds": {}}
    rows_of: dict[str, list[dict[str, Any]]] = {}
    # every setting's trials in one batch, so the workers stay busy
    same_as = _oracle_row(family)
    flown = [s for s in _settings_for(family) if not (s == "oracle" and same_as)]
    specs = [_spec(cfg, family, seed, setting, best) for setting in flown for seed in seeds]
    t0 = time.monotonic()
    rows = _run(cfg, specs, f"{family}: held-out", progress)
    out["seconds"]["held_out"] = time.monotonic() - t0
    for i, setting in enumerate(flown):
        rows_of[setting] = rows[i * len(seeds) : (i + 1) * len(seeds)]
    if same_as:
        rows_of["oracle"] = rows_of[same_as]
    out["flown"] = len(specs)
    for setting in _settings_for(family):
        out["settings"][setting] = summarise(rows_of[setting])
    out["seconds"]["selection"] = select_wall

    def clean(setting: str) -> list[bool]:
        return [bool(r["clean_success"]) for r in rows_of[setting]]

    out["vs_oracle"] = (
        {s: mcnemar_exact(clean("oracle"), clean(s)) for s in rows_of if s != "oracle"}
        if "oracle" in rows_of
        else None
    )
    ref = f"fixed:{best}"
    out["vs_best"] = {s: mcnemar_exact(clean(ref), clean(s)) for s in rows_of if s != ref}
    out["cochran"] = cochran_q([clean(r) for r in ROWS])
    out["trials"] = cfg.trials
    out["seeds"] = [seeds.start, seeds.stop - 1]
    return out


def run_stress(cfg: StressConfig, progress: bool = True) -> dict[str, Any]:
    """The whole study; returns the figures the report is written from."""
    t0 = time.monotonic()
    res: dict[str, Any] = {
        "config": {
            "trials": cfg.trials,
            "select": cfg.select,
            "workers": cfg.workers,
            "executor": cfg.executor,
            "smoke": cfg.smoke,
        },
        "families": {},
    }
    for family in cfg.families:
        res["families"][family] = run_family(cfg, family, progress)
    fams = res["families"]
    res["holm"] = holm({f: fams[f]["cochran"]["p_value"] for f in fams}, ALPHA)
    res["matters"] = [f for f in cfg.families if res["holm"][f]["rejected"]]
    res["wall_s"] = time.monotonic() - t0
    res["budget"] = budget(res)
    return res


def budget(res: dict[str, Any]) -> dict[str, Any]:
    """Trials per minute, per family and overall, and the held-out seeds per setting that
    ``BUDGET_MIN`` minutes would buy at that pace (selection kept at its size)."""
    per: dict[str, float] = {}
    total_trials = 0
    total_s = 0.0
    held_s = 0.0
    held_trials = 0
    select_s = 0.0
    for f, d in res["families"].items():
        secs = d["seconds"]["held_out"] + d["seconds"]["selection"]
        n_held = d["flown"]
        n_sel = res["config"]["select"] * len(ROWS)
        per[f] = round(60.0 * (n_held + n_sel) / secs, 1) if secs > 0 else 0.0
        total_trials += n_held + n_sel
        total_s += secs
        held_s += d["seconds"]["held_out"]
        held_trials += n_held
        select_s += d["seconds"]["selection"]
    per_min = 60.0 * total_trials / total_s if total_s else 0.0
    held_per_setting = held_trials / max(1, res["config"]["trials"])
    left_s = BUDGET_MIN * 60.0 - select_s
    fits = int(left_s / (held_s / held_trials) / held_per_setting) if held_trials else 0
    return {
        "trials": total_trials,
        "trials_per_minute": round(per_min, 1),
        "per_family": per,
        "wall_min": round(res["wall_s"] / 60.0, 1),
        "budget_min": BUDGET_MIN,
        "seeds_per_setting_in_budget": fits,
    }


def freeze(res: dict[str, Any], command: str) -> dict[str, Any]:
    """The frozen list: read it if it exists, else write this run's (never from a smoke run)."""
    from shared.files import atomic_write

    if FROZEN.exists():
        frozen: dict[str, Any] = json.loads(FROZEN.read_text())
        return frozen
    if res["config"]["smoke"] or set(res["families"]) != set(ALL_FAMILIES):
        return {"matters": None, "note": "not frozen: a smoke or partial run"}
    frozen = {
        "matters": res["matters"],
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "command": command,
        "trials_per_setting": res["config"]["trials"],
        "alpha": ALPHA,
        "test": "Cochran's Q across the six rows of Table I on clean success, Holm-corrected",
    }
    FROZEN.parent.mkdir(parents=True, exist_ok=True)
    blob = json.dumps(frozen, indent=1) + "\n"
    atomic_write(FROZEN, lambda fh: fh.write(blob.encode("utf-8")))
    return frozen


def machine() -> str:
    import os

    return f"{platform.system()} {platform.release()}, {os.cpu_count()} CPUs, Python " + (
        platform.python_version()
    )
