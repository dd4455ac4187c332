"""The baseline follower: a Nav2-style local planner (DWB, dynamic window) on the robot.

What a warehouse team would put on the robot in place of the impedance method: a standard
local planner in the style of ROS 2 Nav2's DWB controller, following the drone's ground
track over a costmap of the robot's lidar. ``DwbFollower`` stands in for ``RobotAgent``
(the same constructor, ``tick`` and ``RobotCommand``), with the same safety layer and stuck
detector below it: they are the platform's, so the comparison is fair. One plan::

    path    = the drone's ground track from the robot on, the drone, the drone's route
    goal    = the path point ``lookahead`` on, never past the drone (whom the robot follows
              and must not overtake) but for the final goal once the drone is there
    samples = vx_samples x vtheta_samples targets (v, omega) in the dynamic window, each
              rolled forward over sim_time, ramping to its target at the limits
    critics = a weighted sum over the legal trajectories; the cheapest one's target is held
    command = the last command stepped toward the target at the acceleration limits,
              then the safety layer, then the wheels

**Costmap.** Every return of the latest scan is an obstacle, walls and mapped tall
obstacles too. The footprint is the robot's rectangle (docs/DESIGN.md, "Frames and
units"): a circle of its half-diagonal would not fit where the rectangle does. A pose is
lethal when the rectangle grown by footprint_padding holds a return; returns are binned on
a 0.05 m grid, one summed-area table per 5 degree orientation bin, so a pose's count is four
look-ups.
Every return within the padding counts, and one up to about 0.09 m beyond it may (a cell's
diagonal and the bin's turn), as on Nav2's grid. A robot already holding returns within
its padding may take the trajectories that bring no more within it. The inflation cost is
Nav2's, of the centre at distance d from the nearest return: 253 within the inscribed
radius (the half-width), 252 exp(-cost_scaling_factor (d - inscribed)) out to
inflation_radius, 0 beyond.

**Trajectories and critics.** As Nav2's standard generator, the window is what the robot
reaches from its last command (the platform reports no yaw rate) within sim_time at its
acceleration limits; omega = 0 joins the samples so that a straight line can be driven.
The critics keep Nav2's names and scales and count distances in cells (Euclidean, where
Nav2 floods its grid)::

    BaseObstacle  0.02  inflation cost of the last pose; illegal if any pose is lethal
    PathAlign     32    path distance of the point forward_point_distance ahead of it
    PathDist      32    path distance of the last pose
    GoalAlign     24    distance of that point to the goal moved on along the path's heading
    GoalDist      24    distance of the last pose to the local goal
    RotateToGoal  32    near the final goal, not slowing is illegal and v^2 costs
    Oscillation   1     illegal: a sign of v or omega flipped back before the robot moved on

The align critics are off within forward_point_distance of the local goal. RotateToGoal
acts within xy_goal_tolerance, v^2 weighed by slowing_factor; under trans_stopped_velocity
it stops the robot, as the goal has no heading to turn to. Oscillation's bar lifts after
oscillation_reset_dist or _angle. Ties (at the goal every turn scores the same) go to the
smallest turn; with no legal trajectory the target is a stop (Nav2 fails and sends zero).

**Parameters.** ``NAV2_DEFAULTS`` holds Nav2's default of each field that Nav2 has; all
keep it but these. max_vel_x, max_vel_theta, acc_lim_x are the robot's (``TrackerConfig``:
1.0 m/s, 1.5 rad/s, 1.5 m/s^2, docs/DESIGN.md, "Reference tracker"), as Nav2's TurtleBot
defaults (max_vel_x 0.26 m/s) are below the drone's 0.45 m/s cruise (acc_lim_theta keeps
Nav2's 3.2 rad/s^2: the robot has no angular limit). footprint_padding is the safety
layer's 0.05 m, so legal trajectories do not make it act; inflation_radius is the inscribed
radius plus the 0.33 m band Nav2 gives its 0.22 m robot. Nav2's 3 m local window grows to
5.1 m to hold the footprint at the end of a full-speed trajectory; lookahead is half the
3 m (DWB steers to the plan's last pose in the window). Trajectories are stepped by 0.05 s
(0.05 m at top speed) rather than by distance.

**Rate and cost.** A plan is made with every scan (12 Hz) and at controller_frequency
(20 Hz) between; its target is held in between. On a 2-core VM shared with other work (420
trajectories x 34 steps; a 180-beam scan of an aisle with a box in it, or of open floor) a
plan takes 3-5 ms of CPU (median; 8 ms at most), rebuilding the costmap from a scan 2-3 ms.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.robot.agent import GroundTrack, RobotAgentConfig, RobotCommand, Scan
from agents.robot.obstacle_links import Link, scan_points
from agents.robot.safety import SafetyLayer, StuckDetector
from shared.geometry import Arena, FloatArray, Obstacle2D, row_norms
from shared.params import ActiveParams

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocalPlannerConfig:
    # local goal distance along the path [m]; the drone is at the final goal within [m]
    lookahead: float = 1.5
    drone_arrival: float = 0.15
    # local costmap: side of the square window [m] (None: what a full-speed trajectory's
    # footprint can reach, both ways, plus 0.2 m), cell size [m], orientation bins [-]
    costmap_size: float | None = None
    resolution: float = 0.05
    orientation_bins: int = 36
    # inflation radius to the centre [m] (None: inscribed + 0.33 m), decay [1/m]; padding [m]
    inflation_radius: float | None = None
    cost_scaling_factor: float = 3.0
    footprint_padding: float = 0.05
    # velocity samples [-]
    vx_samples: int = 20
    vtheta_samples: int = 20
    # forward simulation: horizon [s] and step [s]
    sim_time: float = 1.7
    time_granularity: float = 0.05
    # limits [m/s], [rad/s], [m/s^2], [rad/s^2]; None: TrackerConfig's v_max, w_max, a_max
    min_vel_x: float = 0.0
    max_vel_x: float | None = None
    max_vel_theta: float | None = None
    acc_lim_x: float | None = None
    acc_lim_theta: float = 3.2
    # plans per second between scans [Hz]
    controller_frequency: float = 20.0
    # critics' scales [-]
    base_obstacle_scale: float = 0.02
    path_align_scale: float = 32.0
    path_dist_scale: float = 32.0
    goal_align_scale: float = 24.0
    goal_dist_scale: float = 24.0
    rotate_to_goal_scale: float = 32.0
    oscillation_scale: float = 1.0
    # PathAlign / GoalAlign: the scored point ahead of the last pose [m]
    forward_point_distance: float = 0.325
    # RotateToGoal: window [m], stopped speed [m/s], weight of v^2 [s^2/m^2]
    xy_goal_tolerance: float = 0.25
    trans_stopped_velocity: float = 0.25
    slowing_factor: float = 5.0
    # Oscillation: the motion that clears a flip [m], [rad]
    oscillation_reset_dist: float = 0.05
    oscillation_reset_angle: float = 0.2

    def __post_init__(self) -> None:
        if min(self.vx_samples, self.vtheta_samples) < 2 or self.orientation_bins < 1:
            raise ValueError("at least two samples of v and of omega, and one orientation bin")
        if min(self.sim_time, self.time_granularity, self.resolution) <= 0:
            raise ValueError("sim_time, time_granularity and resolution must be positive")


# Nav2's default of each field that Nav2 has (DWB, its critics, the costmap's layers)
NAV2_DEFAULTS: dict[str, float] = dict(
    costmap_size=3.0, resolution=0.05, inflation_radius=0.55, cost_scaling_factor=3.0,
    footprint_padding=0.01, vx_samples=20, vtheta_samples=20, sim_time=1.7,
    time_granularity=0.5, min_vel_x=0.0, max_vel_x=0.26, max_vel_theta=1.0, acc_lim_x=2.5,
    acc_lim_theta=3.2, controller_frequency=20.0, base_obstacle_scale=0.02,
    path_align_scale=32.0, path_dist_scale=32.0, goal_align_scale=24.0, goal_dist_scale=24.0,
    rotate_to_goal_scale=32.0, oscillation_scale=1.0, forward_point_distance=0.325,
    xy_goal_tolerance=0.25, trans_stopped_velocity=0.25, slowing_factor=5.0,
    oscillation_reset_dist=0.05, oscillation_reset_angle=0.2,
)  # fmt: skip
# Nav2's costs next to an obstacle (the top of the inflation decay), within the inscribed radius
INFLATED_MAX, INSCRIBED = 252.0, 253.0


class FootprintCostmap:
    """The latest scan's returns on a local grid, one summed-area table per orientation bin
    (``bins`` over [0, pi): the rectangle is symmetric), so that the returns under a
    footprint-sized box at any pose are counted with four look-ups."""

    def __init__(self, size: float, resolution: float, bins: int) -> None:
        self.n, self.res = int(math.ceil(size / resolution)), resolution
        self.bins, self.step = bins, math.pi / bins
        th = np.arange(bins) * self.step
        self._cos, self._sin = np.cos(th), np.sin(th)
        self.center = np.zeros(2)
        self.points = np.zeros((0, 2))
        self.table = np.zeros(bins * (self.n + 1) ** 2, dtype=np.int32)

    def update(self, points_w: FloatArray, center_w: FloatArray) -> None:
        n, m = self.n, self.n + 1
        self.center = np.asarray(center_w, dtype=float)[:2].copy()
        self.points = np.asarray(points_w, dtype=float).reshape(-1, 2)
        rel = self.points - self.center
        c, s = self._cos[:, None], self._sin[:, None]
        i = np.floor((rel[:, 0] * c + rel[:, 1] * s) / self.res + 0.5 * n).astype(np.intp)
        j = np.floor((rel[:, 1] * c - rel[:, 0] * s) / self.res + 0.5 * n).astype(np.intp)
        ok = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        k = np.broadcast_to(np.arange(self.bins)[:, None], i.shape)
        flat = (k[ok] * m + i[ok] + 1) * m + j[ok] + 1
        grid = np.bincount(flat, minlength=self.bins * m * m).astype(np.int32)
        grid = grid.reshape(self.bins, m, m)
        np.cumsum(grid, axis=1, out=grid)
        np.cumsum(grid, axis=2, out=grid)
        self.table = grid.ravel()

    def count(
        self, x: FloatArray, y: FloatArray, yaw: FloatArray, half_length: float, half_width: float
    ) -> NDArray[np.int32]:
        """Returns (P,) in the box of these half extents about each pose (P,), grown to
        cover the box over the pose's orientation bin and to whole cells."""
        n, m = self.n, self.n + 1
        q = yaw / self.step
        k = np.rint(q)
        d = np.abs(q - k) * self.step
        k = k.astype(np.intp) % self.bins
        c, s = self._cos[k], self._sin[k]
        rx, ry = x - self.center[0], y - self.center[1]
        u = (rx * c + ry * s) / self.res + 0.5 * n
        v = (ry * c - rx * s) / self.res + 0.5 * n
        cd, sd = np.cos(d), np.sin(d)
        eu = (half_length * cd + half_width * sd) / self.res
        ev = (half_length * sd + half_width * cd) / self.res
        i0, i1, j0, j1 = (
            np.clip(np.floor(e), 0, n).astype(np.intp)
            for e in (u - eu, u + eu + 1, v - ev, v + ev + 1)
        )
        t, base = self.table, k * (m * m)
        r0, r1 = base + i0 * m, base + i1 * m
        out: NDArray[np.int32] = t[r1 + j1] - t[r0 + j1] - t[r1 + j0] + t[r0 + j0]
        return out


def polyline_distance(points: FloatArray, path: FloatArray) -> FloatArray:
    """Distance [m] from each point (S, 2) to the polyline ``path`` (M, 2)."""
    if len(path) == 1:
        return row_norms(points - path[0])
    a, ab = path[:-1], np.diff(path, axis=0)
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    rx = points[:, None, 0] - a[None, :, 0]
    ry = points[:, None, 1] - a[None, :, 1]
    t = np.clip((rx * ab[:, 0] + ry * ab[:, 1]) / len2, 0.0, 1.0)
    out: FloatArray = np.hypot(rx - t * ab[:, 0], ry - t * ab[:, 1]).min(axis=1)
    return out


def along(path: FloatArray, s: FloatArray, s_query: float) -> tuple[FloatArray, int]:
    """The point at arc length ``s_query`` on ``path`` (arc lengths ``s``), and the index of
    the last path point before it."""
    s_query = min(max(s_query, 0.0), float(s[-1]))
    k = min(int(np.searchsorted(s, s_query, side="right")) - 1, len(path) - 2)
    if k < 0:
        return path[0].copy(), 0
    seg = s[k + 1] - s[k]
    f = 0.0 if seg <= 1e-12 else (s_query - s[k]) / seg
    return path[k] + f * (path[k + 1] - path[k]), k


@dataclass(frozen=True)
class Plan:
    """One plan: the chosen target (v, omega), its trajectory (K, 3: x, y, yaw; empty when
    no trajectory was legal), the local goal (2,), and how many of the samples were legal."""

    t: float
    v: float
    omega: float
    poses: FloatArray
    local_goal: FloatArray
    legal: int
    samples: int


@dataclass
class NoObstacleLinks:
    """The baseline forms no obstacle links; the runner counts ``formed_count``."""

    formed_count: int = 0
    links: dict[int, Link] = field(default_factory=dict)


class Oscillation:
    """Nav2's oscillation critic over (v, omega): once a sign has flipped, flipping it back
    is barred until the robot has moved or turned far enough from where it flipped."""

    def __init__(self, reset_dist: float, reset_angle: float) -> None:
        self.reset_dist, self.reset_angle = reset_dist, reset_angle
        self.sign = np.zeros(2)
        self.barred = np.full(2, np.nan)  # the sign each may not take (nan: none)
        self.flip_pose = (0.0, 0.0, 0.0)

    def legal(
        self, pos: FloatArray, yaw: float, vt: FloatArray, wt: FloatArray
    ) -> NDArray[np.bool_]:
        fx, fy, fyaw = self.flip_pose
        moved = math.hypot(pos[0] - fx, pos[1] - fy) >= self.reset_dist
        if moved or abs(math.remainder(yaw - fyaw, 2.0 * math.pi)) >= self.reset_angle:
            self.barred[:] = np.nan
        out: NDArray[np.bool_] = (np.sign(vt) != self.barred[0]) & (np.sign(wt) != self.barred[1])
        return out

    def chosen(self, pos: FloatArray, yaw: float, v: float, w: float) -> None:
        new = np.sign([v, w])
        flipped = (new != 0.0) & (self.sign != 0.0) & (new != self.sign)
        if flipped.any():
            self.barred[flipped] = -new[flipped]
            self.flip_pose = (float(pos[0]), float(pos[1]), yaw)
        self.sign = np.where(new != 0.0, new, self.sign)


class DwbFollower:
    """The baseline: a DWB local planner following the drone (module docstring)."""

    def __init__(
        self,
        cfg: RobotAgentConfig,
        active: ActiveParams,
        goal_w: FloatArray,
        arena: Arena,
        tall: list[Obstacle2D],
        planner: LocalPlannerConfig | None = None,
    ) -> None:
        self.cfg, self.active, self.arena, self.tall = cfg, active, arena, list(tall)
        self.goal = np.asarray(goal_w, dtype=float)[:2].copy()
        p = self.planner = planner or LocalPlannerConfig()
        tr, fp = cfg.tracker, cfg.footprint
        self.v_max = tr.v_max if p.max_vel_x is None else p.max_vel_x
        self.w_max = tr.w_max if p.max_vel_theta is None else p.max_vel_theta
        self.a_max = tr.a_max if p.acc_lim_x is None else p.acc_lim_x
        self.alpha_max = p.acc_lim_theta
        self.inscribed = fp.half_width
        r_infl = p.inflation_radius
        self.inflation_radius = self.inscribed + 0.33 if r_infl is None else r_infl
        if self.inflation_radius < self.inscribed:
            raise ValueError("inflation_radius must be at least the footprint's inscribed radius")
        self.safety = SafetyLayer(fp, cfg.safety)
        self.stuck = StuckDetector(cfg.safety)
        self.links = NoObstacleLinks()
        reach = self.v_max * p.sim_time + fp.half_diagonal + p.footprint_padding + 0.2
        size = 2.0 * reach if p.costmap_size is None else p.costmap_size
        self.costmap = FootprintCostmap(size, p.resolution, p.orientation_bins)
        self._half = (fp.half_length + p.footprint_padding, fp.half_width + p.footprint_padding)
        self._steps = max(1, int(round(p.sim_time / p.time_granularity)))
        self.track = GroundTrack()
        self._cmd = (0.0, 0.0)
        self.plan: Plan | None = None
        self.oscillation = Oscillation(p.oscillation_reset_dist, p.oscillation_reset_angle)

    def set_map(self, tall: list[Obstacle2D]) -> None:
        """Kept for the interface: the costmap is built from the lidar alone."""
        self.tall = list(tall)

    def set_params(self, active: ActiveParams) -> None:
        """Accepted and ignored (only recorded): the baseline has no impedance parameters."""
        self.active = active

    def set_goal(self, goal_w: FloatArray) -> None:
        self.goal = np.asarray(goal_w, dtype=float)[:2].copy()
        self.plan = None

    def _path(
        self, pos: FloatArray, p_d: FloatArray, route: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, float]:
        """The path from the robot on (K, 2), its arc lengths (K,), and the arc length that
        caps the local goal (the drone's, or the path's end once the drone has arrived)."""
        track = self.track.ahead_of(pos)
        parts = [track, p_d[None]]
        if route is not None and len(route):
            parts.append(np.asarray(route, dtype=float).reshape(len(route), -1)[:, :2])
        arrived = math.dist(p_d, self.goal) <= self.planner.drone_arrival
        if arrived:
            parts.append(self.goal[None])
        path = np.vstack(parts)
        s = np.concatenate(([0.0], np.cumsum(row_norms(np.diff(path, axis=0)))))
        return path, s, float(s[-1] if arrived else s[len(track)])

    def window(self, v0: float, w0: float) -> tuple[FloatArray, FloatArray]:
        """The sampled targets (S,) v [m/s] and omega [rad/s] of the dynamic window."""
        p = self.planner
        span_v, span_w = self.a_max * p.sim_time, self.alpha_max * p.sim_time
        v_lo, v_hi = max(p.min_vel_x, v0 - span_v), min(self.v_max, v0 + span_v)
        w_lo, w_hi = max(-self.w_max, w0 - span_w), min(self.w_max, w0 + span_w)
        vs = np.linspace(v_lo, max(v_lo, v_hi), p.vx_samples)
        ws = np.linspace(w_lo, max(w_lo, w_hi), p.vtheta_samples)
        if w_lo < 0.0 < w_hi:
            ws = np.sort(np.append(ws, 0.0))
        vt, wt = np.meshgrid(vs, ws, indexing="ij")
        return vt.ravel(), wt.ravel()

    def rollout(
        self, pos: FloatArray, yaw: float, v0: float, w0: float, vt: FloatArray, wt: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Poses (S, K) x, y, yaw of each target's trajectory, ramping at the limits."""
        dt = self.planner.time_granularity
        t = dt * np.arange(1, self._steps + 1)
        v = v0 + np.clip((vt - v0)[:, None], -self.a_max * t, self.a_max * t)
        w = w0 + np.clip((wt - w0)[:, None], -self.alpha_max * t, self.alpha_max * t)
        yaws = yaw + np.cumsum(w * dt, axis=1)
        mid = yaws - 0.5 * w * dt
        xs = pos[0] + np.cumsum(v * np.cos(mid) * dt, axis=1)
        ys = pos[1] + np.cumsum(v * np.sin(mid) * dt, axis=1)
        return xs, ys, yaws

    def inflation_cost(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Nav2's inflation cost [0, 253] of each pose's centre (P,)."""
        pts = self.costmap.points
        d = np.full(len(x), math.inf)
        if len(pts):
            d = np.sqrt(((x[:, None] - pts[:, 0]) ** 2 + (y[:, None] - pts[:, 1]) ** 2).min(1))
        decay = INFLATED_MAX * np.exp(
            -self.planner.cost_scaling_factor * np.maximum(d - self.inscribed, 0.0)
        )
        cost = np.where(d <= self.inflation_radius, decay, 0.0)
        out: FloatArray = np.where(d <= self.inscribed, INSCRIBED, cost)
        return out

    def _choose(
        self, t: float, pos: FloatArray, yaw: float, p_d: FloatArray, route: FloatArray | None
    ) -> Plan:
        p, (v0, w0) = self.planner, self._cmd
        path, s, s_cap = self._path(pos, p_d, route)
        s_goal = min(p.lookahead, s_cap)
        goal, _ = along(path, s, s_goal)
        # GoalAlign draws the forward point to the goal moved on along the path's heading
        ahead = goal - along(path, s, s_goal - p.forward_point_distance)[0]
        n_ahead = math.hypot(ahead[0], ahead[1])
        heading = ahead / n_ahead if n_ahead > 1e-6 else np.array([math.cos(yaw), math.sin(yaw)])
        end_pt, k = along(path, s, p.lookahead)
        critic_path = np.vstack([path[: k + 1], end_pt[None]])
        in_window = math.dist(pos, self.goal) <= p.xy_goal_tolerance
        if in_window and abs(v0) <= p.trans_stopped_velocity:
            return Plan(t, 0.0, 0.0, np.zeros((0, 3)), self.goal.copy(), 0, 0)
        vt, wt = self.window(v0, w0)
        xs, ys, yaws = self.rollout(pos, yaw, v0, w0, vt, wt)
        (n_s, n_k), (hl, hw) = xs.shape, self._half
        now = self.costmap.count(pos[:1], pos[1:], np.array([yaw]), hl, hw)
        held = self.costmap.count(xs.ravel(), ys.ravel(), yaws.ravel(), hl, hw)
        legal = ~(held.reshape(n_s, n_k) > now[0]).any(axis=1)
        ex, ey, eyaw = xs[:, -1], ys[:, -1], yaws[:, -1]
        cost = p.base_obstacle_scale * self.inflation_cost(ex, ey)
        end = np.stack([ex, ey], axis=1)
        fpd = p.forward_point_distance
        fwd = end + fpd * np.stack([np.cos(eyaw), np.sin(eyaw)], axis=1)
        cells = 1.0 / p.resolution
        cost += p.path_dist_scale * cells * polyline_distance(end, critic_path)
        cost += p.goal_dist_scale * cells * row_norms(end - goal)
        if math.dist(pos, goal) > p.forward_point_distance:
            cost += p.path_align_scale * cells * polyline_distance(fwd, critic_path)
            cost += p.goal_align_scale * cells * row_norms(fwd - goal - fpd * heading)
        if in_window:
            legal &= vt * vt < v0 * v0
            cost += p.rotate_to_goal_scale * p.slowing_factor * vt * vt
        legal &= self.oscillation.legal(pos, yaw, vt, wt)
        n_legal = int(legal.sum())
        if n_legal == 0:
            logger.debug("no legal trajectory at t=%.2f s: stopping", t)
            return Plan(t, 0.0, 0.0, np.zeros((0, 3)), goal, 0, n_s)
        best = int(np.argmin(np.where(legal, cost + 1e-3 * np.abs(wt), np.inf)))
        self.oscillation.chosen(pos, yaw, float(vt[best]), float(wt[best]))
        poses = np.stack([xs[best], ys[best], yaws[best]], axis=1)
        return Plan(t, float(vt[best]), float(wt[best]), poses, goal, n_legal, n_s)

    def tick(
        self,
        t: float,
        pos_w: FloatArray,
        yaw: float,
        vel_w: FloatArray,
        drone_pos_w: FloatArray,
        drone_vel_w: FloatArray,
        scan: Scan | None = None,
        drone_route_w: FloatArray | None = None,
    ) -> RobotCommand:
        cfg = self.cfg
        pos = np.asarray(pos_w, dtype=float)[:2]
        p_d = np.asarray(drone_pos_w, dtype=float)[:2]
        self.track.add(p_d)
        if scan is not None:
            pts, ok = scan_points(scan.origin_w, scan.yaw, scan.angles, scan.ranges, scan.max_range)
            self.costmap.update(pts[ok], pos)
        period = 1.0 / self.planner.controller_frequency
        if self.plan is None or scan is not None or t - self.plan.t >= period - 1e-9:
            self.plan = self._choose(t, pos, yaw, p_d, drone_route_w)
        v0, w0 = self._cmd
        dv, dw = self.a_max * cfg.dt, self.alpha_max * cfg.dt
        v = min(max(self.plan.v, v0 - dv), v0 + dv)
        w = min(max(self.plan.omega, w0 - dw), w0 + dw)
        v, w, intervened = self.safety.filter(pos, yaw, v, w, self.costmap.points)
        self._cmd = (v, w)
        d_goal = math.dist(pos, self.goal)
        stuck = self.stuck.update(t, d_goal, done=d_goal <= cfg.goal_tolerance)
        return self._command(v, w, self.plan.local_goal, intervened, stuck)

    def brake(
        self, t: float, pos_w: FloatArray, stop_now: bool = False, decel: float | None = None
    ) -> RobotCommand:
        """Brake to a stop and hold, as ``RobotAgent.brake``: the speed falls at ``decel``
        [m/s^2] (default: acc_lim_x), or at once with ``stop_now``; the stuck timer is
        paused and the next tick plans afresh."""
        v_prev = self._cmd[0]
        step = (self.a_max if decel is None else decel) * self.cfg.dt
        v = 0.0 if stop_now else math.copysign(max(abs(v_prev) - step, 0.0), v_prev)
        self._cmd = (v, 0.0)
        self.plan = None
        self.stuck.reset(t)
        return self._command(v, 0.0, np.asarray(pos_w, dtype=float)[:2], False, False)

    def _command(
        self, v: float, w: float, x_ref: FloatArray, intervened: bool, stuck: bool
    ) -> RobotCommand:
        wl, wr = self.cfg.drive.wheel_speeds(v, w)
        z, c = np.zeros(2), self.safety.last_clearance
        return RobotCommand(v, w, wl, wr, x_ref.copy(), z, z.copy(), (), intervened, stuck, c)
