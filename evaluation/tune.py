"""Tuning the impedance parameters of a family in simulation (Optuna).

    swarmvlm tune --scenario case6 --trials-per-candidate 8 --budget 30 --write

The paper tuned Table I by hand. Here a TPE search over m, k, d (log scale) and f_coeff flies
every candidate on the same ``trials_per_candidate`` seeds of the family and maximises the mean
of :func:`trial_score`. The study lives in a journal file under ``study_dir``, so a stopped
search resumes where it was (``budget`` counts all candidates, earlier ones included). Search
seeds start at :data:`SEARCH_SEED0`, held-out seeds at :data:`HOLDOUT_SEED0`, both apart from
``eval``'s default seeds. The best candidate and Table I's row are then flown on the same
``holdout`` seeds, and the report is the paired 95% bootstrap interval of the per-seed score
difference. ``--write`` stores the best as a new revision of the family's case in the case
database; the previous revision stays in its history.

The score of one trial (higher is better), success first and then the rest, each later term too
small to outweigh an earlier one:

    10 * success + 1 * clean_success
    + 0.5  * min(clearance, 0.5 m) / 0.5 m
    - 0.25 * min(max deviation, 2 m) / 2 m
    - 0.15 * min(robot path / drone path - 1, 1)
    - 0.1  * min(time to goal / 60 s, 1)        (1 without a time to goal)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evaluation.seeds import DESIGN, HELD_OUT
from evaluation.stats import paired_difference
from evaluation.trials import TrialSpec, family_case, run_trials
from shared.params import ENVELOPE, TABLE_I, ImpedanceParams

logger = logging.getLogger(__name__)

# docs/DESIGN.md, "Seeds": the search on design seeds, the comparison on held-out ones
SEARCH_SEED0 = DESIGN.start
HOLDOUT_SEED0 = HELD_OUT.start
# asks per candidate flown, at most (the rest fall outside the parameter envelope)
MAX_ASKS_PER_CANDIDATE = 20
# the search space: (low, high, log scale); candidates outside the envelope are pruned
SPACE: dict[str, tuple[float, float, bool]] = {
    "m": (0.5, 3.0, True),
    "k": (1.0, 10.0, True),
    "d": (1.0, 8.0, True),
    "f_coeff": (0.0, 1.0, False),
}


def trial_score(row: dict[str, Any]) -> float:
    """The score of one trial row (module docstring)."""
    clearance = row.get("min_clearance_m")
    deviation = row.get("max_deviation_m")
    drone, robot = row.get("drone_path_m") or 0.0, row.get("robot_path_m") or 0.0
    ttg = row.get("time_to_goal_s")
    s = 10.0 * bool(row["success"]) + 1.0 * bool(row["clean_success"])
    s += 0.5 * min(max(float(clearance or 0.0), 0.0), 0.5) / 0.5
    s -= 0.25 * min(float(deviation or 0.0), 2.0) / 2.0
    s -= 0.15 * (min(max(robot / drone - 1.0, 0.0), 1.0) if drone > 0 else 1.0)
    s -= 0.1 * (min(float(ttg) / 60.0, 1.0) if ttg is not None else 1.0)
    return s


@dataclass(frozen=True)
class TuneConfig:
    scenario: str
    trials_per_candidate: int = 8
    budget: int = 30
    holdout: int = 200
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    study_dir: Path = field(default_factory=lambda: Path("runs/tune"))
    sampler_seed: int = 0

    def __post_init__(self) -> None:
        family_case(self.scenario)
        for name in ("trials_per_candidate", "budget", "holdout", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1")


def _fly(
    cfg: TuneConfig, params: ImpedanceParams, seeds: range, label: str, progress: bool
) -> list[dict[str, Any]]:
    p = (params.m, params.k, params.d, params.f_coeff)
    specs = [TrialSpec(cfg.scenario, s, "oracle", params_set=p) for s in seeds]
    return run_trials(specs, cfg.workers, cfg.executor, cfg.address, progress, desc=label)


def run_tuning(cfg: TuneConfig, progress: bool = False) -> dict[str, Any]:
    """Search, then compare the best with Table I on held-out seeds; returns the result."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    case_id = family_case(cfg.scenario)
    cfg.study_dir.mkdir(parents=True, exist_ok=True)
    storage = JournalStorage(JournalFileBackend(str(cfg.study_dir / f"{cfg.scenario}.journal")))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=f"swarmvlm-{cfg.scenario}-n{cfg.trials_per_candidate}",
        storage=storage,
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=cfg.sampler_seed),
        load_if_exists=True,
    )
    search_seeds = range(SEARCH_SEED0, SEARCH_SEED0 + cfg.trials_per_candidate)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        # Table I's row first, so the search starts from the paper's hand-tuned point
        row = TABLE_I[case_id]
        study.enqueue_trial({"m": row.m, "k": row.k, "d": row.d, "f_coeff": row.f_coeff})
    flown, asked = len(done), 0
    # candidates outside the parameter envelope are pruned unflown; a bound on the asks keeps
    # a search space that is mostly outside it from running for ever
    while flown < cfg.budget and asked < MAX_ASKS_PER_CANDIDATE * cfg.budget:
        trial = study.ask()
        asked += 1
        values = {
            name: trial.suggest_float(name, lo, hi, log=log)
            for name, (lo, hi, log) in SPACE.items()
        }
        why = ENVELOPE.violation(**values)
        if why is not None:
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            logger.debug("candidate %s outside the envelope: %s", values, why)
            continue
        flown += 1
        rows = _fly(
            cfg,
            ImpedanceParams(**values),
            search_seeds,
            f"tune {cfg.scenario} {flown}/{cfg.budget}",
            progress,
        )
        score = sum(trial_score(r) for r in rows) / len(rows)
        study.tell(trial, score)
        logger.info("candidate %d: %s -> %.3f", flown, values, score)
    best = study.best_trial
    tuned = ImpedanceParams(**{k: float(v) for k, v in best.params.items()})
    holdout_seeds = range(HOLDOUT_SEED0, HOLDOUT_SEED0 + cfg.holdout)
    tuned_rows = _fly(cfg, tuned, holdout_seeds, f"held-out {cfg.scenario}, tuned", progress)
    table_rows = _fly(
        cfg, TABLE_I[case_id], holdout_seeds, f"held-out {cfg.scenario}, Table I", progress
    )
    a = [trial_score(r) for r in tuned_rows]
    b = [trial_score(r) for r in table_rows]
    completed = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    return {
        "scenario": cfg.scenario,
        "case_id": case_id,
        "candidates": len(completed),
        "trials_per_candidate": cfg.trials_per_candidate,
        "best": {**tuned.to_dict(), "score": float(best.value or math.nan)},
        "table_i": TABLE_I[case_id].to_dict(),
        "holdout": {
            "n": cfg.holdout,
            "seeds": [holdout_seeds.start, holdout_seeds.stop - 1],
            "tuned_score": sum(a) / len(a),
            "table_score": sum(b) / len(b),
            "tuned_success": sum(bool(r["clean_success"]) for r in tuned_rows) / len(a),
            "table_success": sum(bool(r["clean_success"]) for r in table_rows) / len(b),
            "diff": paired_difference(a, b),
        },
    }


def write_tuned(result: dict[str, Any], cases_path: Path | None = None) -> str:
    """Store the tuned parameters as a new revision of the family's case; returns
    ``<case_id>@<revision>`` (docs/DESIGN.md, "Names")."""
    from services.vlm_rag.cases import CaseDatabase, CaseUpdate, Params, default_cases_path

    path = cases_path or default_cases_path()
    db = CaseDatabase.load(path)
    case_id = result["case_id"]
    old = db.get(case_id)
    b = result["best"]
    update = CaseUpdate(
        title=old.title,
        params=Params(m=b["m"], k=b["k"], d=b["d"], f_coeff=b["f_coeff"]),
        layout=old.layout,
        layout_source=old.layout_source,
        descriptions=old.descriptions,
    )
    new = db.upsert(case_id, update)
    new.save(path)
    return f"{case_id}@{new.get(case_id).revision}"
