"""Can the ground robot get through a layout at all? A space-time search on a grid
(docs/DESIGN.md, "Scenarios").

``solve(scenario, footprint)`` answers for one layout, independently of the robot's
controller: it asks whether *some* motion at the robot's speed reaches the goal without
touching anything, with the moving obstacles where their scripts put them at every moment.
The static corridor check (``spec.passable``) blocks a mover's whole track for good; this
one lets the robot wait for a gap to open and refuses a gap that a mover closes before the
robot gets there.

What it models. The robot is a disc of radius ``half_width + clearance``: the footprint's
width with the clearance on each side, turning in place allowed (a skid-steer robot turns
about its centre, so its width is what must fit through a gap). The floor is cut into cells
of ``resolution``; one time step is ``dt = resolution / speed``, and in each step the robot
stays in its cell or moves to one of its 8 neighbours. Diagonal moves are allowed, and the
check is lenient there: on a diagonal the robot covers ground 1.41 times faster than
``speed``, so an arrival time can be up to 29 % early, and a race against a mover can be won
on a diagonal that the robot would lose. A cell is free at a step when its centre keeps the
disc's radius from the walls and from every static obstacle, and the disc's radius plus a
sampling margin (at most ``resolution / 10``) from every mover over the whole step: each
mover's position is sampled along the step every ``resolution / 5`` of arc length or less,
and since no position between two samples is more than half that spacing from one of them,
the margin of half the spacing makes the sampled check conservative. A move is allowed when
both its cells are free over the step it takes, so a mover can neither pass through the
robot within one step nor run into a cell the robot is just leaving. The reachable set is a
boolean grid grown step by step (``reachable = dilate(reachable, 3x3) & free(step)``); the
goal is reached when a reachable cell's centre lies within 0.3 m of the goal, and the search
ends at the horizon (the scenario's ``time_limit_s`` unless given).

The start. At t = 0 the robot stands where the scenario puts it. The start must be free
then: the disc fits at the exact start pose, or, failing that, the bare footprint's
half-width does (walls, static obstacles and the movers at t = 0); in either case the start
cell counts as statically free, so the robot may wait in it. In the first step the robot may
leave the start cell whatever the movers do there; after that the start cell is checked
against the movers like any other cell.

What it does not model. The robot's dynamics (acceleration, turning rate, the controller's
choices) and its length when turning: a robot that cannot turn in place, or a layout that
needs the half-diagonal of room, is not caught here. Only cell centres are checked; between
two neighbouring centres the clearance can dip by up to ``R - sqrt(R**2 - resolution**2 / 2)``
(6 mm for R = 0.395 m at 0.1 m cells). Movers follow their scripts only: one that yields
(``yields=True``) pauses in the world while an agent is within 0.3 m, and the check treats
it as if it did not; a mover's obstacle is where its path puts it, whatever its ``center``
says. A mover is a translating copy of its obstacle (its yaw never changes).

Run time, measured on a 2-core VM at 0.1 m cells (0.2 s steps): a 10 m x 7 m hall with a
90 s horizon and three shuttling movers, searched to the full horizon (450 steps), about
0.1 s; a generated family IV layout (``generate("case4", 3)``, arrival at 11.4 s), 7 to
15 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.geometry import FloatArray, Footprint, Obstacle2D
from sim.scenarios.spec import MoverSpec, Scenario

BoolArray = NDArray[np.bool_]

# the goal is reached when the robot's cell centre is this close to it [m]
GOAL_TOLERANCE_M = 0.3
# a mover's position is sampled at most this share of a cell apart along its path [-]
MOVER_SAMPLES_PER_CELL = 5


@dataclass(frozen=True)
class Solvability:
    """The answer of ``solve``: whether the goal can be reached, why (or why not), the
    earliest arrival time [s] and one way through as rows (x, y, t) [m, m, s] of cell
    centres, one row per time step, starting with the start cell at t = 0."""

    ok: bool
    reason: str
    time_s: float | None = None
    path: FloatArray | None = None


def _arc_position(path: FloatArray, s: FloatArray) -> FloatArray:
    """Points (N, 2) at arc lengths ``s`` (N,) along a polyline (K, 2), clipped to its ends."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    keep = seg > 0.0
    if not np.any(keep):
        return np.repeat(path[:1], len(s), axis=0)
    pts = np.vstack([path[:1], path[1:][keep]])
    cum = np.concatenate([[0.0], np.cumsum(seg[keep])])
    out: FloatArray = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], 1)
    return out


def mover_xy(mover: MoverSpec, t: float | FloatArray) -> FloatArray:
    """The scripted position (x, y) [m] of a mover's centre at time ``t`` [s]: (2,) for a
    number, (N, 2) for an array of times.

    It waits ``start_s`` at its first waypoint, then travels its path at ``speed``:
    ``shuttle`` reflects at both ends for ever (the arc length advances by speed * dt and
    reflects at 0 and at the path's length, as in the world), ``once`` stops at the last
    waypoint and stands there. A yielding mover's pauses are not part of the script.
    """
    path = np.asarray(mover.path, dtype=float)
    times = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
    length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
    travelled = mover.speed * np.maximum(times - mover.start_s, 0.0)
    if length <= 0.0:
        s = np.zeros_like(travelled)
    elif mover.mode == "once":
        s = np.minimum(travelled, length)
    else:
        w = np.mod(travelled, 2.0 * length)
        s = np.where(w <= length, w, 2.0 * length - w)
    xy = _arc_position(path, s)
    if np.ndim(t) == 0:
        first: FloatArray = xy[0]
        return first
    return xy


def _still_from(mover: MoverSpec) -> float:
    """The time [s] from which the mover stands still for good (inf for one that shuttles)."""
    length = float(np.sum(np.hypot(*np.diff(np.asarray(mover.path, dtype=float), axis=0).T)))
    if length <= 0.0:
        return 0.0
    if mover.mode == "once":
        return mover.start_s + length / mover.speed
    return math.inf


def _dilate(grid: BoolArray) -> BoolArray:
    """3 x 3 dilation of a boolean grid: stay, or step to any of the 8 neighbours."""
    out = grid.copy()
    out[1:, :] |= grid[:-1, :]
    out[:-1, :] |= grid[1:, :]
    rows = out.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


class _MoverMask:
    """Cells that one mover's obstacle comes too close to during a step, computed only in a
    bounding box around the step's sampled positions."""

    def __init__(
        self, ob: Obstacle2D, xs: FloatArray, ys: FloatArray, resolution: float, reach: float
    ) -> None:
        self.xs, self.ys, self.res = xs, ys, resolution
        self.cylinder = ob.shape == "cylinder"
        self.half = (float(ob.size[0]), float(ob.size[1]))
        self.cos, self.sin = math.cos(ob.yaw), math.sin(ob.yaw)
        # a cell is blocked when its centre is closer than ``reach`` to the footprint
        self.reach = reach
        self.extent = ob.radius + reach
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        if self.cylinder:
            self.lx, self.ly = gx, gy
        else:  # cell centres in the obstacle's own axes
            self.lx = gx * self.cos + gy * self.sin
            self.ly = -gx * self.sin + gy * self.cos

    def block(self, free: BoolArray, centres: FloatArray) -> None:
        """Clear, in ``free``, the cells too close to the obstacle at any of ``centres``."""
        x0, y0 = self.xs[0], self.ys[0]
        lo = np.min(centres, axis=0) - self.extent
        hi = np.max(centres, axis=0) + self.extent
        i0 = max(int(math.floor((lo[0] - x0) / self.res)), 0)
        i1 = min(int(math.ceil((hi[0] - x0) / self.res)) + 1, len(self.xs))
        j0 = max(int(math.floor((lo[1] - y0) / self.res)), 0)
        j1 = min(int(math.ceil((hi[1] - y0) / self.res)) + 1, len(self.ys))
        if i0 >= i1 or j0 >= j1:
            return
        lx, ly = self.lx[i0:i1, j0:j1], self.ly[i0:i1, j0:j1]
        cx, cy = centres[:, 0], centres[:, 1]
        if self.cylinder:
            d2 = (lx[None] - cx[:, None, None]) ** 2 + (ly[None] - cy[:, None, None]) ** 2
            blocked = np.min(d2, axis=0) < (self.half[0] + self.reach) ** 2
        else:
            ccx = cx * self.cos + cy * self.sin
            ccy = -cx * self.sin + cy * self.cos
            qx = np.maximum(np.abs(lx[None] - ccx[:, None, None]) - self.half[0], 0.0)
            qy = np.maximum(np.abs(ly[None] - ccy[:, None, None]) - self.half[1], 0.0)
            blocked = np.min(qx * qx + qy * qy, axis=0) < self.reach**2
        free[i0:i1, j0:j1] &= ~blocked


def _backtrack(
    history: list[NDArray[np.uint8]], shape: tuple[int, int], end: tuple[int, int]
) -> list[tuple[int, int]]:
    """Cells from the start to ``end``, one per step, from the stored grids each step grew
    from (packed bits; step k's grid holds the cells the robot may leave at step k)."""
    cells = [end]
    i, j = end
    n = shape[0] * shape[1]
    # stay first, then the axis moves, then the diagonals
    moves = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
    for packed in reversed(history):
        src = np.unpackbits(packed, count=n).reshape(shape).astype(bool)
        for di, dj in moves:
            a, b = i + di, j + dj
            if 0 <= a < shape[0] and 0 <= b < shape[1] and src[a, b]:
                i, j = a, b
                break
        else:  # pragma: no cover - every reachable cell has a predecessor by construction
            raise AssertionError("no predecessor in the stored reachable grids")
        cells.append((i, j))
    cells.reverse()
    return cells


def solve(
    scenario: Scenario,
    footprint: Footprint,
    clearance: float = 0.05,
    resolution: float = 0.1,
    speed: float = 0.5,
    horizon_s: float | None = None,
) -> Solvability:
    """Is there a way from the start to the goal for a disc of radius
    ``footprint.half_width + clearance`` [m] moving at ``speed`` [m/s] on cells of
    ``resolution`` [m], past the static obstacles and the movers' scripted motion, within
    ``horizon_s`` [s] (default: the scenario's time limit)?"""
    if not (resolution > 0 and speed > 0 and clearance >= 0):
        raise ValueError("resolution and speed must be positive, clearance not negative")
    horizon = scenario.time_limit_s if horizon_s is None else float(horizon_s)
    if not horizon > 0:
        raise ValueError("horizon_s must be positive")
    radius = footprint.half_width + clearance
    dt = resolution / speed
    arena = scenario.arena_geom
    nx = max(int(math.floor((arena.x_max - arena.x_min) / resolution + 1e-9)), 1)
    ny = max(int(math.floor((arena.y_max - arena.y_min) / resolution + 1e-9)), 1)
    xs = np.asarray(arena.x_min + (np.arange(nx) + 0.5) * resolution, dtype=np.float64)
    ys = np.asarray(arena.y_min + (np.arange(ny) + 0.5) * resolution, dtype=np.float64)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)

    obstacles = {o.name: o for o in scenario.obstacles2d()}
    for k, mv in enumerate(scenario.movers):
        if mv.obstacle not in obstacles:
            raise ValueError(f"movers[{k}].obstacle: no obstacle named {mv.obstacle!r}")
    moving = scenario.mover_names()
    static = [o for o in obstacles.values() if o.name not in moving]

    # the static free mask, once
    clear = arena.wall_distance(cells)
    for ob in static:
        clear = np.minimum(clear, ob.distance(cells))
    static_free = (clear >= radius).reshape(nx, ny)

    # the start: the disc at the exact pose, else the bare half-width
    start = np.array([[scenario.start.x, scenario.start.y]])
    start_clear = {"the walls": float(arena.wall_distance(start)[0])}
    start_clear |= {repr(ob.name): float(ob.distance(start)[0]) for ob in static}
    for mv in scenario.movers:
        at_t0 = obstacles[mv.obstacle].moved_to(tuple(mover_xy(mv, 0.0)))
        name = f"mover {mv.obstacle!r} at t = 0"
        start_clear[name] = min(start_clear.get(name, math.inf), float(at_t0.distance(start)[0]))
    worst = min(start_clear, key=lambda k: start_clear[k])
    if start_clear[worst] < footprint.half_width:
        return Solvability(
            False,
            f"the robot does not fit at its start: {start_clear[worst]:.2f} m from {worst}, "
            f"less than its half-width {footprint.half_width:.3f} m",
        )
    si = int(np.clip(math.floor((scenario.start.x - arena.x_min) / resolution), 0, nx - 1))
    sj = int(np.clip(math.floor((scenario.start.y - arena.y_min) / resolution), 0, ny - 1))
    static_free[si, sj] = True

    goal_d = np.hypot(gx - scenario.goal.x, gy - scenario.goal.y)
    goal = (goal_d <= GOAL_TOLERANCE_M) & static_free
    if not goal.any():
        return Solvability(
            False,
            f"no cell within {GOAL_TOLERANCE_M} m of the goal leaves room for a disc of "
            f"radius {radius:.3f} m",
        )

    # the static corridor, movers left out: without it no timing can help
    reach = np.zeros((nx, ny), dtype=bool)
    reach[si, sj] = True
    while not (reach & goal).any():
        grown = _dilate(reach) & static_free
        if np.array_equal(grown, reach):
            return Solvability(
                False,
                f"no corridor past the walls and static obstacles for a disc of radius "
                f"{radius:.3f} m ({footprint.width:.2f} m wide plus {clearance:.2f} m a side)",
            )
        reach = grown

    # the space-time search
    n_steps = int(math.floor(horizon / dt + 1e-9))
    masks: list[tuple[_MoverMask, FloatArray]] = []
    spacing = resolution / MOVER_SAMPLES_PER_CELL
    for mv in scenario.movers:
        samples = max(int(math.ceil(mv.speed * dt / spacing - 1e-9)), 1) + 1
        times = (np.arange(n_steps)[:, None] + np.linspace(0.0, 1.0, samples)[None, :]) * dt
        positions = mover_xy(mv, times.ravel()).reshape(n_steps, samples, 2)
        # no position between two samples is more than half their spacing from one
        margin = 0.5 * mv.speed * dt / (samples - 1)
        mask = _MoverMask(obstacles[mv.obstacle], xs, ys, resolution, radius + margin)
        masks.append((mask, positions))
    still_from = max((_still_from(mv) for mv in scenario.movers), default=0.0)

    reach = np.zeros((nx, ny), dtype=bool)
    reach[si, sj] = True
    history: list[NDArray[np.uint8]] = []
    end: tuple[int, int] | None = None
    if goal[si, sj]:
        end = (si, sj)
    for k in range(n_steps):
        if end is not None:
            break
        free = static_free.copy()
        for mask, positions in masks:
            mask.block(free, positions[k])
        # at t = 0 the robot is at its start by definition; later it holds only free cells
        src = reach if k == 0 else reach & free
        grown = _dilate(src) & free
        history.append(np.packbits(src))
        if not grown.any():
            return Solvability(
                False,
                f"the movers sweep every place the robot can reach at t = {(k + 1) * dt:.1f} s",
            )
        if (grown & goal).any():
            hits = np.argwhere(grown & goal)
            best = hits[np.argmin(goal_d[hits[:, 0], hits[:, 1]])]
            end = (int(best[0]), int(best[1]))
        elif k * dt >= still_from and np.array_equal(grown, reach):
            return Solvability(
                False,
                f"the movers close every way to the goal once they stand still "
                f"(from t = {still_from:.1f} s)",
            )
        reach = grown
    if end is None:
        return Solvability(False, f"the goal is not reached within the horizon of {horizon:.1f} s")
    route = _backtrack(history, (nx, ny), end)
    path = np.array([[xs[i], ys[j], k * dt] for k, (i, j) in enumerate(route)], dtype=float)
    arrival = (len(route) - 1) * dt
    return Solvability(True, f"reaches the goal at t = {arrival:.1f} s", arrival, path)
