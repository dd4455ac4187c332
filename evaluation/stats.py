"""Statistics over trials: 95% Wilson intervals of rates, and paired comparisons of two
settings on the same seeds (a bootstrap interval of the mean difference, an exact one-sided
McNemar test).

Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a rate (lower, upper)."""
    if trials <= 0:
        return 0.0, 1.0
    phat = successes / trials
    denom = 1.0 + z * z / trials
    centre = (phat + z * z / (2 * trials)) / denom
    half = z * math.sqrt(phat * (1 - phat) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_difference(
    a: Sequence[float],
    b: Sequence[float],
    resamples: int = 10000,
    seed: int = 0,
) -> dict[str, float]:
    """Mean of ``a - b`` over paired samples with its 95% percentile bootstrap interval."""
    if len(a) != len(b) or not a:
        raise ValueError("paired samples must be non-empty and of equal length")
    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(diff), size=(resamples, len(diff)))
    means = diff[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(diff.mean()), "lo": float(lo), "hi": float(hi), "n": len(diff)}


def mcnemar_one_sided(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float]:
    """Exact one-sided McNemar test that ``b`` succeeds less often than ``a`` on paired trials:
    the p-value of seeing at least this many (a ok, b failed) among the discordant pairs."""
    only_a = sum(x and not y for x, y in zip(a, b, strict=True))
    only_b = sum(y and not x for x, y in zip(a, b, strict=True))
    n = only_a + only_b
    p = sum(math.comb(n, i) for i in range(only_a, n + 1)) / 2**n if n else 1.0
    return {"only_first": only_a, "only_second": only_b, "p_value": p}


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float]:
    """Exact two-sided McNemar test of paired outcomes: twice the smaller binomial tail of the
    discordant pairs (at most 1)."""
    only_a = sum(x and not y for x, y in zip(a, b, strict=True))
    only_b = sum(y and not x for x, y in zip(a, b, strict=True))
    n = only_a + only_b
    k = min(only_a, only_b)
    p = min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0
    return {"only_first": only_a, "only_second": only_b, "p_value": p}


def cochran_q(outcomes: Sequence[Sequence[bool]]) -> dict[str, float]:
    """Cochran's Q test that k paired binary settings succeed equally often.

    ``outcomes`` is one sequence per setting, each over the same trials in the same order.
    Q = (k - 1) (k sum C_j^2 - N^2) / (k N - sum R_i^2), chi-squared with k - 1 degrees of
    freedom under the null (C_j: successes of setting j, R_i: successes in trial i, N: all
    successes). Trials where every setting agrees carry no information and drop out; with
    none left the p-value is 1."""
    x = np.asarray(outcomes, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError("Cochran's Q needs two or more settings over the same trials")
    k = x.shape[0]
    col = x.sum(axis=0)  # per trial
    keep = (col > 0) & (col < k)
    x = x[:, keep]
    if x.shape[1] == 0:
        return {"q": 0.0, "df": k - 1, "p_value": 1.0, "informative_trials": 0}
    c = x.sum(axis=1)
    r = x.sum(axis=0)
    n = float(c.sum())
    denom = k * n - float(np.sum(r * r))
    q = (k - 1) * (k * float(np.sum(c * c)) - n * n) / denom if denom > 0 else 0.0
    return {
        "q": q,
        "df": k - 1,
        "p_value": chi2_sf(q, k - 1),
        "informative_trials": int(x.shape[1]),
    }


def chi2_sf(x: float, df: int) -> float:
    """The chi-squared distribution's upper tail P(X >= x) for a whole number of degrees of
    freedom, in closed form (a finite series for even ``df``, erfc and a series for odd)."""
    if df < 1:
        raise ValueError("degrees of freedom must be at least 1")
    if x <= 0.0:
        return 1.0
    half = x / 2.0
    if df % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, df // 2):
            term *= half / i
            total += term
        return min(1.0, math.exp(-half) * total)
    total = math.erfc(math.sqrt(half))
    term = math.sqrt(2.0 * x / math.pi) * math.exp(-half)
    for i in range(1, (df - 1) // 2 + 1):
        total += term
        term *= x / (2 * i + 1)
    return min(1.0, total)


def holm(p_values: dict[str, float], alpha: float = 0.05) -> dict[str, dict[str, float | bool]]:
    """Holm's step-down correction: per name, the adjusted p-value and whether it is rejected
    at ``alpha`` (family-wise)."""
    order = sorted(p_values, key=lambda name: p_values[name])
    m = len(order)
    out: dict[str, dict[str, float | bool]] = {}
    running = 0.0
    still = True
    for i, name in enumerate(order):
        adj = min(1.0, (m - i) * p_values[name])
        running = max(running, adj)
        still = still and p_values[name] <= alpha / (m - i)
        out[name] = {"p_value": p_values[name], "adjusted": running, "rejected": still}
    return out
