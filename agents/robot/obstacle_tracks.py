"""Short obstacles followed across lidar scans, with a velocity filter and a prediction.

Each track carries a constant-velocity Kalman filter on its cluster centre
(docs/DESIGN.md, "Moving obstacles")::

    state   s = (x, y, vx, vy),   s+ = F s,   F = [[I, dt I], [0, I]]
    process Q = sigma_a^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]   (white acceleration)
    measure z = (x, y) + noise,   R = sigma_z^2 I

A track is *moving* when its returns have confidently moved: the returns of ``baseline_scans``
scans ago are registered on the latest (:mod:`agents.robot.scan_registration`), and the
shift ``s`` over that baseline ``T`` must reach ``min_shift_m``, ``shift_sigmas`` of its own
standard deviation along itself, and ``moving_speed * T``, ``persist`` scans in a row. The
shift is also a velocity measurement ``s / T`` (covariance ``cov(s) / T^2`` plus a floor) for
a moving track's filter, whose velocity covariance is raised to ``sigma_v0^2`` when it starts,
so a mover's estimate converges within a few scans of its start. The centre's test holds
too (either suffices; it sees motion along a face, which moves no face, and clusters with too
few returns to register): ``|v| >= moving_speed`` and ``|v| >= moving_sigmas * sigma_v`` with
``sigma_v = sqrt(trace(P_vv) / 2)``, after at least ``min_updates`` measurements, with its
centre at least ``min_travel_m + r_o / 2`` from where it was first seen, the test agreeing
``persist`` scans in a row (and failing ``persist_still`` in a row to be still again). A
still obstacle's measured centre wanders as the robot sees other faces of it; the travel
condition keeps that from reading as motion. ``predict(t)`` extrapolates a moving track at
constant velocity and holds a static one where it is.

Association is nearest neighbour against each track's predicted centre, inside
``track_gate``; a track unseen for ``forget_s`` is dropped.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from agents.robot.scan_registration import register
from shared.geometry import FloatArray, norm2


class TrackingLimits(Protocol):
    """What the tracker needs of the obstacle links' config."""

    @property
    def track_gate(self) -> float:
        """The largest centre jump matched to the same track between scans [m]."""

    @property
    def forget_s(self) -> float:
        """A track not seen for this long is dropped [s]."""


@dataclass(frozen=True)
class Cluster:
    """One obstacle seen in a scan: centre [m, world] (2,), radius [m], points (N, 2)."""

    center: FloatArray
    radius: float
    points: FloatArray


@dataclass(frozen=True)
class TrackFilterConfig:
    # white-acceleration density of the motion model [m/s^2]
    sigma_accel: float = 0.3
    # standard deviation of a cluster centre's measurement [m]
    sigma_meas: float = 0.05
    # initial velocity standard deviation [m/s]
    sigma_v0: float = 1.0
    # a track is moving above this speed [m/s] ...
    moving_speed: float = 0.12
    # ... and this many velocity standard deviations
    moving_sigmas: float = 3.0
    # ... once it has been measured this many times [-]
    min_updates: int = 3
    # ... and its centre is this far from where it was first seen, plus half its radius [m]
    # (a still obstacle's centre wanders as the robot sees other faces of it)
    min_travel_m: float = 0.25
    # ... and the test has held for this many scans in a row [-]
    persist: int = 2
    # a moving track is still again once the test has failed this many scans in a row [-]
    persist_still: int = 12
    # the returns' own test: registered on those of this many scans before [-] ...
    baseline_scans: int = 3
    # ... their shift at least this long [m] ...
    min_shift_m: float = 0.05
    # ... and this many of its standard deviations [-] ...
    shift_sigmas: float = 5.0
    # ... both scans with at least this many returns [-]
    min_points: int = 4
    # a registration residual's standard deviation [m] (two scans' range noise)
    range_sigma_m: float = 0.015
    # the floor of the shift's velocity measurement's standard deviation [m/s]
    shift_speed_sigma: float = 0.05
    # False: the centre's test alone
    registration: bool = True

    def __post_init__(self) -> None:
        if self.sigma_accel <= 0 or self.sigma_meas <= 0 or self.sigma_v0 <= 0:
            raise ValueError("track filter deviations must be positive")
        if self.baseline_scans < 1 or self.min_points < 3 or self.range_sigma_m <= 0:
            raise ValueError(
                "registration needs a baseline of a scan or more, 3 returns or more and a "
                "positive residual deviation"
            )


@dataclass
class Track:
    """A short obstacle followed across scans: its filtered centre, radius and velocity."""

    track_id: int
    center: FloatArray
    radius: float
    velocity: FloatArray
    last_seen: float
    # the filter's covariance (4, 4) and how many measurements it has taken
    cov: FloatArray = field(default_factory=lambda: np.diag([0.0025, 0.0025, 1.0, 1.0]))
    updates: int = 1
    moving: bool = False
    # consecutive scans the moving test has agreed with its opposite's verdict [-]
    votes: int = 0
    # where its centre was first seen [m, world] (2,)
    origin: FloatArray = field(default_factory=lambda: np.zeros(2))
    # the returns of the latest cluster [m, world] (N, 2)
    points: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    # the last scans' (time [s], returns (N, 2)), oldest first, for the registration
    history: deque[tuple[float, FloatArray]] = field(default_factory=deque)

    @property
    def sigma_v(self) -> float:
        """The velocity's standard deviation [m/s] (RMS of the two axes)."""
        return math.sqrt(max(float(self.cov[2, 2] + self.cov[3, 3]), 0.0) / 2.0)

    def motion(self) -> FloatArray:
        """The velocity the planner acts on [m/s] (2,): the estimate when moving, else zero."""
        return self.velocity if self.moving else np.zeros(2)

    def predict(self, t: float) -> FloatArray:
        """Where the obstacle's centre will be at time ``t`` [m, world] (2,)."""
        if not self.moving:
            return self.center.copy()
        out: FloatArray = self.center + self.velocity * (t - self.last_seen)
        return out


def _kf_step(tr: Track, z: FloatArray, dt: float, cfg: TrackFilterConfig) -> None:
    """One predict-and-correct step of the track's filter with the measurement ``z`` (2,)."""
    s = np.concatenate([tr.center, tr.velocity])
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    q1, q2, q3 = dt**4 / 4.0, dt**3 / 2.0, dt**2
    qa = cfg.sigma_accel**2
    q = qa * np.array([[q1, 0, q2, 0], [0, q1, 0, q2], [q2, 0, q3, 0], [0, q2, 0, q3]], dtype=float)
    s = f @ s
    p = f @ tr.cov @ f.T + q
    # H = [I 0]: the innovation covariance and gain in closed form
    s_inn = p[:2, :2] + cfg.sigma_meas**2 * np.eye(2)
    gain = p[:, :2] @ np.linalg.inv(s_inn)
    s = s + gain @ (z - s[:2])
    p = p - gain @ p[:2, :]
    tr.center, tr.velocity, tr.cov = s[:2].copy(), s[2:].copy(), 0.5 * (p + p.T)


def _velocity_update(tr: Track, v: FloatArray, r: FloatArray) -> None:
    """Correct the track's filter with a velocity measurement ``v`` (2,) of covariance ``r``
    (H = [0 I])."""
    p = tr.cov
    gain = p[:, 2:] @ np.linalg.inv(p[2:, 2:] + r)
    s = np.concatenate([tr.center, tr.velocity])
    s = s + gain @ (v - s[2:])
    p = p - gain @ p[2:, :]
    tr.center, tr.velocity, tr.cov = s[:2].copy(), s[2:].copy(), 0.5 * (p + p.T)


def shift_test(
    tr: Track, t: float, points: FloatArray, cfg: TrackFilterConfig
) -> tuple[bool, tuple[FloatArray, FloatArray] | None]:
    """Whether the returns have confidently moved over the baseline, and the shift's velocity
    measurement (mean (2,), covariance (2, 2)); None when it cannot tell (too few returns, a
    gap in the scans, nothing to register on)."""
    if not cfg.registration or len(tr.history) < cfg.baseline_scans:
        return False, None
    t0, old = tr.history[-cfg.baseline_scans]
    baseline = t - t0
    if len(old) < cfg.min_points or len(points) < cfg.min_points or baseline <= 0:
        return False, None
    if baseline > 1.5 * cfg.baseline_scans * max(t - tr.last_seen, 1e-6):
        return False, None  # scans were missed: the baseline is not what the gate was set for
    reg = register(
        old,
        points,
        0.1 + 0.8 * baseline,
        cfg.range_sigma_m,
        min_points=cfg.min_points,
        guess=tr.motion() * baseline,
    )
    if reg is None:
        return False, None
    measured = (reg.shift / baseline, reg.cov / baseline**2 + cfg.shift_speed_sigma**2 * np.eye(2))
    size = norm2(reg.shift)
    if size < max(cfg.min_shift_m, cfg.moving_speed * baseline):
        return False, measured
    along = reg.shift / size
    sd = math.sqrt(max(float(along @ reg.cov @ along), 0.0))
    return size >= cfg.shift_sigmas * sd, measured


def is_moving(tr: Track, cfg: TrackFilterConfig) -> bool:
    """The contract of "moving": a confidently non-zero speed estimate."""
    speed = norm2(tr.velocity)
    return (
        tr.updates >= cfg.min_updates
        and norm2(tr.center - tr.origin) >= cfg.min_travel_m + 0.5 * tr.radius
        and speed >= cfg.moving_speed
        and speed >= cfg.moving_sigmas * tr.sigma_v
    )


class ObstacleTracker:
    """Nearest-neighbour association of clusters to tracks, each with its filter."""

    def __init__(self, cfg: TrackingLimits, filter_cfg: TrackFilterConfig | None = None) -> None:
        self.cfg = cfg
        self.filter = filter_cfg or TrackFilterConfig()
        self.tracks: dict[int, Track] = {}
        self._next_id = 0

    def update(self, t: float, clusters: list[Cluster]) -> list[Track]:
        gate, forget = self.cfg.track_gate, self.cfg.forget_s
        fc = self.filter
        unmatched = dict(self.tracks)
        for c in clusters:
            center = np.asarray(c.center, dtype=float)
            radius = float(c.radius)
            best_id, best_d = -1, gate
            for tid, tr in unmatched.items():
                pred = tr.center + tr.velocity * (t - tr.last_seen)
                dd = norm2(center - pred)
                if dd < best_d:
                    best_id, best_d = tid, dd
            if best_id >= 0:
                tr = unmatched.pop(best_id)
                _kf_step(tr, center, max(t - tr.last_seen, 1e-6), fc)
                tr.updates += 1
                points = np.asarray(c.points, dtype=float)
                # either test: the returns' shift sees motion across a face at once, the
                # centre's speed sees motion along a face (which moves no face) in time
                shifted, measured = shift_test(tr, t, points, fc)
                verdict = shifted or is_moving(tr, fc)
                tr.history.append((t, points))
                if len(tr.history) > fc.baseline_scans:
                    tr.history.popleft()
                if verdict != tr.moving:
                    tr.votes += 1
                    if tr.votes >= (fc.persist_still if tr.moving else fc.persist):
                        tr.moving, tr.votes = not tr.moving, 0
                        if tr.moving and shifted:
                            # it starts: what the still filter learnt of its velocity is stale
                            tr.cov[2:, 2:] = np.maximum(tr.cov[2:, 2:], fc.sigma_v0**2 * np.eye(2))
                else:
                    tr.votes = 0
                if tr.moving and measured is not None:
                    # a mover's velocity follows its returns' shift; a still track's filter
                    # is left as the centre alone makes it, so its place does not drift
                    _velocity_update(tr, *measured)
                tr.radius = max(0.8 * tr.radius + 0.2 * radius, radius)
                tr.last_seen = t
                tr.points = points
            else:
                tid = self._next_id
                self._next_id += 1
                cov = np.diag([fc.sigma_meas**2] * 2 + [fc.sigma_v0**2] * 2)
                points = np.asarray(c.points, dtype=float)
                self.tracks[tid] = Track(
                    tid,
                    center.copy(),
                    radius,
                    np.zeros(2),
                    t,
                    cov,
                    origin=center.copy(),
                    points=points,
                    history=deque([(t, points)]),
                )
        for tid, tr in list(unmatched.items()):
            if t - tr.last_seen > forget:
                del self.tracks[tid]
        return list(self.tracks.values())
