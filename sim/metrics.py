"""Run metrics, as CONTRACTS.md defines them ("Metrics").

* Path length: the sum of horizontal segment lengths between samples at the
  control rate, from the moment the drone first reaches cruise altitude to the end.
* Deviation: for each robot sample, the horizontal distance to the nearest point of
  the drone's xy polyline; ``max_deviation_m`` is the largest.
* Rates over trials get 95% Wilson intervals; two settings on the same seeds are compared
  paired (a bootstrap interval of the mean difference, an exact one-sided McNemar test).

Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from shared.geometry import FloatArray


def path_length(xy: FloatArray) -> float:
    """Sum of horizontal segment lengths [m] of a sampled path (N, 2+)."""
    pts = np.asarray(xy, dtype=float)
    if len(pts) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)))


def point_to_polyline(points: FloatArray, polyline: FloatArray) -> FloatArray:
    """Distance [m] from each point (N, 2) to the nearest point of a polyline (M, 2)."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
    line = np.atleast_2d(np.asarray(polyline, dtype=float))[:, :2]
    if len(line) == 1:
        d1: FloatArray = np.linalg.norm(pts - line[0], axis=1)
        return d1
    a = line[:-1]
    ab = line[1:] - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(pts))
    chunk = 256
    for i in range(0, len(pts), chunk):
        p = pts[i : i + chunk]
        # (n, m) projections of each point on each segment, clipped to the segment
        rel_x = p[:, None, 0] - a[None, :, 0]
        rel_y = p[:, None, 1] - a[None, :, 1]
        t = np.clip((rel_x * ab[None, :, 0] + rel_y * ab[None, :, 1]) / denom[None], 0.0, 1.0)
        dx = rel_x - t * ab[None, :, 0]
        dy = rel_y - t * ab[None, :, 1]
        out[i : i + chunk] = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
    return out


def max_deviation(robot_xy: FloatArray, drone_xy: FloatArray) -> float:
    """Largest distance [m] of a robot sample from the drone's polyline."""
    if len(robot_xy) == 0 or len(drone_xy) == 0:
        return 0.0
    return float(np.max(point_to_polyline(robot_xy, drone_xy)))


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
