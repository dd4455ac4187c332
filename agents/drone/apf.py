"""The drone's planner: an Artificial Potential Field over the tall obstacles (eq. 1).

Paper eq. 1, read as a velocity field (docs/DESIGN.md, "Control laws")::

    F_total = F_att + sum_i F_rep,i
    F_att   = k_att * d_g                                   toward the goal
    F_rep,i = k_rep * (1/d_o,i - 1/d_safe)   if d_o,i <= d_safe   (else 0)
                                            away from obstacle i's surface

with d_g the distance to the goal [m], d_o,i the distance to obstacle i's surface
[m], k_att [1/s] and k_rep [m^2/s], so F is a velocity [m/s].

What plain APF lacks, added here and each switchable for tests:

* A way out of local minima. A visibility graph over the tall obstacles inflated by
  the berth is solved once per map; the attraction pulls toward the best visible
  node of that graph (the goal itself whenever it is in sight), and the part of a
  repulsion that points against that direction is dropped, so attraction and
  repulsion can never cancel (goal behind an obstacle, a symmetric gap).
* A guaranteed berth: a control-barrier condition ``n_i . v >= -alpha (d_o,i - berth)``
  keeps the drone at least ``berth`` from every tall obstacle's surface (berth =
  robot half-diagonal + 0.1 m, so the robot below clears it too) and ``wall_berth``
  from the walls (the geofence).
* A leash: ``u . v <= alpha (leash - |p - p_robot|)`` with ``u`` pointing from the
  robot to the drone, so the drone slows or waits for the robot.
* A speed limit, an acceleration limit, a cruise altitude and a ceiling.

Pure numpy: no simulator, no bus.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass

import numpy as np

from shared.geometry import Arena, FloatArray, Footprint, Obstacle2D, norm2

logger = logging.getLogger(__name__)
_DEFAULT_BERTH = Footprint().half_diagonal + 0.1


@dataclass(frozen=True)
class ApfConfig:
    # attraction gain k_att [1/s]
    k_att: float = 1.0
    # repulsion gain k_rep [m^2/s]
    k_rep: float = 0.12
    # repulsion influence distance d_safe from the obstacle surface [m]
    d_safe: float = 1.2
    # closest allowed approach to a tall obstacle's surface [m]: the default robot's
    # half-diagonal + 0.1 m (sim.runner.make_config derives it from the footprint in use)
    berth: float = _DEFAULT_BERTH
    # closest allowed approach to a wall [m] (the geofence)
    wall_berth: float = _DEFAULT_BERTH
    # barrier rate alpha [1/s]
    barrier_rate: float = 2.0
    # passes of the cyclic projection onto the barrier constraints [-]
    barrier_passes: int = 6
    # horizontal speed limit [m/s]; below the robot's cruise speed (0.5 m/s), so the
    # robot, whose swerving path is longer, has the headroom to keep up
    v_max: float = 0.45
    # horizontal acceleration limit [m/s^2]
    a_max: float = 0.8
    # cruise altitude [m]
    cruise_alt: float = 1.0
    # ceiling [m]
    ceiling: float = 2.5
    # the drone waits when it is this far from the robot [m]
    leash: float = 1.5
    # barrier rate of the leash [1/s]
    leash_rate: float = 1.0
    # distance to the goal under which the planner holds the goal [m]; under v_max * dt / 2,
    # so capturing the goal is never a jump faster than the speed limit
    hold_radius: float = 0.004
    # extra clearance of visibility-graph nodes beyond the berth [m]
    node_margin: float = 0.06
    # use the visibility-graph guide and drop opposing repulsion (False: plain APF)
    escape_minima: bool = True
    # the route to the goal is recomputed every this many steps [-]
    route_every: int = 4

    def __post_init__(self) -> None:
        if self.k_att <= 0 or self.k_rep < 0 or self.v_max <= 0 or self.a_max <= 0:
            raise ValueError("APF gains and limits must be positive")
        if self.d_safe <= self.berth:
            raise ValueError(f"d_safe ({self.d_safe}) must exceed the berth ({self.berth})")
        if self.ceiling < self.cruise_alt:
            raise ValueError("ceiling must be at or above the cruise altitude")


@dataclass(frozen=True)
class PlanStep:
    """One planner output: the planned target and its velocity (world frame)."""

    # planned target position [m, world] (3,)
    target_w: FloatArray
    # planned velocity [m/s, world] (3,)
    velocity_w: FloatArray
    # the point the attraction pulls toward [m, world] (2,)
    carrot_w: FloatArray
    # True once the target holds the goal
    at_goal: bool
    # True while the leash limits the motion
    leashed: bool
    # the route ahead: the visibility route (target, carrot, ..., goal) from ``step``, or
    # the drone agent's preview of the path it will fly [m, world] (K, 2)
    path_w: FloatArray


def _segment_clear(
    a: FloatArray,
    b: FloatArray,
    tall: list[Obstacle2D],
    arena: Arena,
    berth: float,
    wall_berth: float,
) -> bool:
    """Does the segment a-b keep ``berth`` from every tall obstacle and ``wall_berth``
    from the walls? Exact (closed-form segment distances), no sampling."""
    ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
    lo_x, hi_x = arena.x_min + wall_berth - 1e-9, arena.x_max - wall_berth + 1e-9
    lo_y, hi_y = arena.y_min + wall_berth - 1e-9, arena.y_max - wall_berth + 1e-9
    if not (
        lo_x <= ax <= hi_x and lo_x <= bx <= hi_x and lo_y <= ay <= hi_y and lo_y <= by <= hi_y
    ):
        return False
    return all(ob.segment_distance(ax, ay, bx, by) >= berth - 1e-9 for ob in tall)


class VisibilityGuide:
    """Shortest collision-free paths to the goal around the inflated tall obstacles."""

    def __init__(
        self, tall: list[Obstacle2D], arena: Arena, goal_w: FloatArray, cfg: ApfConfig
    ) -> None:
        self.tall = list(tall)
        self.arena = arena
        self.goal = np.asarray(goal_w, dtype=float)[:2]
        self.cfg = cfg
        self.nodes = self._make_nodes()
        self.next_hop: list[int] = []
        self.cost_to_goal = self._solve()

    def _clear(self, a: FloatArray, b: FloatArray) -> bool:
        return _segment_clear(a, b, self.tall, self.arena, self.cfg.berth, self.cfg.wall_berth)

    def _make_nodes(self) -> FloatArray:
        r = self.cfg.berth + self.cfg.node_margin
        pts: list[FloatArray] = []
        for ob in self.tall:
            c = ob.center_w
            if ob.shape == "cylinder":
                rr = (ob.size[0] + r) / math.cos(math.pi / 12)
                for i in range(12):
                    a = 2 * math.pi * i / 12
                    pts.append(c + rr * np.array([math.cos(a), math.sin(a)]))
            else:
                hx, hy = ob.size
                cy, sy = math.cos(ob.yaw), math.sin(ob.yaw)
                rot = np.array([[cy, -sy], [sy, cy]])
                for sx_, sy_ in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                    corner = np.array([sx_ * hx, sy_ * hy])
                    for a in np.linspace(0.0, math.pi / 2, 3):
                        base = math.atan2(sy_, sx_) - math.pi / 4 + a
                        off = (r / math.cos(math.pi / 8)) * np.array(
                            [math.cos(base), math.sin(base)]
                        )
                        pts.append(c + rot @ (corner + off))
        keep = [
            p
            for p in pts
            if self.arena.contains(p, self.cfg.wall_berth)
            and all(float(ob.distance(p)[0]) >= self.cfg.berth for ob in self.tall)
        ]
        return np.array(keep).reshape(-1, 2)

    def _solve(self) -> FloatArray:
        nodes = self.nodes
        n = len(nodes)
        goal_idx = n
        allp = np.vstack([nodes, self.goal[None, :]])
        adj: list[list[tuple[int, float]]] = [[] for _ in range(n + 1)]
        for i in range(n + 1):
            for j in range(i + 1, n + 1):
                if self._clear(allp[i], allp[j]):
                    w = norm2(allp[i] - allp[j])
                    adj[i].append((j, w))
                    adj[j].append((i, w))
        dist = np.full(n + 1, math.inf)
        dist[goal_idx] = 0.0
        hop = [-1] * (n + 1)
        heap: list[tuple[float, int]] = [(0.0, goal_idx)]
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            for j, w in adj[i]:
                if d + w < dist[j]:
                    dist[j] = d + w
                    hop[j] = i
                    heapq.heappush(heap, (d + w, j))
        self.next_hop = hop[:n]
        out: FloatArray = dist[:n]
        return out

    def carrot(self, pos_w: FloatArray) -> FloatArray:
        """The point to be attracted to from ``pos_w``: the goal if in sight, else the
        visible graph node with the shortest total path to the goal."""
        carrot: FloatArray = self.route(pos_w)[1]
        return carrot

    def route(self, pos_w: FloatArray) -> FloatArray:
        """The shortest route from ``pos_w`` to the goal: (K, 2), starting at ``pos_w``."""
        p = np.asarray(pos_w, dtype=float)[:2]
        if self._clear(p, self.goal):
            return np.array([p, self.goal])
        best: int | None = None
        best_cost = math.inf
        order = np.argsort(np.linalg.norm(self.nodes - p, axis=1) + self.cost_to_goal)
        for i in order:
            total = norm2(self.nodes[i] - p) + float(self.cost_to_goal[i])
            if not math.isfinite(total) or total >= best_cost:
                break
            if self._clear(p, self.nodes[i]):
                best, best_cost = int(i), total
                break
        if best is None:
            return np.array([p, self.goal])
        pts = [p, self.nodes[best]]
        j = self.next_hop[best]
        while 0 <= j < len(self.nodes):
            pts.append(self.nodes[j])
            j = self.next_hop[j]
        pts.append(self.goal)
        return np.array(pts)


def attraction(pos_w: FloatArray, target_w: FloatArray, k_att: float) -> FloatArray:
    """F_att = k_att * d_g toward the target [m/s] (2,)."""
    out: FloatArray = k_att * (np.asarray(target_w, dtype=float) - pos_w)
    return out


def repulsion(pos_w: FloatArray, obstacle: Obstacle2D, k_rep: float, d_safe: float) -> FloatArray:
    """F_rep = k_rep (1/d_o - 1/d_safe) away from the surface if d_o <= d_safe [m/s] (2,)."""
    d_o, nx, ny = obstacle.distance_normal(float(pos_w[0]), float(pos_w[1]))
    if d_o > d_safe:
        return np.zeros(2)
    d_o = max(d_o, 1e-3)
    mag = k_rep * (1.0 / d_o - 1.0 / d_safe)
    return np.array([mag * nx, mag * ny])


def _constant(values: list[float]) -> FloatArray:
    a = np.array(values)
    a.setflags(write=False)
    return a


# the inward normals of the arena's four walls (x_min, x_max, y_min, y_max), made once
_WALL_NORMALS = tuple(_constant(n) for n in ([1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]))


class ApfPlanner:
    """Integrates the APF velocity field into the drone's planned target."""

    def __init__(
        self,
        cfg: ApfConfig,
        arena: Arena,
        tall: list[Obstacle2D],
        goal_w: FloatArray,
        start_w: FloatArray,
    ) -> None:
        self.cfg = cfg
        self.arena = arena
        self.goal = self._fenced(goal_w)
        self.tall: list[Obstacle2D] = []
        self.guide: VisibilityGuide | None = None
        self.target = np.array([float(start_w[0]), float(start_w[1]), cfg.cruise_alt])
        self.velocity = np.zeros(2)
        self._route: FloatArray | None = None
        self._route_age = 0
        self.set_map(tall)

    def set_map(self, tall: list[Obstacle2D]) -> None:
        """Replace the tall-obstacle map (the guide is rebuilt)."""
        self.tall = list(tall)
        self.guide = (
            VisibilityGuide(self.tall, self.arena, self.goal, self.cfg)
            if self.cfg.escape_minima
            else None
        )
        self._route = None
        self._route_age = 0

    def set_goal(self, goal_w: FloatArray) -> None:
        self.goal = self._fenced(goal_w)
        self.set_map(self.tall)

    def _fenced(self, goal_w: FloatArray) -> FloatArray:
        """The goal, moved inside the geofence (``wall_berth`` from every wall) if it
        lies outside: the drone flies to the nearest point it may reach."""
        g = np.asarray(goal_w, dtype=float)[:2].copy()
        m, a = self.cfg.wall_berth, self.arena
        fenced = np.array(
            [min(max(g[0], a.x_min + m), a.x_max - m), min(max(g[1], a.y_min + m), a.y_max - m)]
        )
        if not np.allclose(fenced, g):
            logger.warning(
                "goal (%.2f, %.2f) lies outside the geofence; flying to (%.2f, %.2f)",
                g[0],
                g[1],
                fenced[0],
                fenced[1],
            )
        return fenced

    def desired_velocity(
        self, pos_w: FloatArray, route: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """The APF field at ``pos_w`` before limits: (velocity (2,), route (K, 2)).

        ``route`` reuses a route computed earlier (the preview does, between refreshes).
        """
        cfg = self.cfg
        p = np.asarray(pos_w, dtype=float)[:2]
        if route is None:
            route = self.guide.route(p) if self.guide is not None else np.array([p, self.goal])
        carrot = route[1]
        v_att = attraction(p, carrot, cfg.k_att)
        v = v_att.copy()
        n_att = norm2(v_att)
        u_att = v_att / n_att if n_att > 1e-9 else np.zeros(2)
        for ob in self.tall:
            v_rep = repulsion(p, ob, cfg.k_rep, cfg.d_safe)
            if cfg.escape_minima:
                opposing = float(np.dot(v_rep, u_att))
                if opposing < 0.0:
                    v_rep = v_rep - opposing * u_att
            v = v + v_rep
        return v, route

    def _barriers(
        self, p: FloatArray, v: FloatArray, robot_w: FloatArray | None
    ) -> tuple[FloatArray, bool]:
        """Bend ``v`` until it meets every barrier: the leash first, then the berths
        and the walls, projected in turn a few times over so that a later correction
        cannot undo an earlier one (cyclic projection onto the half-planes)."""
        cfg = self.cfg
        leashed = False
        if robot_w is not None:
            off = p - np.asarray(robot_w, dtype=float)[:2]
            dist = norm2(off)
            if dist > 1e-6:
                u = off / dist
                hi = cfg.leash_rate * (cfg.leash - dist)
                vu = float(np.dot(u, v))
                if vu > hi:
                    v = v - (vu - hi) * u
                    leashed = True
        planes: list[tuple[FloatArray, float]] = []
        for ob in self.tall:
            d_o, nx, ny = ob.distance_normal(float(p[0]), float(p[1]))
            h = d_o - cfg.berth
            if h < cfg.d_safe:
                planes.append((np.array([nx, ny]), -cfg.barrier_rate * h))
        n_x_min, n_x_max, n_y_min, n_y_max = _WALL_NORMALS
        for n, dist in (
            (n_x_min, p[0] - self.arena.x_min),
            (n_x_max, self.arena.x_max - p[0]),
            (n_y_min, p[1] - self.arena.y_min),
            (n_y_max, self.arena.y_max - p[1]),
        ):
            if dist - cfg.wall_berth < cfg.d_safe:
                planes.append((n, -cfg.barrier_rate * (dist - cfg.wall_berth)))
        for _ in range(cfg.barrier_passes if len(planes) > 1 else 1):
            moved = False
            for n, lo in planes:
                vn = float(np.dot(n, v))
                if vn < lo - 1e-12:
                    v = v + (lo - vn) * n
                    moved = True
            if not moved:
                break
        return v, leashed

    def preview(self, horizon_s: float = 8.0, dt: float = 0.1, refresh: int = 5) -> FloatArray:
        """The path (K, 2) the planner will fly from its current state, leash aside.

        A kinematic rollout of this same planner (the tall map is static between map
        updates, so the drone flies this path unless the leash holds it back); the
        route to the goal is refreshed every ``refresh`` steps to keep it cheap.
        """
        twin = ApfPlanner.__new__(ApfPlanner)
        twin.cfg, twin.arena, twin.goal = self.cfg, self.arena, self.goal
        twin.tall, twin.guide = self.tall, self.guide
        twin.target, twin.velocity = self.target.copy(), self.velocity.copy()
        twin._route, twin._route_age = None, 0
        pts = [twin.target[:2].copy()]
        route: FloatArray | None = None
        for i in range(int(horizon_s / dt)):
            if i % refresh == 0:
                route = None
            step = twin.step(dt, None, route)
            route = None if step.at_goal else step.path_w
            pts.append(step.target_w[:2].copy())
            if step.at_goal:
                break
        return np.array(pts)

    def step(
        self, dt: float, robot_w: FloatArray | None = None, route: FloatArray | None = None
    ) -> PlanStep:
        """Advance the planned target by one control period ``dt`` [s]."""
        cfg = self.cfg
        p = self.target[:2].copy()
        d_goal = norm2(self.goal - p)
        if d_goal <= cfg.hold_radius:
            self.velocity = np.zeros(2)
            self.target[:2] = self.goal
            self.target[2] = min(cfg.cruise_alt, cfg.ceiling)
            return PlanStep(
                self.target.copy(),
                np.zeros(3),
                self.goal.copy(),
                True,
                False,
                np.array([self.goal, self.goal]),
            )
        if route is None:
            if self._route is not None and self._route_age < cfg.route_every - 1:
                self._route_age += 1
                route = self._route
            else:
                self._route_age = 0
        v, route = self.desired_velocity(p, route)
        self._route = route
        speed = norm2(v)
        if speed > cfg.v_max:
            v = v * (cfg.v_max / speed)
        dv = v - self.velocity
        dv_norm = norm2(dv)
        if dv_norm > cfg.a_max * dt:
            v = self.velocity + dv * (cfg.a_max * dt / dv_norm)
        v, leashed = self._barriers(p, v, robot_w)
        speed = norm2(v)
        if speed > cfg.v_max:
            v = v * (cfg.v_max / speed)
        self.velocity = v
        self.target[:2] = p + v * dt
        self.target[2] = min(cfg.cruise_alt, cfg.ceiling)
        vel3 = np.array([v[0], v[1], 0.0])
        return PlanStep(self.target.copy(), vel3, route[1].copy(), False, leashed, route)
