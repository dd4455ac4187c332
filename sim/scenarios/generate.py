"""Seeded random layouts of each scenario family (docs/DESIGN.md, "Scenarios").

``generate("case3", seed=7)`` draws a layout of family III. The same name and seed
give the same layout on any machine (numpy's PCG64 stream from a SeedSequence of the
family and the seed, and only IEEE-754 arithmetic after it).

A layout is built in three steps: the course and the tall obstacles for the family;
the drone's oracle path over them, rolled out with the real APF planner (pure
kinematics, no physics); then the short obstacles along that path. Each short
obstacle sits at a lateral offset ``e_o`` from the drone path with::

    e_o >= r_o + half_width + 0.1 m - k_cruise * f_coeff * r_imp

so the obstacle link alone clears it at the robot's cruise speed (``k_cruise`` = 0.8 is
the cruise speed's share of ``v_nominal`` with a margin, since k_impF = f_coeff * |v| /
v_nominal: the drone cruises at 0.45 m/s, the robot's v_nominal is 0.5 m/s), plus a
sampled extra of 0.08 to 0.2 m. The first short obstacle sits at least 3.4 m along the
route, so the robot is at cruise speed when its link forms. Links of obstacles on
opposite sides are kept from overlapping (they would cancel), the deflected path keeps
the robot's half-diagonal plus 0.05 m from tall obstacles and walls, and the whole
scenario must pass ``sim.scenarios.spec.validate`` (a corridor for the footprint, movers
included). A draw that fails a check is thrown away and the next one is drawn from the
same stream.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from agents.drone.agent import berth_for
from agents.drone.apf import ApfConfig, ApfPlanner
from agents.robot.obstacle_links import influence_radius, project_on_polyline
from shared.geometry import Arena, FloatArray, Footprint, Obstacle2D
from shared.params import TABLE_I
from sim.scenarios.spec import FAMILY_OF, SCENARIO_NAMES, Scenario, ScenarioError, validate

logger = logging.getLogger(__name__)

MAX_ATTEMPTS = 400


@dataclass(frozen=True)
class FamilySpec:
    tall: tuple[int, int]
    short: tuple[int, int]
    moving: int
    # course length range [m]
    course: tuple[float, float]
    narrow: bool = False


# Course lengths leave the robot room to reach cruise speed before its first link forms
# (about 3.4 m of route: the look-ahead r_imp + v t_s is over 2 m) and to come back
# onto the route before the goal.
FAMILIES: dict[str, FamilySpec] = {
    "I": FamilySpec((1, 1), (1, 1), 0, (5.0, 6.0)),
    "II": FamilySpec((2, 2), (1, 1), 0, (5.0, 6.0)),
    "III": FamilySpec((1, 1), (2, 2), 0, (6.2, 7.0)),
    "IV": FamilySpec((1, 1), (2, 2), 1, (6.2, 7.0)),
    "V": FamilySpec((3, 4), (0, 1), 0, (5.0, 6.0), narrow=True),
    "VI": FamilySpec((0, 1), (3, 3), 0, (7.3, 7.5)),
}
# Generated layouts use a 10 m x 7 m hall: inside the camera's 10.8 m x 8.1 m view.
GENERATED_ARENA = Arena(-5.0, 5.0, -3.5, 3.5)
# the first short obstacle is at least this far along the route [m]
FIRST_SHORT_S = 3.4
# the cruise speed's share of v_nominal assumed for k_impF, with a margin [-]
K_CRUISE = 0.8
# tall obstacles (racks, pillars) stand at least this far apart, footprint to footprint [m]:
# two racks cannot interpenetrate, and two that touch look like one from the ceiling camera
TALL_GAP_M = 0.3


def _boundary(ob: Obstacle2D, n: int = 24) -> FloatArray:
    """Points (n, 2) [m; world] on the footprint's boundary."""
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    if ob.shape == "cylinder":
        return ob.center_w + ob.size[0] * np.column_stack([np.cos(a), np.sin(a)])
    hx, hy = ob.size
    # the rectangle's boundary by its support in each direction, then rotated
    d = np.column_stack([np.cos(a), np.sin(a)])
    scale = 1.0 / np.maximum(np.abs(d[:, 0]) / hx, np.abs(d[:, 1]) / hy)
    local = d * scale[:, None]
    c, s = math.cos(ob.yaw), math.sin(ob.yaw)
    rot = np.array([[c, -s], [s, c]])
    pts: FloatArray = ob.center_w + local @ rot.T
    return pts


def footprint_gap(a: Obstacle2D, b: Obstacle2D) -> float:
    """The smallest distance [m] between two footprints (negative when they overlap)."""
    return float(min(np.min(a.distance(_boundary(b))), np.min(b.distance(_boundary(a)))))


def oracle_drone_path(
    arena: Arena,
    tall: list[Obstacle2D],
    start: FloatArray,
    goal: FloatArray,
    footprint: Footprint,
    dt: float = 1.0 / 48.0,
    limit_s: float = 60.0,
) -> FloatArray | None:
    """The drone's planned path (N, 2) with the default planner, or None if it stalls."""
    berth = berth_for(footprint)
    cfg = ApfConfig(berth=berth, wall_berth=berth, d_safe=max(ApfConfig().d_safe, berth + 0.3))
    planner = ApfPlanner(cfg, arena, tall, goal, start)
    pts = [planner.target[:2].copy()]
    for _ in range(int(limit_s / dt)):
        step = planner.step(dt)
        pts.append(step.target_w[:2].copy())
        if step.at_goal:
            return np.array(pts)
    return None


def _rand_tall(rng: np.random.Generator, name: str, center: FloatArray) -> Obstacle2D:
    height = float(rng.uniform(1.6, 2.5))
    if rng.random() < 0.35:
        return Obstacle2D(
            name,
            "tall",
            "cylinder",
            (float(center[0]), float(center[1])),
            (r := float(rng.uniform(0.15, 0.3)), r),
            height,
        )
    size = (float(rng.uniform(0.2, 0.55)), float(rng.uniform(0.15, 0.3)))
    yaw = float(rng.choice([0.0, math.pi / 2])) + float(rng.normal(0.0, 0.1))
    return Obstacle2D(name, "tall", "box", (float(center[0]), float(center[1])), size, height, yaw)


def _rand_short(rng: np.random.Generator, name: str) -> Obstacle2D:
    height = float(rng.uniform(0.2, 0.5))
    if rng.random() < 0.3:
        r = float(rng.uniform(0.1, 0.22))
        return Obstacle2D(name, "short", "cylinder", (0.0, 0.0), (r, r), height)
    size = (float(rng.uniform(0.08, 0.22)), float(rng.uniform(0.08, 0.22)))
    return Obstacle2D(
        name, "short", "box", (0.0, 0.0), size, height, float(rng.uniform(-math.pi, math.pi))
    )


def _place_tall(
    rng: np.random.Generator, spec: FamilySpec, start: FloatArray, goal: FloatArray
) -> list[Obstacle2D]:
    n = int(rng.integers(spec.tall[0], spec.tall[1] + 1))
    axis = (goal - start) / np.linalg.norm(goal - start)
    left = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(goal - start))
    out: list[Obstacle2D] = []
    if spec.narrow:
        # a passage: two obstacles facing each other across the course, 1.6 to 2.0 m apart
        u = float(rng.uniform(0.35, 0.6)) * length
        gap = float(rng.uniform(1.6, 2.0))
        off = float(rng.uniform(-0.3, 0.3))
        for k, sgn in enumerate((1.0, -1.0)):
            size = (float(rng.uniform(0.25, 0.5)), float(rng.uniform(0.15, 0.3)))
            c = start + axis * u + left * (off + sgn * (gap / 2 + size[1]))
            yaw = math.atan2(axis[1], axis[0])
            out.append(
                Obstacle2D(
                    f"shelf_{k}",
                    "tall",
                    "box",
                    (float(c[0]), float(c[1])),
                    size,
                    float(rng.uniform(1.6, 2.5)),
                    yaw,
                )
            )
        n_more = n - 2
    else:
        n_more = n
    for k in range(n_more):
        u = float(rng.uniform(0.22, 0.75)) * length
        lat = float(rng.uniform(-0.9, 0.9))
        out.append(_rand_tall(rng, f"tall_{k}", start + axis * u + left * lat))
    return out


def _side_clear(
    path: FloatArray,
    i0: int,
    i1: int,
    shift: FloatArray,
    tall: list[Obstacle2D],
    arena: Arena,
    need: float,
) -> bool:
    seg = path[max(i0, 0) : min(i1, len(path))] + shift
    if len(seg) == 0:
        return True
    if float(np.min(arena.wall_distance(seg))) < need:
        return False
    return all(float(np.min(ob.distance(seg))) >= need for ob in tall)


def _draw(
    name: str, family: str, rng: np.random.Generator, footprint: Footprint, seed: int
) -> Scenario | None:
    spec = FAMILIES[family]
    arena = GENERATED_ARENA
    length = float(rng.uniform(*spec.course))
    heading = float(rng.uniform(-0.35, 0.35)) * (0.25 if length > 7.0 else 1.0)
    axis = np.array([math.cos(heading), math.sin(heading)])
    mid = np.array([float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.6, 0.6))])
    start, goal = mid - axis * length / 2, mid + axis * length / 2
    if not (arena.contains(start, 0.75) and arena.contains(goal, 0.75)):
        return None
    tall = _place_tall(rng, spec, start, goal)
    for i, a in enumerate(tall):
        if any(footprint_gap(a, b) < TALL_GAP_M for b in tall[i + 1 :]):
            return None
    for ob in tall:
        if float(ob.distance(start)[0]) < 1.0 or float(ob.distance(goal)[0]) < 1.0:
            return None
        if not arena.contains(ob.center_w, ob.radius + 0.2):
            return None
    path = oracle_drone_path(arena, tall, start, goal, footprint)
    if path is None:
        return None
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s_cum[-1])
    params = TABLE_I[family]
    k_cruise = K_CRUISE
    n_short = int(rng.integers(spec.short[0], spec.short[1] + 1))
    shorts: list[Obstacle2D] = []
    placed: list[tuple[float, float]] = []  # (arc length, side)
    movers: list[dict[str, object]] = []
    half_diag = footprint.half_diagonal
    s_lo = FIRST_SHORT_S
    # A row of three or more goes on one side, 1.1 to 1.4 m apart, so their links
    # (which overlap at that spacing) add up instead of cancelling; the row is on the
    # side of the nearer wall, so the robot swerves toward the open hall.
    row_side = 1.0 if float(np.mean(path[:, 1])) > 0.0 else -1.0
    for k in range(n_short):
        ob0 = _rand_short(rng, f"box_{k}")
        for _try in range(30):
            if n_short >= 3:
                s = (
                    s_lo + float(rng.uniform(0.0, 0.3))
                    if not placed
                    else placed[-1][0] + float(rng.uniform(1.1, 1.4))
                )
                side = row_side if abs(math.cos(heading)) > 0.7 else float(rng.choice([-1.0, 1.0]))
                if s > total - 1.3:
                    break
            else:
                s = float(rng.uniform(s_lo, total - 1.3))
                side = float(rng.choice([-1.0, 1.0]))
            ok = True
            for s2, side2 in placed:
                gap = abs(s - s2)
                if gap < (1.1 if side == side2 else 3.4):
                    ok = False
            if not ok:
                continue
            i = int(np.searchsorted(s_cum, s))
            i = min(max(i, 1), len(path) - 1)
            tangent = path[i] - path[i - 1]
            tangent = tangent / max(float(np.linalg.norm(tangent)), 1e-9)
            left = np.array([-tangent[1], tangent[0]])
            r_o = ob0.radius
            r_imp = influence_radius(r_o, footprint, 0.3)
            e_min = r_o + footprint.half_width + 0.1 - k_cruise * params.f_coeff * r_imp
            e_o = max(0.08, e_min + float(rng.uniform(0.08, 0.2)))
            if e_o >= r_imp - 0.02:
                e_o = float(rng.uniform(r_imp - 0.1, r_imp - 0.02))
                if e_o < e_min + 0.05:
                    continue
            center = path[i] + side * e_o * left
            deflect = -side * params.f_coeff * r_imp * left
            # same-side neighbours whose links overlap this one add their deflections
            stacked = 1 + sum(1 for s2, side2 in placed if side2 == side and abs(s - s2) < 3.4)
            i0 = int(np.searchsorted(s_cum, s - 3.5))
            i1 = int(np.searchsorted(s_cum, s + 2.0))
            if not _side_clear(path, i0, i1, deflect * stacked, tall, arena, half_diag + 0.05):
                continue
            ob = ob0.moved_to((float(center[0]), float(center[1])))
            if any(float(t.distance(ob.center_w)[0]) < r_o + 0.9 for t in tall):
                continue
            if float(arena.wall_distance(ob.center_w[None, :])[0]) < r_o + 1.2:
                continue
            if (
                float(np.linalg.norm(ob.center_w - goal)) < 1.2
                or float(np.linalg.norm(ob.center_w - start)) < 1.5
            ):
                continue
            if len(movers) < spec.moving:
                travel = float(rng.uniform(0.4, 1.0))
                a = center - tangent * travel / 2
                b = center + tangent * travel / 2
                sa, _, _ = project_on_polyline(a, path)
                sb, _, _ = project_on_polyline(b, path)
                if min(sa, sb) < s_lo - 0.4 or max(sa, sb) > total - 1.0:
                    continue
                if any(float(t.distance(p_)[0]) < r_o + 0.9 for t in tall for p_ in (a, b)):
                    continue
                movers.append(
                    {
                        "obstacle": ob.name,
                        "path": [[float(a[0]), float(a[1])], [float(b[0]), float(b[1])]],
                        "speed": round(float(rng.uniform(0.1, 0.5)), 3),
                    }
                )
            shorts.append(ob)
            placed.append((s, side))
            break
    if len(shorts) < spec.short[0] or len(movers) < spec.moving:
        return None
    obstacles = [
        {
            "name": o.name,
            "kind": o.kind,
            "shape": o.shape,
            "center": list(o.center),
            "size": list(o.size),
            "height": round(o.height, 3),
            "yaw": o.yaw,
        }
        for o in [*tall, *shorts]
    ]
    data = {
        "name": name,
        "family": family,
        "seed": seed,
        "description": f"random layout of family {family} (seed {seed})",
        "arena": {
            "x_min": arena.x_min,
            "x_max": arena.x_max,
            "y_min": arena.y_min,
            "y_max": arena.y_max,
        },
        "start": {"x": float(start[0]), "y": float(start[1]), "yaw": heading},
        "goal": {"x": float(goal[0]), "y": float(goal[1])},
        "time_limit_s": 90.0,
        "obstacles": obstacles,
        "movers": movers,
    }
    try:
        return validate(Scenario.model_validate(data), footprint)
    except ScenarioError:
        return None


def generate(name: str, seed: int, footprint: Footprint | None = None) -> Scenario:
    """A random layout of the family that ``name`` stands for, fixed by ``seed``."""
    if name not in SCENARIO_NAMES:
        raise ScenarioError(f"scenario: unknown name {name!r}")
    if seed < 0:
        raise ScenarioError(f"--seed: must be a non-negative integer, got {seed}")
    family = FAMILY_OF[name]
    fp = footprint or Footprint()
    rng = np.random.default_rng(np.random.SeedSequence([SCENARIO_NAMES.index(name), seed]))
    for _ in range(MAX_ATTEMPTS):
        sc = _draw(name, family, rng, fp, seed)
        if sc is not None:
            return sc
    raise ScenarioError(f"--seed: no valid {name} layout found for seed {seed}")
