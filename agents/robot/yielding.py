"""Yielding to crossing traffic, and escaping a mover that drives at a waiting robot.

Obstacle links (paper eq. 3) swerve round what stands beside the route. A mover that crosses
the route is a question of *when*, not *where*: the robot lets it pass (docs/DESIGN.md,
"Moving obstacles"). For each moving track, its predicted centre ``c(tau) = c + v tau`` is
sampled over ``horizon_s`` and projected on the route the robot follows (arc length ``s``,
signed lateral offset ``l``). The mover *occupies the way* at ``tau`` when
``|l(tau)| < r_o + half_width + corridor_margin``; over the samples that do, it holds the
stretch ``[s_in, s_out]`` of the route during ``[tau_in, tau_out]``.

At its cruise speed ``v_c`` the robot's footprint would cover that stretch during
``[(s_in - s_r - hl) / v_c, (s_out - s_r + hl) / v_c]`` (``s_r`` the robot's place,
``hl`` its half-length). When the two intervals, the mover's widened by ``time_margin_s``,
overlap, the robot yields: its speed is capped so that its front stops ``stop_gap_m`` short
of the stretch and reaches that line no sooner than the mover leaves::

    d_stop = s_in - s_r - hl - stop_gap_m
    v_cap  = min( max(d_stop, 0) / (tau_out + time_margin_s),  sqrt(2 a_brake max(d_stop, 0)) )

A robot whose way is clear before the mover arrives goes first. The reference (the drone's
ground track through the impedance link) runs on while the robot waits: the link stretches,
the drone's leash holds the drone, and the robot closes up when it goes again.

Escape: when, at its present speed, a mover's predicted centre would come within
``r_o + half_width + escape_margin_m`` of the robot's footprint inside ``escape_horizon_s``,
the robot takes whichever of going on, speeding ahead, stopping or backing off keeps the
larger predicted distance (:meth:`Yielder.escape`).

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.robot.obstacle_tracks import Track
from agents.robot.speed_plan import travel
from shared.geometry import FloatArray, Footprint, row_norms


@dataclass(frozen=True)
class YieldConfig:
    # yield to crossing movers and escape them (False: only links and the safety layer)
    enabled: bool = True
    # how: "space-time" (agents.robot.speed_plan, the speed along the route searched against
    # every mover's prediction) or "windows" (the cap and escape below)
    planner: str = "space-time"
    # how far ahead a mover is predicted [s] and the step of the prediction [s]
    horizon_s: float = 6.0
    step_s: float = 0.1
    # half-width of the way a mover occupies, beyond r_o + the footprint's half-width [m]
    corridor_margin_m: float = 0.25
    # the robot's front waits this far short of the occupied stretch [m]
    stop_gap_m: float = 0.3
    # the mover's occupation is widened by this on both sides [s]
    time_margin_s: float = 0.6
    # the robot's cruise speed for the timing [m/s] and its braking [m/s^2]
    cruise_speed: float = 0.5
    brake: float = 1.0
    # escape a mover predicted this close to the robot [m], within this time [s]
    escape_margin_m: float = 0.15
    escape_horizon_s: float = 2.0
    # the speeds tried to get out of the way: ahead [m/s] and back [m/s]
    fast_speed: float = 1.0
    escape_speed: float = 0.35

    def __post_init__(self) -> None:
        if self.horizon_s <= 0 or self.step_s <= 0 or self.cruise_speed <= 0 or self.brake <= 0:
            raise ValueError("yield horizon, step, cruise speed and braking must be positive")
        if self.planner not in ("space-time", "windows"):
            raise ValueError(f"yield planner must be space-time or windows, got {self.planner!r}")


@dataclass(frozen=True)
class Conflict:
    """A mover that will occupy the robot's way: which, where and when."""

    track_id: int
    # the stretch of the route it holds [m, arc length from the route's start]
    s_in: float
    s_out: float
    # when it holds it [s from now]
    tau_in: float
    tau_out: float


def _project_many(
    points: FloatArray, path: FloatArray, cum: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Arc length (N,) and signed lateral offset (N,) (left positive) of points on a polyline."""
    a = path[:-1]
    ab = path[1:] - a
    seg = row_norms(ab)
    seg = np.where(seg > 1e-9, seg, 1e-9)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nkj,kj->nk", rel, ab) / (seg**2)[None, :], 0.0, 1.0)
    feet = a[None, :, :] + t[:, :, None] * ab[None, :, :]
    d = np.linalg.norm(points[:, None, :] - feet, axis=2)
    k = np.argmin(d, axis=1)
    idx = np.arange(len(points))
    tangent = ab[k] / seg[k][:, None]
    off = points - feet[idx, k]
    lateral = tangent[:, 0] * off[:, 1] - tangent[:, 1] * off[:, 0]
    s = cum[k] + t[idx, k] * seg[k]
    return s, lateral


def predicted(tr: Track, t: float, taus: FloatArray) -> FloatArray:
    """A moving track's centre (K, 2) at the times ``t + taus`` [s], at constant velocity."""
    ahead = taus + (t - tr.last_seen)
    out: FloatArray = tr.center[None, :] + ahead[:, None] * tr.velocity[None, :]
    return out


class Yielder:
    """Decides, each control period, the speed cap (or escape) that moving tracks impose."""

    def __init__(self, cfg: YieldConfig, footprint: Footprint) -> None:
        self.cfg = cfg
        self.footprint = footprint
        # counts of control periods spent yielding and escaping
        self.yield_ticks = 0
        self.escape_ticks = 0
        self._taus = np.arange(0.0, cfg.horizon_s + 1e-9, cfg.step_s)

    def conflicts_on(
        self, t: float, path_w: FloatArray, s_robot: float, tracks: list[Track]
    ) -> list[Conflict]:
        """The moving tracks that will occupy the route ahead, each with its stretch and times."""
        cfg, fp = self.cfg, self.footprint
        path = np.asarray(path_w, dtype=float).reshape(-1, 2)
        if len(path) < 2:
            return []
        cum = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(path, axis=0)))])
        out: list[Conflict] = []
        for tr in tracks:
            if not tr.moving:
                continue
            pts = predicted(tr, t, self._taus)
            s, lateral = _project_many(pts, path, cum)
            half = tr.radius + fp.half_width + cfg.corridor_margin_m
            occupied = (np.abs(lateral) < half) & (s > s_robot - fp.half_length) & (s < cum[-1])
            if not np.any(occupied):
                continue
            taus = self._taus[occupied]
            out.append(
                Conflict(
                    tr.track_id,
                    float(s[occupied].min()) - tr.radius,
                    float(s[occupied].max()) + tr.radius,
                    float(taus.min()),
                    float(taus.max()),
                )
            )
        return out

    def speed_cap(self, s_robot: float, conflicts: list[Conflict]) -> float:
        """The largest forward speed [m/s] that lets every conflicting mover pass (inf: none)."""
        cfg, hl = self.cfg, self.footprint.half_length
        cap = math.inf
        for c in conflicts:
            r_in = (c.s_in - s_robot - hl) / cfg.cruise_speed
            r_out = (c.s_out - s_robot + hl) / cfg.cruise_speed
            if r_out < c.tau_in - cfg.time_margin_s:
                continue  # the robot is through before the mover arrives
            if r_in > c.tau_out + cfg.time_margin_s:
                continue  # the mover is gone before the robot gets there
            d_stop = max(c.s_in - s_robot - hl - cfg.stop_gap_m, 0.0)
            wait = c.tau_out + cfg.time_margin_s
            cap = min(cap, d_stop / max(wait, 1e-3), math.sqrt(2.0 * cfg.brake * d_stop))
        return cap

    def escape(
        self, t: float, pos_w: FloatArray, yaw: float, speed: float, tracks: list[Track]
    ) -> float | None:
        """The speed [m/s] that takes the robot out of a mover's way, None when none must.

        Over ``escape_horizon_s`` the robot's footprint centre is rolled straight on at each
        of: its present speed, ``v_fast`` ahead, a stop, ``escape_speed`` back (each reached at
        ``brake``); when the present speed brings a mover's predicted centre within
        ``r_o + half_width + escape_margin_m``, the option that keeps the largest smallest
        distance is taken."""
        cfg, fp = self.cfg, self.footprint
        taus = self._taus[self._taus <= cfg.escape_horizon_s]
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        movers = []
        for tr in tracks:
            if tr.moving:
                movers.append((tr.radius, predicted(tr, t, taus)))
        if not movers:
            return None
        options = (speed, cfg.fast_speed, 0.0, -cfg.escape_speed)
        gaps = []
        for covered in travel(speed, np.array(options), taus, cfg.brake):
            robot = pos_w[None, :] + covered[:, None] * heading[None, :]
            # distance to the footprint, a capsule along the heading
            gap = math.inf
            for radius, mover in movers:
                rel = mover - robot
                along = np.clip(rel @ heading, -fp.half_length, fp.half_length)
                nearest = robot + along[:, None] * heading[None, :]
                d = row_norms(mover - nearest) - radius - fp.half_width
                gap = min(gap, float(d.min()))
            gaps.append(gap)
        if gaps[0] >= cfg.escape_margin_m:
            return None
        best = int(np.argmax(gaps))
        return None if best == 0 else float(options[best])
