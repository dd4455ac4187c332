"""Strict scoring of perception answers (docs/DESIGN.md, "Perception" and "Metrics").

An answer is **right** only when it is confident and names the true case. A fallback (an answer
that is not confident) is a **miss** whatever case it names. A confident answer that names
another case is **wrong**: it is counted on its own, since it is the answer that changes the
robot's parameters for the worse.

    tally = Tally()
    tally.add(answer.case_id, answer.confident, truth="III")   # -> "right" | "wrong" | "miss"
    tally.rates()                # counts, rates and their 95% Wilson intervals
    tally.confusion()            # true case -> {I..VI for confident answers, "fallback"}
    print(tally.confusion_markdown())

Pure Python; intervals come from :func:`evaluation.stats.wilson_interval`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from evaluation.stats import wilson_interval
from shared.params import CASE_IDS

Outcome = Literal["right", "wrong", "miss"]
OUTCOMES: tuple[Outcome, ...] = ("right", "wrong", "miss")
# the confusion matrix's column of answers that were not confident
FALLBACK_COLUMN = "fallback"
CONFUSION_COLUMNS: tuple[str, ...] = (*CASE_IDS, FALLBACK_COLUMN)


def _check_case(case_id: str, what: str) -> None:
    if case_id not in CASE_IDS:
        raise ValueError(f"{what} must be one of {', '.join(CASE_IDS)}, got {case_id!r}")


def score_answer(case_id: str | None, confident: bool | None, truth: str) -> Outcome:
    """``right`` (confident and the true case), ``wrong`` (confident, another case) or ``miss``
    (not confident, or no answer at all: ``None`` for either field)."""
    _check_case(truth, "the true case")
    if case_id is None or confident is not True:
        return "miss"
    _check_case(case_id, "a confident answer's case")
    return "right" if case_id == truth else "wrong"


def _rate(k: int, n: int) -> float | None:
    return k / n if n else None


@dataclass
class Tally:
    """Answers scored so far: counts of each outcome and the strict confusion matrix."""

    n: int = 0
    right: int = 0
    wrong: int = 0
    miss: int = 0
    # true case -> column (I..VI, fallback) -> answers
    _cells: dict[str, dict[str, int]] = field(
        default_factory=lambda: {t: dict.fromkeys(CONFUSION_COLUMNS, 0) for t in CASE_IDS},
        repr=False,
    )

    def add(self, case_id: str | None, confident: bool | None, truth: str) -> Outcome:
        """Score one answer against ``truth``, count it and return its outcome."""
        outcome = score_answer(case_id, confident, truth)
        self.n += 1
        if outcome == "right":
            self.right += 1
        elif outcome == "wrong":
            self.wrong += 1
        else:
            self.miss += 1
        column = FALLBACK_COLUMN if outcome == "miss" else str(case_id)
        self._cells[truth][column] += 1
        return outcome

    def merge(self, other: Tally) -> Tally:
        """A new tally holding the answers of both."""
        out = Tally(
            self.n + other.n,
            self.right + other.right,
            self.wrong + other.wrong,
            self.miss + other.miss,
        )
        for t in CASE_IDS:
            for c in CONFUSION_COLUMNS:
                out._cells[t][c] = self._cells[t][c] + other._cells[t][c]
        return out

    def rates(self) -> dict[str, Any]:
        """Counts, the rates of right (``accuracy``), wrong and miss over all answers (``None``
        with no answers) and their 95% Wilson intervals ``[lo, hi]``."""
        n = self.n
        return {
            "n": n,
            "right": self.right,
            "wrong": self.wrong,
            "miss": self.miss,
            "accuracy": _rate(self.right, n),
            "accuracy_ci": list(wilson_interval(self.right, n)),
            "wrong_rate": _rate(self.wrong, n),
            "wrong_ci": list(wilson_interval(self.wrong, n)),
            "miss_rate": _rate(self.miss, n),
            "miss_ci": list(wilson_interval(self.miss, n)),
        }

    def confusion(self) -> dict[str, dict[str, int]]:
        """Rows the true case I..VI; columns I..VI for confident answers and ``fallback`` for
        the misses (whatever case they named)."""
        return {t: dict(row) for t, row in self._cells.items()}

    def confusion_markdown(self) -> str:
        """The confusion matrix as a markdown table, with each row's total."""
        return confusion_markdown(self._cells)


def confusion_markdown(matrix: dict[str, dict[str, int]]) -> str:
    """A :meth:`Tally.confusion` matrix as a markdown table, with each row's total."""
    head = "| true \\ answer | " + " | ".join(CONFUSION_COLUMNS) + " | n |"
    rule = "|" + "---|" * (len(CONFUSION_COLUMNS) + 2)
    lines = [head, rule]
    for t, row in matrix.items():
        cells = " | ".join(str(row.get(c, 0)) for c in CONFUSION_COLUMNS)
        lines.append(f"| {t} | {cells} | {sum(row.values())} |")
    return "\n".join(lines)


def format_rates(r: dict[str, Any]) -> str:
    """One line of a :meth:`Tally.rates` dict: right, wrong and miss with their intervals."""

    def one(name: str, rate_key: str, ci_key: str) -> str:
        rate = r[rate_key]
        lo, hi = r[ci_key]
        shown = "  n/a" if rate is None else f"{rate:.3f}"
        return f"{name} {shown} [{lo:.3f}, {hi:.3f}]"

    return f"n {r['n']:>4}  " + "  ".join(
        (
            one("right", "accuracy", "accuracy_ci"),
            one("wrong", "wrong_rate", "wrong_ci"),
            one("miss", "miss_rate", "miss_ci"),
        )
    )


@dataclass
class _Group:
    tally: Tally = field(default_factory=Tally)
    count_ok: int = 0
    count_frames: int = 0
    model_ms: list[float] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)


class Scorecard:
    """Strictly scored answers of a perception evaluation, by group (a lighting, say).

    Besides each group's :class:`Tally` it keeps the backend's count accuracy (tall and short
    counts both right) on the requests given true counts, the backend's median time and the
    first ``max_errors`` answers that were not right, with what was seen.
    """

    def __init__(self, groups: tuple[str, ...] = ("good", "poor"), max_errors: int = 20) -> None:
        self.groups: dict[str, _Group] = {g: _Group() for g in groups}
        self.max_errors = max_errors

    def add(
        self,
        group: str,
        answer: Any,
        truth: str,
        true_counts: tuple[int, int] | None = None,
        detail: dict[str, Any] | None = None,
    ) -> Outcome:
        """Score ``answer`` (a ``services.vlm_rag.pipeline.Perception``) against ``truth``."""
        g = self.groups[group]
        outcome = g.tally.add(answer.case_id, answer.confident, truth)
        g.model_ms.append(float(answer.timings_ms.get("model", float("nan"))))
        seen = [answer.scene.tall, answer.scene.short, answer.scene.moving]
        if true_counts is not None:
            g.count_frames += 1
            g.count_ok += (answer.scene.tall, answer.scene.short) == tuple(true_counts)
        if outcome != "right" and len(g.errors) < self.max_errors:
            g.errors.append(
                {
                    **(detail or {}),
                    "true": truth,
                    "answer": answer.case_id,
                    "confident": bool(answer.confident),
                    "outcome": outcome,
                    "distance": round(float(answer.distance), 4),
                    "seen": seen,
                }
            )
        return outcome

    @staticmethod
    def _summary(tally: Tally, count_ok: int, count_frames: int, ms: list[float]) -> dict[str, Any]:
        finite = sorted(x for x in ms if x == x)
        p50 = finite[len(finite) // 2] if finite else None
        return {
            **tally.rates(),
            "confusion": tally.confusion(),
            "count_accuracy": _rate(count_ok, count_frames),
            "count_ci": list(wilson_interval(count_ok, count_frames)),
            "count_frames": count_frames,
            "model_ms_p50": p50,
        }

    def report(self) -> dict[str, Any]:
        """``{"lighting": {group: figures}, "overall": figures}``; figures are the tally's
        rates, ``confusion``, ``count_accuracy``, ``count_ci``, ``count_frames``,
        ``model_ms_p50`` and, per group, ``errors``."""
        out: dict[str, Any] = {"lighting": {}}
        total = Tally()
        ok = frames = 0
        ms: list[float] = []
        for name, g in self.groups.items():
            out["lighting"][name] = {
                **self._summary(g.tally, g.count_ok, g.count_frames, g.model_ms),
                "errors": g.errors,
            }
            total = total.merge(g.tally)
            ok, frames = ok + g.count_ok, frames + g.count_frames
            ms += g.model_ms
        out["overall"] = self._summary(total, ok, frames, ms)
        return out


def format_figures(title: str, r: dict[str, Any]) -> list[str]:
    """Text lines of one group's figures (a :meth:`Scorecard.report` entry)."""
    lines = [title, format_rates(r), confusion_markdown(r["confusion"])]
    if r.get("count_frames"):
        lo, hi = r["count_ci"]
        lines.append(
            f"count accuracy {r['count_accuracy']:.3f} [{lo:.3f}, {hi:.3f}] "
            f"({r['count_frames']} frames with true counts)"
        )
    if r.get("model_ms_p50") is not None:
        lines.append(f"backend p50 {r['model_ms_p50']:.1f} ms")
    return lines
