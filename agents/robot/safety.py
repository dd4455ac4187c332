"""The safety layer under the method, and stuck detection.

Whatever the parameters, the robot keeps at least ``min_clearance`` (0.05 m) between its
footprint and every sensed obstacle point (CONTRACTS.md, "A safety layer"). It rolls the
commanded unicycle motion ``(v, omega)`` forward over ``horizon_s`` (0.5 s) and acts
only when the predicted clearance falls below ``min_clearance`` and below the clearance
it has now (so backing away from something is never blocked). It then tries, in order,
the same turn at lower speeds, the lower speeds steering either way, turning on the
spot, a slow reverse and a stop, and takes the first that keeps the clearance; when none
does, the one that keeps the most. Each filtered command is counted as an intervention.

A robot whose distance to its goal has not shrunk by ``stuck_progress_m`` within
``stuck_time_s`` reports itself stuck.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.geometry import FloatArray, Footprint


@dataclass(frozen=True)
class SafetyConfig:
    # clearance kept between the footprint and any sensed point [m]
    min_clearance: float = 0.05
    # prediction horizon [s]
    horizon_s: float = 0.5
    # poses sampled over the horizon [-]
    samples: int = 6
    # speed scales tried, in order, when a command is unsafe [-]
    speed_scales: tuple[float, ...] = (0.75, 0.5, 0.25)
    # steering rate tried with the reduced speeds [rad/s]
    steer_rate: float = 1.0
    # no progress for this long is stuck [s]
    stuck_time_s: float = 15.0
    # the progress that resets the stuck timer [m]
    stuck_progress_m: float = 0.1

    def __post_init__(self) -> None:
        if self.min_clearance < 0 or self.horizon_s <= 0 or self.samples < 1:
            raise ValueError("safety clearance, horizon and samples must be positive")


def rollout_times(horizon: float, samples: int) -> FloatArray:
    """The ``samples`` times [s] in (0, horizon] at which :func:`rollout` gives poses."""
    t: FloatArray = np.linspace(horizon / samples, horizon, samples)
    return t


def rollout(
    pos_w: FloatArray,
    yaw: float,
    v: float,
    w: float,
    horizon: float,
    samples: int,
    times: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Unicycle poses at ``samples`` times in (0, horizon]: positions (K, 2), yaws (K,).
    ``times``: :func:`rollout_times` of the same horizon and samples, computed once."""
    t = rollout_times(horizon, samples) if times is None else times
    yaws = yaw + w * t
    if abs(w) < 1e-6:
        xs = pos_w[0] + v * t * math.cos(yaw)
        ys = pos_w[1] + v * t * math.sin(yaw)
    else:
        r = v / w
        xs = pos_w[0] + r * (np.sin(yaws) - math.sin(yaw))
        ys = pos_w[1] - r * (np.cos(yaws) - math.cos(yaw))
    return np.stack([xs, ys], axis=1), yaws


def footprint_distances(
    positions: FloatArray, yaws: FloatArray, points_w: FloatArray, footprint: Footprint
) -> FloatArray:
    """Signed distance [m] from each point (N,) to the footprint at each pose (K,): (K, N)."""
    rel = points_w[None, :, :] - positions[:, None, :]
    c = np.cos(yaws)[:, None]
    s = np.sin(yaws)[:, None]
    rx, ry = rel[:, :, 0], rel[:, :, 1]
    qx = np.abs(rx * c + ry * s) - footprint.half_length
    qy = np.abs(-rx * s + ry * c) - footprint.half_width
    d: FloatArray = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(
        np.maximum(qx, qy), 0.0
    )
    return d


def footprint_clearance(
    positions: FloatArray, yaws: FloatArray, points_w: FloatArray, footprint: Footprint
) -> float:
    """Smallest distance [m] from the points (N, 2) to the footprint at any pose (K,)."""
    if len(points_w) == 0:
        return math.inf
    return float(np.min(footprint_distances(positions, yaws, points_w, footprint)))


class SafetyLayer:
    def __init__(self, footprint: Footprint, cfg: SafetyConfig = SafetyConfig()) -> None:
        self.footprint = footprint
        self.cfg = cfg
        self.interventions = 0
        self.last_clearance = math.inf
        self._times = rollout_times(cfg.horizon_s, cfg.samples)
        self._half_diagonal = footprint.half_diagonal

    def predicted_clearance(
        self, pos_w: FloatArray, yaw: float, v: float, w: float, points_w: FloatArray
    ) -> float:
        poses, yaws = rollout(pos_w, yaw, v, w, self.cfg.horizon_s, self.cfg.samples, self._times)
        return footprint_clearance(poses, yaws, points_w, self.footprint)

    def filter(
        self, pos_w: FloatArray, yaw: float, v: float, w: float, points_w: FloatArray
    ) -> tuple[float, float, bool]:
        """The command to send: ``(v, omega, intervened)``."""
        cfg = self.cfg
        pts = np.asarray(points_w, dtype=float).reshape(-1, 2)
        half_diagonal = self._half_diagonal
        reach = half_diagonal + abs(v) * cfg.horizon_s + 0.3
        sweep = (abs(v) + abs(w) * half_diagonal) * cfg.horizon_s
        if len(pts):
            d_centre = np.linalg.norm(pts - pos_w, axis=1)
            # no point within reach of any pose over the horizon: nothing to check (the
            # reported clearance is then a lower bound from the centre distances)
            lower = float(np.min(d_centre)) - half_diagonal
            if lower - sweep > cfg.min_clearance:
                self.last_clearance = lower
                return v, w, False
            pts = pts[d_centre < reach]
        # the pose now and the rollout's poses in one evaluation: row 0 is now
        poses, yaws = rollout(pos_w, yaw, v, w, cfg.horizon_s, cfg.samples, self._times)
        if len(pts) == 0:
            now = predicted = math.inf
        else:
            d = footprint_distances(
                np.vstack([np.asarray(pos_w, dtype=float)[None, :], poses]),
                np.concatenate([[yaw], yaws]),
                pts,
                self.footprint,
            )
            now, predicted = float(np.min(d[0])), float(np.min(d[1:]))
        self.last_clearance = now
        # nothing can come within min_clearance in the horizon (the rollout is not needed)
        if now - sweep > cfg.min_clearance:
            return v, w, False
        if predicted >= cfg.min_clearance or predicted >= now:
            return v, w, False
        candidates: list[tuple[float, float]] = [(v * s, w) for s in cfg.speed_scales]
        for s in cfg.speed_scales:
            candidates += [(v * s, cfg.steer_rate), (v * s, -cfg.steer_rate)]
        candidates += [(0.0, cfg.steer_rate), (0.0, -cfg.steer_rate), (-0.1, 0.0), (0.0, 0.0)]
        best, best_c = (0.0, 0.0), -math.inf
        for cv, cw in candidates:
            c = self.predicted_clearance(pos_w, yaw, cv, cw, pts)
            if c >= cfg.min_clearance:
                best = (cv, cw)
                break
            if c > best_c:
                best, best_c = (cv, cw), c
        self.interventions += 1
        return best[0], best[1], True


class StuckDetector:
    """Flags a robot that makes no progress toward its goal for ``stuck_time_s``."""

    def __init__(self, cfg: SafetyConfig = SafetyConfig()) -> None:
        self.cfg = cfg
        self._best = math.inf
        self._since = 0.0
        self.stuck = False

    def reset(self, t: float = 0.0) -> None:
        self._best = math.inf
        self._since = t
        self.stuck = False

    def update(self, t: float, distance_to_goal: float, done: bool = False) -> bool:
        if done:
            self._since = t
            self.stuck = False
            return False
        if distance_to_goal < self._best - self.cfg.stuck_progress_m:
            self._best = distance_to_goal
            self._since = t
        self.stuck = (t - self._since) > self.cfg.stuck_time_s
        return self.stuck
