"""The safety layer under the method, and stuck detection.

Whatever the parameters, the robot keeps at least ``min_clearance`` (0.05 m) between its
footprint and every sensed obstacle point (docs/DESIGN.md, "Control laws"). It rolls the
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

from shared.geometry import FloatArray, Footprint, row_norms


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
    positions = np.empty((len(t), 2))
    yaws = _roll_into(positions, pos_w, yaw, v, w, t)
    return positions, yaws


def _roll_into(
    positions: FloatArray, pos_w: FloatArray, yaw: float, v: float, w: float, t: FloatArray
) -> FloatArray:
    """:func:`rollout`'s poses written into the last ``len(t)`` rows of ``positions``; returns
    their yaws."""
    yaws: FloatArray = yaw + w * t
    rows = positions[len(positions) - len(t) :]
    if abs(w) < 1e-6:
        rows[:, 0] = pos_w[0] + v * t * math.cos(yaw)
        rows[:, 1] = pos_w[1] + v * t * math.sin(yaw)
    else:
        r = v / w
        rows[:, 0] = pos_w[0] + r * (np.sin(yaws) - math.sin(yaw))
        rows[:, 1] = pos_w[1] - r * (np.cos(yaws) - math.cos(yaw))
    return yaws


def footprint_distances(
    positions: FloatArray, yaws: FloatArray, points_w: FloatArray, footprint: Footprint
) -> FloatArray:
    """Signed distance [m] from each point (N,) to the footprint at each pose (K,): (K, N)."""
    rx = points_w[None, :, 0] - positions[:, 0, None]
    ry = points_w[None, :, 1] - positions[:, 1, None]
    return rect_offset_distance(rx, ry, np.cos(yaws)[:, None], np.sin(yaws)[:, None], footprint)


def rect_offset_distance(
    rx: FloatArray, ry: FloatArray, c: FloatArray, s: FloatArray, footprint: Footprint
) -> FloatArray:
    """Signed distance [m] of offsets (rx, ry) from the footprint's centre to its rectangle,
    turned by the yaw whose cosine and sine are ``c`` and ``s`` (all broadcast together)."""
    qx = np.abs(rx * c + ry * s) - footprint.half_length
    qy = np.abs(-rx * s + ry * c) - footprint.half_width
    d: FloatArray = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(
        np.maximum(qx, qy), 0.0
    )
    return d


def candidate_poses(
    pos_w: FloatArray, yaw: float, candidates: list[tuple[float, float]], t: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The unicycle's poses (x, y, yaw), each (C, K), of every candidate command (v, omega) at
    every time of ``t``, as :func:`rollout` has them."""
    vw = np.array(candidates, dtype=float)
    v, w = vw[:, 0:1], vw[:, 1:2]
    yaws: FloatArray = yaw + w * t[None, :]
    straight = np.abs(w) < 1e-6
    r = v / np.where(straight, 1.0, w)
    xs: FloatArray = np.where(
        straight,
        pos_w[0] + v * t[None, :] * math.cos(yaw),
        pos_w[0] + r * (np.sin(yaws) - math.sin(yaw)),
    )
    ys: FloatArray = np.where(
        straight,
        pos_w[1] + v * t[None, :] * math.sin(yaw),
        pos_w[1] - r * (np.cos(yaws) - math.cos(yaw)),
    )
    return xs, ys, yaws


def moving_distances(
    xs: FloatArray, ys: FloatArray, yaws: FloatArray, points: FloatArray, footprint: Footprint
) -> FloatArray:
    """Signed distance [m] from moving points to the footprint, time-aligned: poses
    ``(xs, ys, yaws)`` of shape (C, K) and the points where they will be at each of the K times,
    (K, M, 2); returns (C, K, M)."""
    rx = points[None, :, :, 0] - xs[:, :, None]
    ry = points[None, :, :, 1] - ys[:, :, None]
    return rect_offset_distance(
        rx, ry, np.cos(yaws)[:, :, None], np.sin(yaws)[:, :, None], footprint
    )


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
        # filter()'s work arrays: the pose now, then the rollout's
        self._poses = np.empty((cfg.samples + 1, 2))
        self._yaws = np.empty(cfg.samples + 1)

    def predicted_clearance(
        self, pos_w: FloatArray, yaw: float, v: float, w: float, points_w: FloatArray
    ) -> float:
        poses, yaws = rollout(pos_w, yaw, v, w, self.cfg.horizon_s, self.cfg.samples, self._times)
        return footprint_clearance(poses, yaws, points_w, self.footprint)

    def filter(
        self,
        pos_w: FloatArray,
        yaw: float,
        v: float,
        w: float,
        points_w: FloatArray,
        moving: tuple[FloatArray, FloatArray] | None = None,
    ) -> tuple[float, float, bool]:
        """The command to send: ``(v, omega, intervened)``.

        ``moving``: points of moving obstacles (M, 2) and their velocities (M, 2); each is
        checked where it will be at each time of the rollout, against the pose of that time
        (docs/DESIGN.md, "Moving obstacles")."""
        if moving is not None and len(moving[0]):
            return self._filter_moving(pos_w, yaw, v, w, points_w, moving)
        cfg = self.cfg
        pts = np.asarray(points_w, dtype=float).reshape(-1, 2)
        half_diagonal = self._half_diagonal
        reach = half_diagonal + abs(v) * cfg.horizon_s + 0.3
        sweep = (abs(v) + abs(w) * half_diagonal) * cfg.horizon_s
        if len(pts):
            d_centre = row_norms(pts - pos_w)
            # no point within reach of any pose over the horizon: nothing to check (the
            # reported clearance is then a lower bound from the centre distances)
            lower = float(d_centre.min()) - half_diagonal
            if lower - sweep > cfg.min_clearance:
                self.last_clearance = lower
                return v, w, False
            pts = pts[d_centre < reach]
        if len(pts) == 0:
            now = predicted = math.inf
        else:
            # the pose now (row 0) and the rollout's poses in one evaluation
            poses = self._poses
            poses[0, 0], poses[0, 1] = pos_w[0], pos_w[1]
            yaws = self._yaws
            yaws[0] = yaw
            yaws[1:] = _roll_into(poses, pos_w, yaw, v, w, self._times)
            row_min = footprint_distances(poses, yaws, pts, self.footprint).min(axis=1)
            now, predicted = float(row_min[0]), float(row_min[1:].min())
        self.last_clearance = now
        # nothing can come within min_clearance in the horizon (the rollout is not needed)
        if now - sweep > cfg.min_clearance:
            return v, w, False
        if predicted >= cfg.min_clearance or predicted >= now:
            return v, w, False
        candidates = self._candidates(v, w)
        # every candidate's rollout in one evaluation; the first that keeps the clearance
        # wins, else the first of those that keep the most
        clear = self._candidate_clearances(pos_w, yaw, candidates, pts)
        ok = np.flatnonzero(clear >= cfg.min_clearance)
        best = candidates[int(ok[0]) if len(ok) else int(np.argmax(clear))]
        self.interventions += 1
        return best[0], best[1], True

    def _candidates(self, v: float, w: float) -> list[tuple[float, float]]:
        """The replacements tried for an unsafe (v, omega), in order (module docstring)."""
        cfg = self.cfg
        out: list[tuple[float, float]] = [(v * s, w) for s in cfg.speed_scales]
        for s in cfg.speed_scales:
            out += [(v * s, cfg.steer_rate), (v * s, -cfg.steer_rate)]
        out += [(0.0, cfg.steer_rate), (0.0, -cfg.steer_rate), (-0.1, 0.0), (0.0, 0.0)]
        return out

    def _filter_moving(
        self,
        pos_w: FloatArray,
        yaw: float,
        v: float,
        w: float,
        points_w: FloatArray,
        moving: tuple[FloatArray, FloatArray],
    ) -> tuple[float, float, bool]:
        """:meth:`filter` with moving points: the same rule, every clearance time-aligned."""
        cfg = self.cfg
        pts = np.asarray(points_w, dtype=float).reshape(-1, 2)
        candidates = [(v, w), *self._candidates(v, w)]
        clear, now = self._clearances_moving(pos_w, yaw, candidates, pts, moving)
        self.last_clearance = now
        if clear[0] >= cfg.min_clearance or clear[0] >= now:
            return v, w, False
        ok = np.flatnonzero(clear[1:] >= cfg.min_clearance)
        best = candidates[1 + (int(ok[0]) if len(ok) else int(np.argmax(clear[1:])))]
        self.interventions += 1
        return best[0], best[1], True

    def _clearances_moving(
        self,
        pos_w: FloatArray,
        yaw: float,
        candidates: list[tuple[float, float]],
        pts: FloatArray,
        moving: tuple[FloatArray, FloatArray],
    ) -> tuple[FloatArray, float]:
        """Each candidate's predicted clearance (C,) over static and moving points, and the
        clearance now."""
        t = self._times
        xs, ys, yaws = candidate_poses(pos_w, yaw, candidates, t)
        mp = np.asarray(moving[0], dtype=float).reshape(-1, 2)
        mv = np.asarray(moving[1], dtype=float).reshape(-1, 2)
        ahead = mp[None, :, :] + t[:, None, None] * mv[None, :, :]
        clear = moving_distances(xs, ys, yaws, ahead, self.footprint).min(axis=(1, 2))
        here = np.array([[pos_w[0]]]), np.array([[pos_w[1]]]), np.array([[yaw]])
        now = float(moving_distances(*here, mp[None, :, :], self.footprint).min())
        if len(pts):
            poses = np.column_stack([xs.ravel(), ys.ravel()])
            d = footprint_distances(poses, yaws.ravel(), pts, self.footprint)
            clear = np.minimum(clear, d.reshape(len(candidates), -1).min(axis=1))
            now_static = footprint_distances(
                np.asarray(pos_w, dtype=float)[None, :2], np.array([yaw]), pts, self.footprint
            )
            now = min(now, float(now_static.min()))
        return clear, now

    def _candidate_clearances(
        self, pos_w: FloatArray, yaw: float, candidates: list[tuple[float, float]], pts: FloatArray
    ) -> FloatArray:
        """The predicted clearance [m] of each candidate command (C,) over the horizon."""
        t = self._times
        k = len(t)
        xs, ys, yaws = candidate_poses(pos_w, yaw, candidates, t)
        poses = np.column_stack([xs.ravel(), ys.ravel()])
        d = footprint_distances(poses, yaws.ravel(), pts, self.footprint)
        out: FloatArray = d.reshape(len(candidates), k * len(pts)).min(axis=1)
        return out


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
