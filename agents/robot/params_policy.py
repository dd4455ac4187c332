"""Which impedance parameters are in use (docs/DESIGN.md, "Parameters").

The robot agent owns this decision and publishes the result; the drone follows it.

* An operator's ``params set X`` (or ``--params X`` on the command line) pins X, source
  ``operator``, until ``params clear``.
* Otherwise perception's answer is adopted once the same confident answer has come twice
  in a row (source ``perception``): the same case with the same set, or with a set whose
  every parameter differs by less than :data:`SAME_SET_REL` (5%) from the previous answer's
  (a blend of experiences moves a little from frame to frame); the set adopted is the latest.
  An answer within 5% of the set in use changes nothing. An answer that is not confident
  never replaces a confident one, and it breaks a run of confident answers.
* Before any of that, the configured fallback case is in use (source ``default``).

Every change bumps the version. Pure Python: the caller passes the answers in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from shared.params import TABLE_I, ActiveParams, ImpedanceParams, resolve_params

logger = logging.getLogger(__name__)

# two sets are "the same answer" when every parameter differs by less than this, relatively
SAME_SET_REL = 0.05


def close_sets(a: ImpedanceParams, b: ImpedanceParams, rel: float = SAME_SET_REL) -> bool:
    """Whether every parameter of ``b`` is within ``rel`` of ``a``'s (relative to ``a``; an
    exact zero must stay within ``rel`` in absolute terms)."""
    for x, y in ((a.m, b.m), (a.k, b.k), (a.d, b.d), (a.f_coeff, b.f_coeff)):
        if abs(y - x) >= rel * max(abs(x), 1.0 if x == 0 else 0.0):
            return False
    return True


@dataclass
class _Candidate:
    case_id: str
    params: ImpedanceParams
    streak: int


class ParamsPolicy:
    def __init__(self, fallback: str = "III", pinned: str | None = None) -> None:
        case_id, params = resolve_params(fallback)
        self._default = ActiveParams(case_id, params, "default", 0)
        self._perceived: ActiveParams | None = None
        self._candidate: _Candidate | None = None
        self._pinned: ActiveParams | None = None
        self.active = self._default
        if pinned is not None:
            self.operator_set(pinned)

    def _adopt(self, case_id: str, params: ImpedanceParams, source: str) -> ActiveParams:
        self.active = ActiveParams(case_id, params, source, self.active.version + 1)  # type: ignore[arg-type]
        logger.info("params now %s (%s, version %d)", case_id, source, self.active.version)
        return self.active

    def operator_set(self, spec: str) -> ActiveParams:
        """Pin a case of Table I; raises ValueError for an unknown case."""
        case_id, params = resolve_params(spec)
        self._pinned = ActiveParams(case_id, params, "operator", 0)
        return self._adopt(case_id, params, "operator")

    def operator_clear(self) -> ActiveParams:
        self._pinned = None
        back = self._perceived or self._default
        return self._adopt(back.case_id, back.params, back.source)

    def perception(
        self, case_id: str, confident: bool, params: ImpedanceParams | None = None
    ) -> ActiveParams | None:
        """Take one perception answer; returns the new active set if it changed."""
        if case_id not in TABLE_I and params is None:
            logger.warning("perception answered unknown case %r; ignored", case_id)
            return None
        p = params if params is not None else TABLE_I[case_id]
        if not confident:
            self._candidate = None
            return None
        if (
            self._candidate is not None
            and self._candidate.case_id == case_id
            and close_sets(self._candidate.params, p)
        ):
            self._candidate.streak += 1
            self._candidate.params = p
        else:
            self._candidate = _Candidate(case_id, p, 1)
        if self._candidate.streak < 2:
            return None
        same = (
            self._perceived is not None
            and self._perceived.case_id == case_id
            and close_sets(self._perceived.params, p)
        )
        if same:
            return None
        self._perceived = ActiveParams(case_id, p, "perception", 0)
        if self._pinned is not None:
            return None  # recorded; the operator's pin stands
        return self._adopt(case_id, p, "perception")
