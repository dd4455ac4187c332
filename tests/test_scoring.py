"""Strict scoring (docs/DESIGN.md, "Perception"): right only when confident and true; a
fallback is a miss whatever it names; confident-but-wrong answers are counted on their own."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from evaluation.scoring import (
    CONFUSION_COLUMNS,
    FALLBACK_COLUMN,
    Scorecard,
    Tally,
    format_figures,
    format_rates,
    score_answer,
)
from evaluation.stats import wilson_interval


def test_right_only_when_confident_and_true() -> None:
    assert score_answer("II", True, "II") == "right"
    assert score_answer("II", True, "III") == "wrong"


def test_a_fallback_is_a_miss_even_when_it_names_the_true_case() -> None:
    # the fallback case is III: a fallback III on a III frame is still a miss
    assert score_answer("III", False, "III") == "miss"
    assert score_answer("III", False, "I") == "miss"


def test_no_answer_is_a_miss() -> None:
    assert score_answer(None, None, "I") == "miss"
    assert score_answer("I", None, "I") == "miss"
    assert score_answer(None, True, "I") == "miss"


def test_unknown_cases_are_refused() -> None:
    with pytest.raises(ValueError):
        score_answer("I", True, "VII")
    with pytest.raises(ValueError):
        score_answer("VII", True, "I")
    # an unconfident answer's case is not looked at
    assert score_answer("VII", False, "I") == "miss"


def _example() -> Tally:
    t = Tally()
    answers = [
        ("I", True, "I"),
        ("I", True, "I"),
        ("III", True, "II"),
        ("III", False, "III"),
        ("III", False, "IV"),
        (None, None, "V"),
        ("VI", True, "VI"),
    ]
    for a in answers:
        t.add(*a)
    return t


def test_tally_counts_and_rates() -> None:
    t = _example()
    assert (t.n, t.right, t.wrong, t.miss) == (7, 3, 1, 3)
    r = t.rates()
    assert r["n"] == 7 and r["right"] == 3 and r["wrong"] == 1 and r["miss"] == 3
    assert r["accuracy"] == pytest.approx(3 / 7)
    assert r["wrong_rate"] == pytest.approx(1 / 7)
    assert r["miss_rate"] == pytest.approx(3 / 7)
    assert r["accuracy_ci"] == list(wilson_interval(3, 7))
    assert r["wrong_ci"] == list(wilson_interval(1, 7))
    assert r["miss_ci"] == list(wilson_interval(3, 7))
    assert r["accuracy"] + r["wrong_rate"] + r["miss_rate"] == pytest.approx(1.0)


def test_add_returns_the_outcome() -> None:
    t = Tally()
    assert t.add("V", True, "V") == "right"
    assert t.add("V", True, "II") == "wrong"
    assert t.add("III", False, "II") == "miss"


def test_confusion_has_a_fallback_column_for_misses() -> None:
    t = _example()
    m = t.confusion()
    assert list(m) == ["I", "II", "III", "IV", "V", "VI"]
    assert all(list(row) == list(CONFUSION_COLUMNS) for row in m.values())
    assert m["I"]["I"] == 2
    assert m["II"]["III"] == 1
    # the fallback III on a III frame is in the fallback column, not on the diagonal
    assert m["III"]["III"] == 0 and m["III"][FALLBACK_COLUMN] == 1
    assert m["IV"][FALLBACK_COLUMN] == 1 and m["V"][FALLBACK_COLUMN] == 1
    assert sum(sum(row.values()) for row in m.values()) == t.n
    assert sum(m[c][c] for c in m) == t.right
    assert sum(row[FALLBACK_COLUMN] for row in m.values()) == t.miss
    # a copy: changing it does not change the tally
    m["I"]["I"] = 99
    assert t.confusion()["I"]["I"] == 2


def test_confusion_markdown() -> None:
    md = _example().confusion_markdown().splitlines()
    assert md[0] == "| true \\ answer | I | II | III | IV | V | VI | fallback | n |"
    assert md[1].count("---") == 9
    assert md[2] == "| I | 2 | 0 | 0 | 0 | 0 | 0 | 0 | 2 |"
    assert md[4] == "| III | 0 | 0 | 0 | 0 | 0 | 0 | 1 | 1 |"
    assert len(md) == 2 + 6


def test_empty_tally() -> None:
    r = Tally().rates()
    assert r["n"] == 0 and r["accuracy"] is None and r["wrong_rate"] is None
    assert r["accuracy_ci"] == [0.0, 1.0]
    assert "n/a" in format_rates(r)


def test_merge_adds_both() -> None:
    a, b = _example(), Tally()
    b.add("II", True, "II")
    b.add("I", False, "II")
    m = a.merge(b)
    assert (m.n, m.right, m.wrong, m.miss) == (9, 4, 1, 4)
    assert m.confusion()["II"] == {
        **dict.fromkeys(CONFUSION_COLUMNS, 0),
        "II": 1,
        "III": 1,
        FALLBACK_COLUMN: 1,
    }
    # the parts are unchanged
    assert a.n == 7 and b.n == 2


def test_format_rates_line() -> None:
    line = format_rates(_example().rates())
    assert line.startswith("n    7")
    assert "right 0.429" in line and "wrong 0.143" in line and "miss 0.429" in line


# -- the scorecard and perception-eval's use of it --------------------------------------------


@dataclass
class _Scene:
    tall: int
    short: int
    moving: int | None = None


@dataclass
class _Answer:
    case_id: str
    confident: bool
    scene: _Scene
    distance: float = 0.0
    timings_ms: dict[str, float] = field(default_factory=lambda: {"model": 10.0})


def test_scorecard_groups_counts_and_errors() -> None:
    card = Scorecard(("good", "poor"), max_errors=1)
    assert card.add("good", _Answer("I", True, _Scene(1, 1)), "I", (1, 1)) == "right"
    assert card.add("good", _Answer("III", False, _Scene(1, 0)), "III", (1, 2)) == "miss"
    assert card.add("poor", _Answer("V", True, _Scene(3, 0)), "II", (2, 1), {"seed": 7}) == "wrong"
    assert card.add("poor", _Answer("I", True, _Scene(1, 1)), "I", None) == "right"
    rep = card.report()
    good, poor, overall = rep["lighting"]["good"], rep["lighting"]["poor"], rep["overall"]
    assert (good["n"], good["right"], good["miss"]) == (2, 1, 1)
    assert good["confusion"]["III"]["fallback"] == 1
    assert good["count_accuracy"] == 0.5 and good["count_frames"] == 2
    assert poor["count_frames"] == 1 and poor["count_accuracy"] == 0.0
    assert poor["errors"] == [
        {
            "seed": 7,
            "true": "II",
            "answer": "V",
            "confident": True,
            "outcome": "wrong",
            "distance": 0.0,
            "seen": [3, 0, None],
        }
    ]
    assert len(good["errors"]) == 1  # max_errors
    assert (overall["n"], overall["right"], overall["wrong"], overall["miss"]) == (4, 2, 1, 1)
    assert overall["count_frames"] == 3 and overall["model_ms_p50"] == 10.0
    assert "errors" not in overall
    json.dumps(rep)  # all of it is JSON
    text = "\n".join(format_figures("good:", good))
    assert "right 0.500" in text and "| III | 0 | 0 | 0 | 0 | 0 | 0 | 1 | 1 |" in text


def test_perception_eval_truths_and_replica_requests() -> None:
    from evaluation.detector.cli import _replica_requests, _true_case

    # a single frame cannot show motion: a case4 frame is III, its pair IV
    assert _true_case("case4", motion=False) == "III"
    assert _true_case("case4", motion=True) == "IV"
    assert [_true_case(f, False) for f in ("case1", "case2", "case3", "case5", "case6")] == [
        "I",
        "II",
        "III",
        "V",
        "VI",
    ]
    frames = {"good": ["f0", "f1", "f2"], "poor": ["g0", "g1", "g2"]}
    res = {"family": "case4", "frames": frames, "times_s": [0.0, 1.0, 2.0]}
    reqs = _replica_requests(res, "good")
    assert [(len(f), motion) for f, motion, _ in reqs] == [(1, False)] * 3 + [(2, True)] * 2
    assert reqs[3][0] == ["f0", "f1"] and reqs[3][2] == "t=0s+1s"
    assert len(_replica_requests({**res, "family": "case2"}, "poor")) == 3


def test_the_report_prints_every_row_set() -> None:
    from evaluation.detector.cli import format_report

    card = Scorecard()
    card.add("good", _Answer("I", True, _Scene(1, 1)), "I", (1, 1))
    card.add("poor", _Answer("III", False, _Scene(0, 0)), "III", (1, 2))
    figures = card.report()
    report = {
        "backend": "detector",
        "seed_start": 20000,
        "encoding": "raw",
        **figures,
        "replicas": {"scenes": ["case1"], **figures},
        "ood": {"seed": 1, **figures},
    }
    text = format_report(report)
    assert "strict" in text
    assert "== generated layouts" in text and "== replicas" in text and "== OOD set" in text
    assert "| generated | poor | 1 | 0.000 [0.000, 0.793] |" in text
    assert "| OOD | overall | 2 |" in text
