"""Trials at scale, the tuner and the report, on real runs kept small.

What these tests prove:

* a trial's parameters follow ``--params`` (oracle, fixed, perceived, explicit), the ablations
  change the method and nothing else, and a trial is deterministic;
* ``swarmvlm eval`` writes one Parquet row per trial with the documented columns, atomically,
  and a summary with Wilson intervals, the same as ``--json`` prints; bad options are clear
  errors;
* the Ray executor gives the same rows as the local one (a local Ray instance);
* ``swarmvlm tune`` resumes its study, compares against Table I on held-out seeds and with
  ``--write`` stores a new revision of the case, the old one kept;
* the statistics (paired bootstrap, one-sided McNemar) and the report's rendering.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from evaluation.stats import mcnemar_one_sided, paired_difference
from evaluation.trials import (
    COLUMNS,
    TrialSpec,
    check_params_mode,
    read_rows,
    run_trial,
    run_trials,
    summarise,
)
from services.vlm_rag.cases import CaseDatabase, default_cases_path
from shared.params import CASE_IDS, TABLE_I
from swarmvlm.cli import app

pytestmark = pytest.mark.timeout(600)
runner = CliRunner()


def _strip(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def oracle_row() -> dict[str, Any]:
    return run_trial(TrialSpec("case1", 3))


def test_params_modes_and_bad_specs() -> None:
    assert check_params_mode("ORACLE") == "oracle"
    assert check_params_mode("fixed:iv") == "fixed:IV"
    for bad in ("fixed:VII", "best", "fixed:"):
        with pytest.raises(ValueError, match="--params"):
            check_params_mode(bad)
    with pytest.raises(ValueError, match="unknown family"):
        TrialSpec("case9", 0)
    with pytest.raises(ValueError, match="--ablate"):
        TrialSpec("case1", 0, ablate="drone")
    with pytest.raises(ValueError, match="lighting"):
        TrialSpec("case1", 0, lighting="dark")
    with pytest.raises(ValueError, match="non-negative"):
        TrialSpec("case1", -1)


def test_a_trial_row_is_complete_and_deterministic(oracle_row: dict[str, Any]) -> None:
    assert set(COLUMNS) <= set(oracle_row)
    assert oracle_row["case_id"] == "I" and oracle_row["true_case"] == "I"
    assert (oracle_row["m"], oracle_row["f_coeff"]) == (TABLE_I["I"].m, TABLE_I["I"].f_coeff)
    assert oracle_row["perceived_case"] is None
    assert oracle_row["success"] and oracle_row["scenario"] == "case1"
    assert _strip(run_trial(TrialSpec("case1", 3))) == _strip(oracle_row)


def test_fixed_params_and_ablations_change_what_they_say(oracle_row: dict[str, Any]) -> None:
    fixed = run_trial(TrialSpec("case1", 3, "fixed:V"))
    assert fixed["case_id"] == "V" and fixed["f_coeff"] == TABLE_I["V"].f_coeff
    rigid = run_trial(TrialSpec("case1", 3, ablate="impedance"))
    no_links = run_trial(TrialSpec("case1", 3, ablate="obstacle-links"))
    assert rigid["case_id"] == no_links["case_id"] == "I"
    assert oracle_row["clean_success"]
    # without the link's dynamics the robot moves differently; without obstacle links it
    # meets the short obstacle, and the safety layer has to step in or the run fails
    assert rigid["robot_path_m"] != oracle_row["robot_path_m"]
    assert not no_links["clean_success"]


def test_a_perceived_trial_flies_what_perception_answered() -> None:
    row = run_trial(TrialSpec("case2", 7, "perceived", lighting="poor"))
    assert row["perceived_case"] in CASE_IDS
    assert isinstance(row["perception_distance"], float)
    assert row["case_id"] in (row["perceived_case"], "III")
    assert row["m"] == TABLE_I[row["case_id"]].m


def test_eval_command_writes_rows_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    res = runner.invoke(
        app,
        [
            "eval", "--scenario", "case1", "--trials", "2", "--seed-start", "3",
            "--workers", "2", "--out", str(out), "--json", "--no-progress",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 2 and summary["seeds"] == [3, 4]
    assert summary["success"]["n"] == 2 and len(summary["success"]["wilson95"]) == 2
    rows = read_rows(out / "trials.parquet")
    assert [r["seed"] for r in rows] == [3, 4]
    assert list(rows[0]) == list(COLUMNS)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trials.parquet"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--params", "fixed:VIII"], "--params"),
        (["--ablate", "everything"], "--ablate"),
        (["--trials", "0"], "--trials"),
        (["--lighting", "dusk"], "--lighting"),
        (["--executor", "slurm"], "--executor"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_eval_refuses_bad_options(args: list[str], message: str) -> None:
    res = runner.invoke(app, ["eval", "--scenario", "case1", "--trials", "1", *args])
    assert res.exit_code == 2
    assert message in res.output


def test_ray_executor_gives_the_rows_of_the_local_one() -> None:
    pytest.importorskip("ray")
    # short runs: what is compared is the executor, not the method
    specs = [TrialSpec("case1", s, time_limit_s=2.0) for s in (3, 4)]
    via_ray = run_trials(specs, workers=1, executor="ray")
    local = run_trials(specs, workers=1)
    assert [_strip(r) for r in via_ray] == [_strip(r) for r in local]


def test_tune_resumes_compares_and_writes_a_revision(tmp_path: Path) -> None:
    cases = tmp_path / "cases.json"
    shutil.copy(default_cases_path(), cases)
    args = [
        "tune", "--scenario", "case1", "--trials-per-candidate", "1", "--holdout", "2",
        "--study-dir", str(tmp_path / "study"), "--json", "--no-progress",
    ]  # fmt: skip
    first = runner.invoke(app, [*args, "--budget", "1"])
    assert first.exit_code == 0, first.output
    r1 = json.loads(first.stdout.strip().splitlines()[-1])
    # the first candidate is Table I's row itself
    assert r1["candidates"] == 1
    assert r1["best"]["k"] == pytest.approx(TABLE_I["I"].k)
    assert r1["holdout"]["diff"]["mean"] == pytest.approx(0.0)
    second = runner.invoke(app, [*args, "--budget", "2", "--write", "--cases", str(cases)])
    assert second.exit_code == 0, second.output
    r2 = json.loads(second.stdout.strip().splitlines()[-1])
    assert r2["candidates"] == 2  # resumed: one more, not two
    assert r2["holdout"]["n"] == 2 and r2["holdout"]["seeds"] == [20_000, 20_001]
    db = CaseDatabase.load(cases)
    assert r2["written"] == f"I@{db.get('I').revision}" == "I@2"
    assert db.get("I").params.k == pytest.approx(r2["best"]["k"])
    assert [c.id for c in db.history] == ["I"] and db.history[0].revision == 1


def test_paired_statistics() -> None:
    d = paired_difference([1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0], resamples=2000)
    assert d["mean"] == pytest.approx(1.5) and d["lo"] <= 1.5 <= d["hi"] and d["lo"] >= 0.0
    same = paired_difference([2.0] * 5, [2.0] * 5)
    assert same["lo"] == same["hi"] == 0.0
    with pytest.raises(ValueError):
        paired_difference([1.0], [1.0, 2.0])
    # 6 pairs where only the first succeeded, none the other way: p = 1/64
    t = mcnemar_one_sided([True] * 10, [False] * 6 + [True] * 4)
    assert (t["only_first"], t["only_second"]) == (6, 0)
    assert t["p_value"] == pytest.approx(1 / 64)
    assert mcnemar_one_sided([True, False], [True, False])["p_value"] == 1.0


def test_summary_rates_carry_wilson_intervals(oracle_row: dict[str, Any]) -> None:
    failed = {**oracle_row, "success": False, "clean_success": False, "reason": "collision"}
    s = summarise([oracle_row, oracle_row, failed])
    assert s["success"]["k"] == 2 and s["success"]["n"] == 3
    lo, hi = s["success"]["wilson95"]
    assert lo < 2 / 3 < hi
    assert s["failures"] == {"collision": 1}
    assert "perception" not in s


def test_the_report_says_which_targets_hold(oracle_row: dict[str, Any], tmp_path: Path) -> None:
    """The report's text from a suite's results: the paper beside ours, the scale it was made
    at, and a missed target named (here: one family's oracle clean success below 99%)."""
    from evaluation.report import FAMILIES, REPLICAS, render

    failed = {**oracle_row, "clean_success": False}
    figs = tmp_path / "results"
    figs.mkdir()

    def nav(rows: list[dict[str, Any]]) -> dict[str, Any]:
        return {"rows": rows, "summary": summarise(rows)}

    good = [oracle_row] * 4
    res: dict[str, Any] = {
        "scale": 0.02,
        "workers": 2,
        "wall_s": 180.0,
        "replicas": {
            n: {
                "summary": oracle_row | {"reason": "success"},
                "trajectory": figs / f"{n}_trajectory.png",
                "velocity": figs / f"{n}_velocity.png",
            }
            for n in REPLICAS
        },
        "fixed": {"best": "I", "trials_per_case": 1},
        "navigation": {
            f: {
                "oracle": nav(good if f != "case2" else [*good[:3], failed]),
                "perceived": nav(good),
                "fixed": nav(good),
                "test": mcnemar_one_sided([True] * 4, [True] * 4),
            }
            for f in FAMILIES
        },
        "ablations": {
            "trials": 4,
            "families": {
                f: {
                    k: summarise(good) for k in ("full method", "no impedance", "no obstacle-links")
                }
                for f in FAMILIES
            },
        },
        "perception": {
            "lighting": {
                x: {"accuracy": 0.9, "wilson95": [0.8, 0.95], "requests": 10}
                for x in ("good", "poor")
            }
        },
        "tuning": {
            f: {
                "candidates": 2,
                "trials_per_candidate": 1,
                "best": {"m": 1.0, "k": 2.0, "d": 3.0, "f_coeff": 0.5, "score": 11.0},
                "holdout": {
                    "tuned_score": 11.1,
                    "table_score": 11.0,
                    "tuned_success": 1.0,
                    "table_success": 1.0,
                    "diff": {"mean": 0.1, "lo": 0.05 if f == "case6" else -0.1, "hi": 0.2},
                },
            }
            for f in FAMILIES
        },
        "success_figure": figs / "success_by_family.png",
        "perception_figure": figs / "perception_by_lighting.png",
    }
    text = render(res, tmp_path / "RESULTS.md")
    assert "made at scale 0.02" in text
    assert "| case1 | 0." in text and "(0.45)" in text  # ours beside the paper's
    assert "**not met** in case2" in text
    assert "met in every family" in text  # perceived never significantly worse here
    assert "Families where the interval lies above 0: case6." in text
    assert "](results/success_by_family.png)" in text
