"""The drone agent: APF planner, leash, ceiling and geofence, one control period a tick.

The planned target is integrated by the planner and kept within ``max_lead`` of the
drone's measured position, so a drone held back (wind, a slow vehicle) is never
handed a setpoint far away. Each plan carries a preview of the path the drone will
fly (a rollout of the same planner, refreshed once a second), which the robot uses
to tell where a short obstacle sits relative to the route. Pure numpy; time is
passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from agents.drone.apf import ApfConfig, ApfPlanner, PlanStep
from shared.geometry import Arena, FloatArray, Footprint, Obstacle2D, norm2, row_norms


@dataclass(frozen=True)
class DroneAgentConfig:
    apf: ApfConfig = field(default_factory=ApfConfig)
    # control period [s]
    dt: float = 1.0 / 48.0
    # largest horizontal distance between planned target and measured position [m]
    max_lead: float = 0.3
    # goal tolerance [m]
    goal_tolerance: float = 0.15
    # the preview of the path ahead: horizon [s], step [s], refreshed every period [s]
    preview_horizon_s: float = 8.0
    preview_dt_s: float = 0.1
    preview_period_s: float = 1.0
    # deceleration assumed when the drone is told to hold [m/s^2]
    brake_decel: float = 2.0


def berth_for(footprint: Footprint, extra: float = 0.1) -> float:
    """The drone's berth around tall obstacles: robot half-diagonal + ``extra`` [m]."""
    return footprint.half_diagonal + extra


class DroneAgent:
    def __init__(
        self,
        cfg: DroneAgentConfig,
        arena: Arena,
        tall: list[Obstacle2D],
        goal_w: FloatArray,
        start_w: FloatArray,
    ) -> None:
        self.cfg = cfg
        self.planner = ApfPlanner(cfg.apf, arena, tall, goal_w, start_w)
        self._preview: FloatArray | None = None
        self._preview_t = -math.inf
        # the preview in use counts up from 0 each time one is computed; the points already
        # flown are dropped by moving ``preview_start`` along it, never by copying it
        self.preview_id = -1
        self.preview_start = 0

    def stopping_point(self, drone_pos_w: FloatArray, drone_vel_w: FloatArray) -> FloatArray:
        """Where the drone comes to rest braking at ``brake_decel`` from its velocity: the
        point a hold parks it at, so it stops without overshooting back."""
        p = np.asarray(drone_pos_w, dtype=float).copy()
        v = np.asarray(drone_vel_w, dtype=float)[:2]
        p[:2] = p[:2] + v * norm2(v) / (2.0 * self.cfg.brake_decel)
        return p

    def set_map(self, tall: list[Obstacle2D]) -> None:
        self.planner.set_map(tall)
        self._preview = None

    def set_goal(self, goal_w: FloatArray) -> None:
        self.planner.set_goal(goal_w)
        self._preview = None

    def hold(self, drone_pos_w: FloatArray) -> PlanStep:
        """Hold position at ``drone_pos_w``: the planner's target is parked there with
        zero velocity, so it resumes smoothly from there."""
        p = np.asarray(drone_pos_w, dtype=float)
        self.planner.target[:2] = p[:2]
        self.planner.velocity = np.zeros(2)
        target = self.planner.target.copy()
        return PlanStep(
            target, np.zeros(3), target[:2].copy(), False, False, np.array([target[:2], target[:2]])
        )

    def tick(self, t: float, drone_pos_w: FloatArray, robot_pos_w: FloatArray | None) -> PlanStep:
        p = np.asarray(drone_pos_w, dtype=float)[:2]
        lead = self.planner.target[:2] - p
        n = norm2(lead)
        if n > self.cfg.max_lead:
            self.planner.target[:2] = p + lead * (self.cfg.max_lead / n)
        step = self.planner.step(self.cfg.dt, robot_pos_w)
        cfg = self.cfg
        if self._preview is None or t - self._preview_t >= cfg.preview_period_s:
            self._preview = self.planner.preview(cfg.preview_horizon_s, cfg.preview_dt_s)
            self._preview_t = t
            self.preview_id += 1
            self.preview_start = 0
        else:
            # drop the part already flown
            d = row_norms(self._preview[self.preview_start :] - step.target_w[:2])
            self.preview_start += int(np.argmin(d))
        return replace(step, path_w=preview_path(step.target_w, self._preview, self.preview_start))

    @property
    def preview(self) -> FloatArray | None:
        """The whole preview numbered ``preview_id`` (K, 2) [m; world], None before the first."""
        return self._preview


def preview_path(target_w: FloatArray, preview: FloatArray, start: int) -> FloatArray:
    """A plan's path: the planner's target, then the preview from point ``start`` on (K, 2)."""
    return np.concatenate((np.asarray(target_w, dtype=float)[None, :2], preview[start:]))
