"""Run metrics, as docs/DESIGN.md defines them ("Metrics").

* Path length: the sum of horizontal segment lengths between samples at the
  control rate, from the moment the drone first reaches cruise altitude to the end.
* Deviation: for each robot sample, the horizontal distance to the nearest point of
  the drone's xy polyline; ``max_deviation_m`` is the largest.
* Smoothness: the RMS jerk of the robot [m/s^3], the third derivative of its horizontal
  position, from its measured velocity at the control rate (a 12-period moving average,
  0.25 s at 48 Hz, takes out the contact chatter of the wheels, then two finite
  differences).
* Tracking: the formation error, the distance between the robot and its impedance
  reference x_ref, as RMS and largest [m].
* Near misses: control periods in which the robot's clearance was under 0.10 m.

Statistics over many runs live in ``evaluation.stats``.

Pure numpy.
"""

from __future__ import annotations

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


# a clearance under this is a near miss [m]
NEAR_MISS_M = 0.10
# the moving average taken of the velocity before it is differentiated [control periods]
JERK_SMOOTHING = 12


def rms(values: list[float] | FloatArray) -> float:
    """Root mean square of a sequence (0 for an empty one)."""
    v = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(v * v))) if v.size else 0.0


def rms_jerk(vel_xy: FloatArray, dt: float, smoothing: int = JERK_SMOOTHING) -> float:
    """RMS jerk [m/s^3] of a horizontal velocity sampled every ``dt`` seconds (N, 2)."""
    v = np.asarray(vel_xy, dtype=float).reshape(-1, 2)
    if len(v) < smoothing + 2:
        return 0.0
    kernel = np.ones(smoothing) / smoothing
    smooth = np.column_stack([np.convolve(v[:, i], kernel, mode="valid") for i in range(2)])
    jerk = np.diff(smooth, n=2, axis=0) / (dt * dt)
    return float(np.sqrt(np.mean(np.sum(jerk * jerk, axis=1))))


def near_misses(clearance: list[float] | FloatArray, threshold: float = NEAR_MISS_M) -> int:
    """Control periods whose clearance [m] was under ``threshold``."""
    c = np.asarray(clearance, dtype=float)
    return int(np.count_nonzero(c < threshold))
