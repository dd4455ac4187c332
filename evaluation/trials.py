"""Seeded trials at scale: one row per trial, run in parallel, summarised with intervals.

    from evaluation.trials import TrialSpec, run_trials, summarise
    rows = run_trials([TrialSpec("case4", seed, "oracle") for seed in range(200)], workers=2)
    summary = summarise(rows)

A trial is one headless in-process run (``sim.runner``) of the layout that a family draws for a
seed. Its parameters come from:

- ``oracle``: Table I's row of the trial's own family;
- ``fixed:<case_id>``: one row of Table I for every trial;
- ``perceived``: the perception pipeline's answer on that trial's rendered frames
  (``evaluation.perceived``: the same ``Perceiver`` code the service runs, in the worker, so no
  HTTP is involved), its parameters from the experience database or, with
  ``params_from="paper"``, Table I's row of the perceived case;
- ``oracle-experience``: the experience database queried with the layout's true scene
  (``evaluation.experience_query``), so retrieval's errors and perception's can be told apart;
- explicit parameters (``TrialSpec.params_set``), which the tuner uses.

The true case of a trial is its layout's ``family`` (for the stress families, the case its
counts fit; docs/DESIGN.md, "Scenarios"). A perceived trial's perception is scored strictly
(``evaluation.scoring``): right only when a confident answer was adopted and names the true
case; flying the fallback is a miss; adopting another case is wrong.

Ablations replace the method's parts: ``impedance`` swaps the impedance link for a rigid follow
(the reference is the drone's position plus the obstacle deflection), ``obstacle-links``
switches the obstacle links off (the safety layer still acts); ``follower="dwb"`` puts the
baseline planner (``agents.robot.local_planner``) on the robot, the parameters then only a
label. A trial ends at its first collision. Comparisons use the same seeds on both sides; rates
carry 95% Wilson intervals (docs/DESIGN.md, "Metrics"). Workers are spawned processes
(PyBullet and the pipeline are per process; nothing is forked from a process holding either),
kept for the life of the process so that later batches skip their start-up;
``executor="ray"`` sends the same function to a Ray cluster.
"""

from __future__ import annotations

import atexit
import functools
import logging
import math
import multiprocessing as mp
import os
import statistics
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from evaluation.perceived import LIGHTINGS
from services.vlm_rag.experience import PARAMS_FROM
from shared.params import CASE_IDS, TABLE_I, ActiveParams, ImpedanceParams
from sim.scenarios import FAMILY_OF, SCENARIO_NAMES, STRESS_NAMES

logger = logging.getLogger(__name__)

# a family is one of the scenario names: a seed draws one of its layouts (sim/scenarios/generate.py)
FAMILIES: tuple[str, ...] = SCENARIO_NAMES
# every family a trial can fly: the paper's six and the stress families
ALL_FAMILIES: tuple[str, ...] = (*SCENARIO_NAMES, *STRESS_NAMES)
FOLLOWERS: tuple[str, ...] = ("impedance", "dwb")
ABLATIONS: tuple[str, ...] = ("impedance", "obstacle-links")

# what a trial's row takes from its run's summary (sim.runner.SUMMARY_KEYS)
SUMMARY_COLUMNS: tuple[str, ...] = (
    "success",
    "clean_success",
    "reason",
    "collisions",
    "drone_path_m",
    "robot_path_m",
    "max_deviation_m",
    "rms_jerk_mps3",
    "formation_rms_m",
    "formation_max_m",
    "near_misses",
    "min_clearance_m",
    "safety_interventions",
    "time_to_goal_s",
    "sim_time_s",
    "wall_time_s",
)
# the columns of trials.parquet, in order
COLUMNS: tuple[str, ...] = (
    "scenario",
    "seed",
    "params_mode",
    "ablate",
    "follower",
    "lighting",
    "case_id",
    "m",
    "k",
    "d",
    "f_coeff",
    "true_case",
    "perceived_case",
    "perception_distance",
    "perception_confident",
    "perception_outcome",
    *SUMMARY_COLUMNS,
)


def family_case(scenario: str) -> str:
    """The case a paper family's layouts belong to: ``case4`` -> ``IV``."""
    if scenario not in FAMILY_OF:
        raise ValueError(f"unknown family {scenario!r}: expected one of {', '.join(FAMILIES)}")
    return FAMILY_OF[scenario]


def check_family(scenario: str) -> str:
    """A family any trial can fly (the paper's six or a stress family); ValueError otherwise."""
    if scenario not in ALL_FAMILIES:
        raise ValueError(f"unknown family {scenario!r}: expected one of {', '.join(ALL_FAMILIES)}")
    return scenario


def has_oracle(scenario: str) -> bool:
    """Whether a family's layouts are drawn from a case of Table I (the six, and degraded
    copies of them), so that the oracle row means something."""
    return scenario in FAMILY_OF or scenario == "degraded"


def check_params_mode(mode: str) -> str:
    """``oracle``, ``oracle-experience``, ``perceived`` or ``fixed:<case_id>`` (normalised);
    ValueError otherwise."""
    m = mode.strip()
    if m.lower() in ("oracle", "oracle-experience", "perceived"):
        return m.lower()
    if m.lower().startswith("fixed:"):
        case_id = m.split(":", 1)[1].strip().upper()
        if case_id in TABLE_I:
            return f"fixed:{case_id}"
    raise ValueError(
        f"--params must be oracle, oracle-experience, perceived or fixed:<case_id> with a "
        f"case of Table I "
        f"({', '.join(CASE_IDS)}), got {mode!r}"
    )


@dataclass(frozen=True)
class TrialSpec:
    """One trial: a family's layout for ``seed``, flown with the parameters ``params_mode``
    says (or ``params_set`` when given), optionally with a part of the method ablated."""

    scenario: str
    seed: int
    params_mode: str = "oracle"
    ablate: str | None = None
    lighting: str = "good"
    # explicit parameters (the tuner's candidates); params_mode is then only a label
    params_set: tuple[float, float, float, float] | None = None
    # "impedance" (the method) or "dwb" (the baseline local planner)
    follower: str = "impedance"
    # cut the layout's time limit to this [s] (smoke runs of a suite); None keeps it
    time_limit_s: float | None = None
    # where perceived answers take their parameters: "experience" or "paper" (Table I)
    params_from: str = "experience"

    def __post_init__(self) -> None:
        check_family(self.scenario)
        if self.follower not in FOLLOWERS:
            raise ValueError(
                f"follower must be one of {', '.join(FOLLOWERS)}, got {self.follower!r}"
            )
        if self.params_set is None:
            check_params_mode(self.params_mode)
        if self.ablate is not None and self.ablate not in ABLATIONS:
            raise ValueError(f"--ablate must be one of {', '.join(ABLATIONS)}, got {self.ablate!r}")
        if self.lighting not in LIGHTINGS:
            raise ValueError(f"lighting must be good or poor, got {self.lighting!r}")
        if self.seed < 0:
            raise ValueError(f"seeds are non-negative, got {self.seed}")
        if self.params_from not in PARAMS_FROM:
            raise ValueError(f"params_from must be experience or paper, got {self.params_from!r}")


# ---------------------------------------------------------------------------- one trial


@functools.lru_cache(maxsize=256)
def _layout(scenario: str, seed: int) -> Any:
    """A family's layout for a seed, drawn once per process: a suite flies the same seeds in
    every setting, and a layout (a frozen model) is the same however often it is drawn."""
    from sim.scenarios.generate import generate

    return generate(scenario, seed)


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """Run one trial and return its row (the keys of :data:`COLUMNS`)."""
    from evaluation.experience_query import oracle_experience
    from evaluation.perceived import perceive_trial
    from evaluation.scoring import score_answer
    from sim.runner import Runner, make_config

    scenario = _layout(spec.scenario, spec.seed)
    if spec.time_limit_s is not None:
        limit = min(scenario.time_limit_s, spec.time_limit_s)
        scenario = scenario.model_copy(update={"time_limit_s": limit})
    true_case: str = scenario.family
    perceived: dict[str, Any] | None = None
    if spec.params_set is not None:
        params = ImpedanceParams(*spec.params_set)
        case_id, source = true_case, "tuned"
    elif spec.params_mode == "oracle":
        case_id, params, source = true_case, TABLE_I[true_case], "default"
    elif spec.params_mode == "oracle-experience":
        case_id, p = oracle_experience(scenario)
        params, source = ImpedanceParams(p.m, p.k, p.d, p.f_coeff), "default"
    elif spec.params_mode == "perceived":
        perceived = perceive_trial(scenario, spec.lighting, spec.seed, spec.params_from)
        case_id, params = perceived["case_id"], perceived["params"]
        source = "perception" if perceived["perceived"] else "default"
    else:
        case_id = check_params_mode(spec.params_mode).split(":", 1)[1]
        params, source = TABLE_I[case_id], "operator"
    cfg = replace(
        make_config(
            impedance=spec.ablate != "impedance", obstacle_links=spec.ablate != "obstacle-links"
        ),
        follower=spec.follower,
        stop_on_collision=True,
    )
    active = ActiveParams(case_id, params, source, 1)  # type: ignore[arg-type]
    summary = Runner(scenario, active, cfg).run()
    return {
        "scenario": spec.scenario,
        "seed": spec.seed,
        "params_mode": spec.params_mode,
        "ablate": spec.ablate or "",
        "follower": spec.follower,
        "lighting": spec.lighting,
        "case_id": case_id,
        "m": params.m,
        "k": params.k,
        "d": params.d,
        "f_coeff": params.f_coeff,
        "true_case": true_case,
        "perceived_case": None if perceived is None else perceived["case_id"],
        "perception_distance": None if perceived is None else perceived["distance"],
        "perception_confident": None if perceived is None else perceived["confident"],
        "perception_outcome": None
        if perceived is None
        else score_answer(perceived["case_id"], perceived["perceived"], true_case),
        **{k: summary[k] for k in SUMMARY_COLUMNS},
    }


# ---------------------------------------------------------------------------- executors


# worker pools by size, kept for the life of the process: a suite makes many small batches
# (a tuner's candidate is a handful of trials), and each new pool would pay the workers'
# start-up (imports, PyBullet, the perception pipeline) again
_POOLS: dict[int, Any] = {}


def close_pools() -> None:
    """Stop the worker pools (also done at exit)."""
    while _POOLS:
        _, pool = _POOLS.popitem()
        pool.close()
        pool.join()


def _pool(workers: int) -> Any:
    pool = _POOLS.get(workers)
    if pool is None:
        if not _POOLS:
            atexit.register(close_pools)
        pool = _POOLS[workers] = mp.get_context("spawn").Pool(workers)
    return pool


def _local(specs: Sequence[TrialSpec], workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for spec in specs:
            yield run_trial(spec)
        return
    try:
        yield from _pool(workers).imap(run_trial, specs, chunksize=1)
    except BaseException:
        # a trial that raised, or an interrupt: the workers may be mid-trial; start afresh
        pool = _POOLS.pop(workers, None)
        if pool is not None:
            pool.terminate()
            pool.join()
        raise


def _ray(specs: Sequence[TrialSpec], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "the ray executor needs the ray extra: pip install 'swarmvlm[ray]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        repo = str(Path(__file__).resolve().parents[1])
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {"PYTHONPATH": repo}},
        )
    try:
        remote = ray.remote(num_cpus=1)(run_trial)
        pending = [remote.remote(spec) for spec in specs]
        # in order, like the local executor, so rows line up with their specs
        for ref in pending:
            yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def run_trials(
    specs: Iterable[TrialSpec],
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    progress: bool = False,
    desc: str = "trials",
    on_row: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every trial and return the rows in the order of ``specs``; ``on_row(i, row)`` is
    called as each row arrives (a journal keeps them), in that order.

    ``executor`` is ``local`` (``workers`` spawned processes; 1 runs in this process) or
    ``ray`` (a Ray cluster at ``address``, or a local Ray instance of ``workers`` CPUs).
    """
    from tqdm import tqdm

    todo = list(specs)
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if executor == "local":
        rows_iter = _local(todo, min(workers, len(todo)) or 1)
    elif executor == "ray":
        rows_iter = _ray(todo, workers, address)
    else:
        raise ValueError(f"--executor must be local or ray, got {executor!r}")
    rows: list[dict[str, Any]] = []
    with tqdm(total=len(todo), desc=desc, unit="trial", disable=not progress) as bar:
        for row in rows_iter:
            if on_row is not None:
                on_row(len(rows), row)
            rows.append(row)
            bar.update(1)
    return rows


# ---------------------------------------------------------------------------- summaries


def _mean(values: Iterable[Any]) -> float | None:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return round(statistics.fmean(xs), 4) if xs else None


def rate(rows: Sequence[dict[str, Any]], key: str) -> dict[str, Any]:
    """A rate over ``rows`` of a boolean column, with its 95% Wilson interval."""
    from evaluation.stats import wilson_interval

    k = sum(bool(r[key]) for r in rows)
    n = len(rows)
    lo, hi = wilson_interval(k, n)
    return {
        "k": k,
        "n": n,
        "rate": round(k / n, 4) if n else None,
        "wilson95": [round(lo, 4), round(hi, 4)],
    }


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Rates with intervals and means over a set of trial rows."""
    failures: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            failures[r["reason"]] = failures.get(r["reason"], 0) + 1
    out: dict[str, Any] = {
        "trials": len(rows),
        "success": rate(rows, "success"),
        "clean_success": rate(rows, "clean_success"),
        "failures": failures,
        "mean": {
            k: _mean(r[k] for r in rows)
            for k in (
                "drone_path_m",
                "robot_path_m",
                "max_deviation_m",
                "rms_jerk_mps3",
                "formation_rms_m",
                "formation_max_m",
                "near_misses",
                "min_clearance_m",
                "safety_interventions",
                "time_to_goal_s",
                "wall_time_s",
            )
        },
    }
    perceived = [r for r in rows if r.get("perception_outcome") is not None]
    if perceived:
        outcomes = [r["perception_outcome"] for r in perceived]
        out["perception"] = {
            "right": rate([{"ok": o == "right"} for o in outcomes], "ok"),
            "wrong": rate([{"ok": o == "wrong"} for o in outcomes], "ok"),
            "miss": rate([{"ok": o == "miss"} for o in outcomes], "ok"),
            "cases": {c: sum(r["perceived_case"] == c for r in perceived) for c in CASE_IDS},
        }
    return out


def write_rows(rows: Sequence[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """``rows`` as a Parquet table (the columns of :data:`COLUMNS`), written atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from shared.files import atomic_write

    table = pa.Table.from_pylist([{k: r.get(k) for k in COLUMNS} for r in rows])
    return atomic_write(path, lambda fh: pq.write_table(table, fh))


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(path).to_pylist()
    return rows


def specs_for(
    scenario: str,
    trials: int,
    params_mode: str = "oracle",
    ablate: str | None = None,
    seed_start: int = 0,
    lighting: str = "good",
    follower: str = "impedance",
    params_from: str = "experience",
) -> list[TrialSpec]:
    """``trials`` trials of one family on consecutive seeds from ``seed_start``; lighting
    ``mixed`` alternates good and poor by seed."""
    if trials < 1:
        raise ValueError(f"--trials must be at least 1, got {trials}")
    mode = check_params_mode(params_mode)
    out = []
    for seed in range(seed_start, seed_start + trials):
        light = (LIGHTINGS[seed % 2]) if lighting == "mixed" else lighting
        out.append(
            TrialSpec(
                scenario, seed, mode, ablate, light, follower=follower, params_from=params_from
            )
        )
    return out
