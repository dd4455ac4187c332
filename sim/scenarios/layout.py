"""The building blocks of seeded layouts, and the draw of the paper's six families
(docs/DESIGN.md, "Scenarios"); ``sim.scenarios.generate`` picks a family's draw by name and
``sim.scenarios.stress`` builds the stress families from the same blocks.

Layouts never depend on a parameter row of Table I. A layout is drawn in three steps:

1. the course (a straight line from start to goal, 5 to 7.5 m) and the tall obstacles
   beside or across it, from the family's distributions;
2. the drone's likely route over them, rolled out with the drone's own planner (APF, pure
   kinematics, no physics): the robot follows the drone, so that is where short obstacles
   matter;
3. the short obstacles, each at an arc length along that route and a lateral offset from it
   drawn from the family's distributions (by default the offset of the obstacle's centre is
   uniform on [0, 0.9] m, either side with equal chance: some sit on the route, some
   beside it).

Plain geometric rules keep a draw sensible: obstacles stay clear of the start, the goal,
the walls and each other, and the first short obstacle is at least ``START_ZONE_M`` along
the route. Then an independent check that is not the method, a space-time search for the
robot's footprint with at least 0.05 m of clearance at every moment, movers included
(``sim.scenarios.solvable``), must find a way from start to goal; a draw that fails any rule
or the check is thrown away and the next is drawn from the same stream. Whether a row of
Table I suits a layout is what the evaluation measures.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.drone.agent import berth_for
from agents.drone.apf import ApfConfig, ApfPlanner
from agents.robot.obstacle_links import project_on_polyline
from shared.geometry import Arena, FloatArray, Footprint, Obstacle2D
from sim.scenarios.solvable import solve
from sim.scenarios.spec import (
    FAMILY_OF,
    SCENARIO_NAMES,
    STRESS_NAMES,
    Scenario,
    ScenarioError,
    validate_static,
)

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


FAMILIES: dict[str, FamilySpec] = {
    "I": FamilySpec((1, 1), (1, 1), 0, (5.0, 6.0)),
    "II": FamilySpec((2, 2), (1, 1), 0, (5.0, 6.0)),
    "III": FamilySpec((1, 1), (2, 2), 0, (6.0, 7.0)),
    "IV": FamilySpec((1, 1), (2, 2), 1, (6.0, 7.0)),
    "V": FamilySpec((3, 4), (0, 1), 0, (5.0, 6.0), narrow=True),
    "VI": FamilySpec((0, 1), (3, 3), 0, (7.0, 7.5)),
}
# Generated layouts use a 10 m x 7 m hall: inside the camera's 10.8 m x 8.1 m view.
GENERATED_ARENA = Arena(-5.0, 5.0, -3.5, 3.5)
# no short obstacle in the first this much of the route [m]: a clear start zone
START_ZONE_M = 3.0
# nor in the last this much [m]
GOAL_ZONE_M = 1.3
# the lateral offset of a short obstacle's centre from the drone's route [m]
SHORT_OFFSET_M = (0.0, 0.9)
# short obstacles along the route stay this far apart (arc length) [m]
SHORT_SPACING_M = 1.0
# tall obstacles (racks, pillars) stand at least this far apart, footprint to footprint [m]:
# two racks cannot interpenetrate, and two that touch look like one from the ceiling camera
TALL_GAP_M = 0.3
# the smallest gap between a short obstacle's footprint and a tall one's, or another short's
SHORT_GAP_M = 0.3
# a generated layout's time limit [s]: over three times the longest course at the drone's cruise
TIME_LIMIT_S = 60.0
# the robot's clearance the solvability check asks for at every moment [m]
SOLVE_CLEARANCE_M = 0.05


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
    v_max: float | None = None,
    a_max: float | None = None,
) -> FloatArray | None:
    """The drone's planned path (N, 2) with the default planner, or None if it stalls."""
    berth = berth_for(footprint)
    base = ApfConfig()
    cfg = ApfConfig(
        berth=berth,
        wall_berth=berth,
        d_safe=max(base.d_safe, berth + 0.3),
        v_max=v_max or base.v_max,
        a_max=a_max or base.a_max,
    )
    planner = ApfPlanner(cfg, arena, tall, goal, start)
    pts = [planner.target[:2].copy()]
    for _ in range(int(limit_s / dt)):
        step = planner.step(dt)
        pts.append(step.target_w[:2].copy())
        if step.at_goal:
            return np.array(pts)
    return None


def rand_tall(rng: np.random.Generator, name: str, center: FloatArray) -> Obstacle2D:
    height = float(rng.uniform(1.6, 2.5))
    if rng.random() < 0.35:
        r = float(rng.uniform(0.15, 0.3))
        return Obstacle2D(
            name, "tall", "cylinder", (float(center[0]), float(center[1])), (r, r), height
        )
    size = (float(rng.uniform(0.2, 0.55)), float(rng.uniform(0.15, 0.3)))
    yaw = float(rng.choice([0.0, math.pi / 2])) + float(rng.normal(0.0, 0.1))
    return Obstacle2D(name, "tall", "box", (float(center[0]), float(center[1])), size, height, yaw)


def rand_short(
    rng: np.random.Generator, name: str, half: tuple[float, float] = (0.08, 0.22)
) -> Obstacle2D:
    height = float(rng.uniform(0.2, 0.5))
    if rng.random() < 0.3:
        r = float(rng.uniform(half[0] + 0.02, half[1]))
        return Obstacle2D(name, "short", "cylinder", (0.0, 0.0), (r, r), height)
    size = (float(rng.uniform(*half)), float(rng.uniform(*half)))
    return Obstacle2D(
        name, "short", "box", (0.0, 0.0), size, height, float(rng.uniform(-math.pi, math.pi))
    )


@dataclass
class Course:
    """A drawn course: start, goal, tall obstacles and the drone's likely route over them."""

    arena: Arena
    start: FloatArray
    goal: FloatArray
    heading: float
    tall: list[Obstacle2D]
    path: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    s_cum: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def total(self) -> float:
        return float(self.s_cum[-1])

    @property
    def axis(self) -> FloatArray:
        return np.array([math.cos(self.heading), math.sin(self.heading)])

    def at(self, s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The route's point, unit tangent and left normal at arc length ``s``."""
        i = min(max(int(np.searchsorted(self.s_cum, s)), 1), len(self.path) - 1)
        tangent = self.path[i] - self.path[i - 1]
        tangent = tangent / max(float(np.linalg.norm(tangent)), 1e-9)
        return self.path[i].copy(), tangent, np.array([-tangent[1], tangent[0]])


def draw_line(
    rng: np.random.Generator, length_range: tuple[float, float], arena: Arena = GENERATED_ARENA
) -> Course | None:
    """Start and goal of a straight course across the hall, without obstacles yet."""
    length = float(rng.uniform(*length_range))
    heading = float(rng.uniform(-0.35, 0.35)) * (0.25 if length > 7.0 else 1.0)
    axis = np.array([math.cos(heading), math.sin(heading)])
    mid = np.array([float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.6, 0.6))])
    start, goal = mid - axis * length / 2, mid + axis * length / 2
    if not (arena.contains(start, 0.75) and arena.contains(goal, 0.75)):
        return None
    return Course(arena, start, goal, heading, [])


def route(
    course: Course, footprint: Footprint, v_max: float | None = None, a_max: float | None = None
) -> bool:
    """Check the tall obstacles and roll out the drone's route; False if the draw fails."""
    tall = course.tall
    for i, a in enumerate(tall):
        if any(footprint_gap(a, b) < TALL_GAP_M for b in tall[i + 1 :]):
            return False
    for ob in tall:
        if float(ob.distance(course.start)[0]) < 1.0 or float(ob.distance(course.goal)[0]) < 1.0:
            return False
        if not course.arena.contains(ob.center_w, ob.radius + 0.2):
            return False
    path = oracle_drone_path(
        course.arena, tall, course.start, course.goal, footprint, v_max=v_max, a_max=a_max
    )
    if path is None:
        return False
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    course.path = path
    course.s_cum = np.concatenate([[0.0], np.cumsum(seg)])
    return True


def fits(
    ob: Obstacle2D,
    course: Course,
    others: list[Obstacle2D],
    gap: float = SHORT_GAP_M,
    wall_m: float = 0.5,
) -> bool:
    """The plain geometric rules for a short obstacle: inside the hall with room to pass,
    clear of the start and goal, of tall obstacles and of the other short ones."""
    c = ob.center_w
    if float(course.arena.wall_distance(c[None, :])[0]) < ob.radius + wall_m:
        return False
    if float(np.linalg.norm(c - course.goal)) < ob.radius + 1.0:
        return False
    if float(np.linalg.norm(c - course.start)) < ob.radius + 1.5:
        return False
    if any(footprint_gap(ob, t) < max(gap, 0.5) for t in course.tall):
        return False
    return all(footprint_gap(ob, o) >= gap for o in others)


def _place_tall(rng: np.random.Generator, spec: FamilySpec, course: Course) -> None:
    n = int(rng.integers(spec.tall[0], spec.tall[1] + 1))
    start, goal = course.start, course.goal
    axis = course.axis
    left = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(goal - start))
    out: list[Obstacle2D] = []
    n_more = n
    if spec.narrow:
        # a passage: two obstacles facing each other across the course, 1.6 to 2.0 m apart
        u = float(rng.uniform(0.35, 0.6)) * length
        gap = float(rng.uniform(1.6, 2.0))
        off = float(rng.uniform(-0.3, 0.3))
        for k, sgn in enumerate((1.0, -1.0)):
            size = (float(rng.uniform(0.25, 0.5)), float(rng.uniform(0.15, 0.3)))
            c = start + axis * u + left * (off + sgn * (gap / 2 + size[1]))
            out.append(
                Obstacle2D(
                    f"shelf_{k}",
                    "tall",
                    "box",
                    (float(c[0]), float(c[1])),
                    size,
                    float(rng.uniform(1.6, 2.5)),
                    course.heading,
                )
            )
        n_more = n - 2
    for k in range(n_more):
        u = float(rng.uniform(0.22, 0.75)) * length
        lat = float(rng.uniform(-0.9, 0.9))
        out.append(rand_tall(rng, f"tall_{k}", start + axis * u + left * lat))
    course.tall = out


def place_on_route(
    rng: np.random.Generator,
    course: Course,
    ob0: Obstacle2D,
    others: list[Obstacle2D],
    placed_s: list[float],
    offset: tuple[float, float] = SHORT_OFFSET_M,
    spacing: float = SHORT_SPACING_M,
    s_range: tuple[float, float] | None = None,
    tries: int = 30,
) -> tuple[Obstacle2D, float] | None:
    """``ob0`` moved to a drawn arc length and lateral offset from the drone's route, within
    the plain rules; with the arc length it got, or None when no draw fits."""
    lo, hi = s_range or (START_ZONE_M, course.total - GOAL_ZONE_M)
    if hi <= lo:
        return None
    for _ in range(tries):
        s = float(rng.uniform(lo, hi))
        side = float(rng.choice([-1.0, 1.0]))
        e = float(rng.uniform(*offset))
        if any(abs(s - s2) < spacing for s2 in placed_s):
            continue
        point, _, left = course.at(s)
        c = point + side * e * left
        ob = ob0.moved_to((float(c[0]), float(c[1])))
        if fits(ob, course, others):
            return ob, s
    return None


def place_shorts(rng: np.random.Generator, course: Course, n: int) -> list[Obstacle2D] | None:
    """``n`` short obstacles (``box_0`` ..) along the route by :func:`place_on_route`, or None
    when one does not fit."""
    shorts: list[Obstacle2D] = []
    placed: list[float] = []
    for k in range(n):
        got = place_on_route(rng, course, rand_short(rng, f"box_{k}"), shorts, placed)
        if got is None:
            return None
        shorts.append(got[0])
        placed.append(got[1])
    return shorts


def along_route_mover(
    rng: np.random.Generator, course: Course, ob: Obstacle2D
) -> dict[str, Any] | None:
    """A mover of the paper's dynamic case: it slides to and fro along the route, slowly,
    and yields to the agents."""
    s, _, _ = project_on_polyline(ob.center_w, course.path)
    _, tangent, _ = course.at(s)
    travel = float(rng.uniform(0.4, 1.0))
    a = ob.center_w - tangent * travel / 2
    b = ob.center_w + tangent * travel / 2
    for p_ in (a, b):
        if any(float(t.distance(p_)[0]) < ob.radius + 0.5 for t in course.tall):
            return None
        if not course.arena.contains(p_, ob.radius + 0.3):
            return None
    return {
        "obstacle": ob.name,
        "path": [[float(a[0]), float(a[1])], [float(b[0]), float(b[1])]],
        "speed": round(float(rng.uniform(0.1, 0.5)), 3),
    }


def obstacle_dict(o: Obstacle2D) -> dict[str, Any]:
    return {
        "name": o.name,
        "kind": o.kind,
        "shape": o.shape,
        "center": [float(o.center[0]), float(o.center[1])],
        "size": [float(o.size[0]), float(o.size[1])],
        "height": round(o.height, 3),
        "yaw": float(o.yaw),
    }


def finish(
    course: Course,
    footprint: Footprint,
    obstacles: list[Obstacle2D],
    movers: list[dict[str, Any]],
    **fields: Any,
) -> Scenario | None:
    """The scenario of a draw, kept only when it passes the static checks and the
    space-time solvability check."""
    arena = course.arena
    data = {
        "arena": {
            "x_min": arena.x_min,
            "x_max": arena.x_max,
            "y_min": arena.y_min,
            "y_max": arena.y_max,
        },
        "start": {
            "x": float(course.start[0]),
            "y": float(course.start[1]),
            "yaw": course.heading,
        },
        "goal": {"x": float(course.goal[0]), "y": float(course.goal[1])},
        "time_limit_s": TIME_LIMIT_S,
        "obstacles": [obstacle_dict(o) for o in obstacles],
        "movers": movers,
        **fields,
    }
    try:
        sc = validate_static(Scenario.model_validate(data), footprint)
    except (ScenarioError, ValueError):
        return None
    if not solve(sc, footprint, clearance=SOLVE_CLEARANCE_M).ok:
        return None
    return sc


def _draw(
    name: str, family: str, rng: np.random.Generator, footprint: Footprint, seed: int
) -> Scenario | None:
    spec = FAMILIES[family]
    course = draw_line(rng, spec.course)
    if course is None:
        return None
    _place_tall(rng, spec, course)
    if not route(course, footprint):
        return None
    shorts = place_shorts(rng, course, int(rng.integers(spec.short[0], spec.short[1] + 1)))
    if shorts is None:
        return None
    movers: list[dict[str, Any]] = []
    for ob in shorts[: spec.moving]:
        mv = along_route_mover(rng, course, ob)
        if mv is None:
            return None
        movers.append(mv)
    return finish(
        course,
        footprint,
        [*course.tall, *shorts],
        movers,
        name=name,
        family=family,
        seed=seed,
        description=f"random layout of family {family} (seed {seed})",
    )


def stream(name: str, seed: int) -> np.random.Generator:
    """The random stream of a name's layouts for ``seed``."""
    names = (*SCENARIO_NAMES, *STRESS_NAMES)
    return np.random.default_rng(np.random.SeedSequence([names.index(name), seed]))


def generate_family(name: str, seed: int, footprint: Footprint | None = None) -> Scenario:
    """A random layout of one of the paper's six families (``case1`` .. ``case6``)."""
    if name not in SCENARIO_NAMES:
        raise ScenarioError(f"scenario: unknown name {name!r}")
    if seed < 0:
        raise ScenarioError(f"--seed: must be a non-negative integer, got {seed}")
    family = FAMILY_OF[name]
    fp = footprint or Footprint()
    rng = stream(name, seed)
    for _ in range(MAX_ATTEMPTS):
        sc = _draw(name, family, rng, fp, seed)
        if sc is not None:
            return sc
    raise ScenarioError(f"--seed: no valid {name} layout found for seed {seed}")
