"""The robot's speed along its route among moving obstacles: a small space-time search
(docs/DESIGN.md, "Moving obstacles").

Crossing traffic is a question of *when*: the robot keeps to its route and chooses how fast
to go along it. Each control period with a crossing mover in view, a few speed profiles are
rolled along the route over ``horizon_s``: the speed the tracker asks for (``v_nom``) and
each of ``speeds``, each reached from the present speed ``v_0`` at ``accel``::

    v(tau) = v_0 + sign(v_c - v_0) * min(accel * tau, |v_c - v_0|),   s(tau) = s_0 + int v

The footprint at ``s(tau)`` (the route's point there plus the robot's present offset from the
route, turned along the route's tangent) is compared with every moving track's predicted
disc ``c + v_o tau`` (radius ``r_o``); a profile is *clear* when, at every sample,

    d_rect(c(tau) - p(tau)) - r_o >= margin_m + margin_growth_mps * tau

(the growing margin covers the prediction's error, which grows with time). When the
tracker's own speed is clear, nothing changes. Otherwise the robot takes the fastest clear
speed from 0 up to it (it yields: slows or waits), or failing that the slowest clear speed above
it (it goes ahead of the mover), or failing both the gentlest clear backing off, or failing all
the profile whose worst margin is largest (it escapes). Only movers that cross the route are
planned against; one going along it is swerved round by an obstacle link.

Over the first ``still_horizon_s`` a profile must also keep
``still_margin_m`` from the returns that stand still, the footprint rolled straight along the
robot's heading; the tracker's own speed is not held to that (the obstacle links and the
safety layer look after what stands still), the others are.

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.robot.obstacle_links import project_on_polyline
from agents.robot.safety import rect_offset_distance
from shared.geometry import FloatArray, Footprint, row_norms


@dataclass(frozen=True)
class SpeedPlanConfig:
    # how far ahead the profiles are rolled [s] and their time step [s]
    horizon_s: float = 3.0
    step_s: float = 0.1
    # clearance kept from a mover's predicted disc [m], growing by this per second ahead
    margin_m: float = 0.15
    margin_growth_mps: float = 0.08
    # the speeds tried besides the tracker's [m/s] (negative: backing off)
    speeds: tuple[float, ...] = (1.0, 0.75, 0.5, 0.3, 0.15, 0.0, -0.35)
    # the acceleration a profile reaches its speed at [m/s^2]
    accel: float = 1.2
    # a profile also keeps this clearance from the still returns [m] over the first
    # ``still_horizon_s`` [s], rolled straight along the robot's heading (backing off or
    # speeding ahead must not run into what stands still)
    still_margin_m: float = 0.1
    still_horizon_s: float = 1.0

    def __post_init__(self) -> None:
        if self.horizon_s <= 0 or self.step_s <= 0 or self.accel <= 0 or not self.speeds:
            raise ValueError("speed plan horizon, step, acceleration and speeds must be set")


@dataclass(frozen=True)
class SpeedChoice:
    """The speed the robot takes [m/s] and why: ``yield``, ``ahead`` or ``escape``."""

    speed: float
    kind: str


def travel(v0: float, targets: FloatArray, taus: FloatArray, accel: float) -> FloatArray:
    """Distance covered (C, T) at the times ``taus`` when going from ``v0`` to each target
    speed at ``accel``, then holding it."""
    dv = targets[:, None] - v0
    t_acc = np.abs(dv) / accel
    a = np.sign(dv) * accel
    tt = np.minimum(taus[None, :], t_acc)
    out: FloatArray = v0 * taus[None, :] + 0.5 * a * tt**2 + a * tt * (taus[None, :] - tt)
    return out


def _along(route: FloatArray, cum: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points (..., 2) and tangent angles (...) of the route at arc lengths ``s``, continued
    straight past either end."""
    t0 = route[1] - route[0]
    t1 = route[-1] - route[-2]
    t0 = t0 / max(float(np.hypot(*t0)), 1e-9)
    t1 = t1 / max(float(np.hypot(*t1)), 1e-9)
    sc = np.clip(s, 0.0, cum[-1])
    x = np.interp(sc, cum, route[:, 0])
    y = np.interp(sc, cum, route[:, 1])
    before = np.minimum(s, 0.0)
    after = np.maximum(s - cum[-1], 0.0)
    x = x + before * t0[0] + after * t1[0]
    y = y + before * t0[1] + after * t1[1]
    # the tangent of the segment each point is on
    k = np.clip(np.searchsorted(cum, sc, side="right") - 1, 0, len(route) - 2)
    d = route[k + 1] - route[k]
    return np.stack([x, y], axis=-1), np.arctan2(d[..., 1], d[..., 0])


class SpeedPlanner:
    """Chooses the robot's speed along its route against the moving tracks' predictions."""

    def __init__(self, cfg: SpeedPlanConfig, footprint: Footprint) -> None:
        self.cfg = cfg
        self.footprint = footprint
        self.taus: FloatArray = np.arange(0.0, cfg.horizon_s + 1e-9, cfg.step_s)
        self._speeds = np.array(cfg.speeds, dtype=float)

    def margins(
        self,
        route_w: FloatArray,
        pos_w: FloatArray,
        v0: float,
        speeds: FloatArray,
        movers: list[tuple[float, FloatArray]],
    ) -> FloatArray:
        """Each speed's worst margin [m] (C,) over the horizon: the smallest of
        ``d_rect - r_o - margin(tau)`` over the movers (radius, predicted centres (T, 2))."""
        cfg, fp = self.cfg, self.footprint
        route = np.asarray(route_w, dtype=float).reshape(-1, 2)
        cum = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(route, axis=0)))])
        s0, foot, _ = project_on_polyline(pos_w, route)
        offset = pos_w - foot
        s = s0 + travel(v0, speeds, self.taus, cfg.accel)
        points, heading = _along(route, cum, s)
        points = points + offset
        c, sn = np.cos(heading), np.sin(heading)
        need = cfg.margin_m + cfg.margin_growth_mps * self.taus
        worst = np.full(len(speeds), math.inf)
        for radius, centres in movers:
            rx = centres[None, :, 0] - points[..., 0]
            ry = centres[None, :, 1] - points[..., 1]
            d = rect_offset_distance(rx, ry, c, sn, fp)
            worst = np.minimum(worst, (d - radius - need[None, :]).min(axis=1))
        return worst

    def still_clear(
        self, pos_w: FloatArray, yaw: float, v0: float, speeds: FloatArray, still: FloatArray
    ) -> NDArray[np.bool_]:
        """Whether each speed (C,) keeps ``still_margin_m`` from the still returns (N, 2)
        over ``still_horizon_s``, rolled straight along ``yaw``."""
        cfg, fp = self.cfg, self.footprint
        if len(still) == 0:
            return np.ones(len(speeds), dtype=bool)
        taus = self.taus[(self.taus > 0.0) & (self.taus <= cfg.still_horizon_s + 1e-9)]
        ds = travel(v0, speeds, taus, cfg.accel)  # (C, T)
        c, sn = math.cos(yaw), math.sin(yaw)
        # each still return's offset from the footprint's centre at each (speed, time)
        rx = still[None, None, :, 0] - (pos_w[0] + ds[:, :, None] * c)
        ry = still[None, None, :, 1] - (pos_w[1] + ds[:, :, None] * sn)
        d = rect_offset_distance(rx, ry, np.full(1, c), np.full(1, sn), fp)
        ok: NDArray[np.bool_] = d.reshape(len(speeds), -1).min(axis=1) >= cfg.still_margin_m
        return ok

    def choose(
        self,
        route_w: FloatArray,
        pos_w: FloatArray,
        v0: float,
        v_nom: float,
        movers: list[tuple[float, FloatArray]],
        yaw: float = 0.0,
        still: FloatArray | None = None,
    ) -> SpeedChoice | None:
        """The speed to take instead of the tracker's ``v_nom`` (None: keep it), given the
        movers (radius, predicted centres) and the still returns (N, 2)."""
        route = np.asarray(route_w, dtype=float).reshape(-1, 2)
        if not movers or len(route) < 2:
            return None
        speeds = np.concatenate([[v_nom], self._speeds])
        worst = self.margins(route, pos_w, v0, speeds, movers)
        if worst[0] >= 0.0:
            return None
        rest, margin = speeds[1:], worst[1:]
        if still is not None:
            free = self.still_clear(pos_w, yaw, v0, rest, still)
            if np.any(free):  # all blocked: the movers decide alone
                margin = np.where(free, margin, -math.inf)
        clear = margin >= 0.0
        slower = clear & (rest < v_nom) & (rest >= 0.0)
        if np.any(slower):
            return SpeedChoice(float(rest[slower].max()), "yield")
        faster = clear & (rest > v_nom)
        if np.any(faster):
            return SpeedChoice(float(rest[faster].min()), "ahead")
        back = clear & (rest < 0.0)
        if np.any(back):
            return SpeedChoice(float(rest[back].max()), "escape")
        return SpeedChoice(float(rest[int(np.argmax(margin))]), "escape")
