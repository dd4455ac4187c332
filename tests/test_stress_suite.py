"""The sensitivity study: its statistics against hand-worked values, and a smoke run of the
whole suite (every family and setting, a trial each, time limits cut) end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from evaluation.seeds import DESIGN, HELD_OUT, SELECTION, take
from evaluation.stats import chi2_sf, cochran_q, holm, mcnemar_exact


def test_cochran_q_matches_the_hand_worked_value() -> None:
    # C = (3, 2, 1), N = 6, R = (2, 1, 0, 3): Q = 2 (3*14 - 36) / (18 - 14) = 3
    x = [[1, 1, 0, 1], [1, 0, 0, 1], [0, 0, 0, 1]]
    q = cochran_q([[bool(v) for v in row] for row in x])
    assert math.isclose(q["q"], 3.0) and q["df"] == 2 and q["informative_trials"] == 2
    assert math.isclose(q["p_value"], math.exp(-1.5))  # chi-squared, 2 df: e^(-Q/2)
    same = cochran_q([[True, False, True]] * 6)
    assert same["q"] == 0.0 and same["p_value"] == 1.0 and same["informative_trials"] == 0


def test_chi2_tail_and_exact_mcnemar() -> None:
    assert math.isclose(chi2_sf(11.0705, 5), 0.05, abs_tol=1e-5)
    assert math.isclose(chi2_sf(3.8415, 1), 0.05, abs_tol=1e-5)
    assert math.isclose(chi2_sf(9.4877, 4), 0.05, abs_tol=1e-5)
    # 5 discordant pairs, all one way: p = 2 / 2^5
    t = mcnemar_exact([True] * 5 + [False] * 3, [False] * 5 + [False] * 3)
    assert (t["only_first"], t["only_second"]) == (5, 0) and math.isclose(t["p_value"], 1 / 16)
    assert mcnemar_exact([True, False], [True, False])["p_value"] == 1.0


def test_holm_steps_down_and_stops_at_the_first_acceptance() -> None:
    h = holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.001}, alpha=0.05)
    assert h["d"]["rejected"] and h["a"]["rejected"]  # 0.001 <= 0.05/4, 0.01 <= 0.05/3
    assert not h["c"]["rejected"] and not h["b"]["rejected"]  # 0.03 > 0.05/2: stop
    assert math.isclose(h["c"]["adjusted"], 0.06) and math.isclose(h["b"]["adjusted"], 0.06)


def test_the_seed_ranges_are_fixed_and_disjoint() -> None:
    assert (DESIGN.start, DESIGN.stop) == (0, 10_000)
    assert (SELECTION.start, SELECTION.stop) == (10_000, 20_000)
    assert (HELD_OUT.start, HELD_OUT.stop) == (20_000, 30_000)
    assert take(HELD_OUT, 3) == range(20_000, 20_003)
    with pytest.raises(ValueError):
        take(SELECTION, 10_001)


def test_the_stress_suite_smoke_run_covers_every_family_and_setting(tmp_path: Path) -> None:
    from evaluation.stress import FROZEN, SETTINGS, StressConfig
    from evaluation.stress_render import write_stress
    from evaluation.trials import ALL_FAMILIES, close_pools, has_oracle

    frozen_before = FROZEN.read_bytes() if FROZEN.exists() else None
    out = tmp_path / "STRESS.md"
    try:
        write_stress(
            StressConfig(trials=1, select=1, workers=2, smoke=True),
            out,
            "swarmvlm report --suite stress --smoke --trials 1 --select 1",
            progress=False,
        )
    finally:
        close_pools()
    text = out.read_text()
    raw = json.loads((tmp_path / "stress" / "stress.json").read_text())
    assert set(raw["families"]) == set(ALL_FAMILIES)
    for fam, d in raw["families"].items():
        want = {s for s in SETTINGS if s != "oracle" or has_oracle(fam)}
        assert set(d["settings"]) == want, fam
        assert d["best"] in ("I", "II", "III", "IV", "V", "VI")
        assert d["seeds"] == [20_000, 20_000]
    for heading in ("## Budget", "## Does the choice of parameters matter?", "A smoke run"):
        assert heading in text
    assert (tmp_path / "stress" / "clean_success.png").stat().st_size > 1000
    assert (FROZEN.read_bytes() if FROZEN.exists() else None) == frozen_before
