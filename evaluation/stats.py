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
