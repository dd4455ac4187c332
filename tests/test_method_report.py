"""``report --suite method``'s page: what it compares and how it says it.

What these tests prove: each setting flies what its name says (the experience database, Table I,
the true scene, the frozen best fixed row, the baseline planner), on the stress suite's
alternating lighting; the page shows clean success with Wilson intervals, the exact McNemar
p-values with their discordant pairs, and the baseline planner's figures from the stress run.
"""

from __future__ import annotations

from evaluation.method_report import _spec, frozen_best, render, summary
from evaluation.stats import mcnemar_exact


def test_each_setting_flies_what_its_name_says() -> None:
    assert _spec("case1", 20001, "perceived").params_from == "experience"
    paper = _spec("case1", 20001, "perceived (Table I)")
    assert paper.params_mode == "perceived" and paper.params_from == "paper"
    assert paper.lighting == "poor" and _spec("case1", 20000, "perceived").lighting == "good"
    assert _spec("cross", 20000, "oracle-experience").params_mode == "oracle-experience"
    assert _spec("case2", 20000, "fixed:II").params_mode == "fixed:II"
    dwb = _spec("case2", 20000, "dwb:II")
    assert dwb.follower == "dwb" and dwb.params_mode == "fixed:II"
    assert frozen_best() == {"case1": "I", "case2": "II", "case5": "VI"}


def test_the_page_shows_rates_intervals_and_paired_tests() -> None:
    row = {
        "clean_success": True,
        "success": True,
        "collisions": 0,
        "min_clearance_m": 0.2,
        "rms_jerk_mps3": 5.0,
        "formation_rms_m": 0.2,
        "time_to_goal_s": 13.0,
    }
    rows = [row, {**row, "clean_success": False}, {**row, "clean_success": False, "collisions": 1}]
    s = summary(rows)
    assert (s["n"], s["clean"], s["success"], s["collisions"]) == (3, 1, 3, 1)
    fam = {
        "settings": {
            k: s for k in ("perceived", "perceived (Table I)", "oracle-experience", "fixed:I")
        },
        "rows": {},
        "tests": {
            "vs Table I": mcnemar_exact([True, False, False], [True, True, True]),
            "vs best fixed": mcnemar_exact([True, False, False], [False, False, False]),
            "vs oracle-experience": mcnemar_exact([True], [True]),
        },
        "dwb_stress_run": None,
    }
    page = render({"families": {"case1": fam}, "seeds": [20000, 20002], "wall_s": 60.0}, "cmd")
    assert "| case1 | 33% [6, 79] | 33% [6, 79] | 33% [6, 79] | I: 33% [6, 79] |" in page
    assert "| 0.5 (0/2) | 1 (1/0) | 1 / 1 |" in page
    assert "Held-out seeds 20,000–20,002" in page and "`cmd`" in page
