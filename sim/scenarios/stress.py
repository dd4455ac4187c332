"""The stress families: seeded warehouse traffic beyond the paper's six cases
(docs/DESIGN.md, "Scenarios").

``generate("cross", seed)`` and the other names of ``STRESS_NAMES`` draw here, with the same
building blocks and the same rules as the six families (``sim.scenarios.layout``): no
parameter row is read, and a draw is kept only when the space-time solvability check finds
a way through for the robot with 0.05 m of clearance, movers included.

========  =================================================================================
family    what a layout holds
========  =================================================================================
cross     0-1 tall and 0-1 static short obstacles, and 1-3 short movers (0.15-0.35 m half
          extents: carts, AMRs) that cross the drone's route at 45-90 degrees, 0.2-0.8 m/s,
          each once (40 %) or shuttling back and forth (60 %), 1.2-2.5 m out to either side;
          each sets off so that it reaches the route within -4 to +2 s of the drone's nominal
          arrival there (the route's arc length at the drone's 0.45 m/s cruise, plus 2 s of
          take-off). Movers do not yield.
aisle     1-2 rows of low shelving (0.3-0.5 m high, which the drone flies over) across the
          route at 90 +/- 15 degrees, 1.8 m or more apart; each row has one gap of 1.3-1.8
          times the robot's width, its centre 0-0.6 m to either side of the route, and two
          or three shelf segments (0.4-0.9 m half length, 0.15-0.3 m half depth) each side of
          it, as far as the walls allow (one at least); with probability 1/2 per row a small
          box stands in or beside the gap.
agile     the drone flies at up to 1.0 m/s with 3 m/s^2; the course is either a shelf row
          (2-3 tall racks 0.3-0.4 m apart across the straight line, its centre 0.5-1.2 m off
          it, so the drone flies round one end, the goal behind it) or a dog-leg (two tall
          racks on alternate sides, 0.2-0.5 m across the straight line, 1.8-2.6 m apart);
          1-2 short obstacles on the route as in the six families.
clutter   5-10 short obstacles of mixed sizes (0.06-0.3 m half extents), 0-1 tall, offsets
          of 0-1.3 m from the route, 0.5 m or more apart along it and 0.15 m footprint to
          footprint.
degraded  a layout of one of case1..case6 (drawn by the seed) with lidar range noise of
          sigma 2 cm, 5 % of returns dropped and poses 100 ms old.
mixed     one of the five above, drawn by the seed.
========  =================================================================================

A stress layout's ``family`` is the case of Table I its counts fit (``case_of``), or the
fallback case III where none does; only ``degraded`` layouts are drawn from a case family,
so only they have an oracle row (the evaluation flies no oracle on the others).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shared.geometry import Footprint, Obstacle2D
from sim.scenarios.layout import (
    GOAL_ZONE_M,
    MAX_ATTEMPTS,
    START_ZONE_M,
    Course,
    draw_line,
    finish,
    fits,
    footprint_gap,
    generate_family,
    place_on_route,
    place_shorts,
    rand_short,
    rand_tall,
    route,
    stream,
)
from sim.scenarios.spec import (
    SCENARIO_NAMES,
    STRESS_NAMES,
    Scenario,
    ScenarioError,
    SensorSpec,
)

# the agile family's drone
AGILE_SPEED = 1.0
AGILE_ACCEL = 3.0
# the degraded family's sensing
DEGRADED = SensorSpec(lidar_noise_m=0.02, lidar_dropout=0.05, pose_latency_s=0.1)
# the drone's nominal cruise speed [m/s] and take-off time [s], for timing crossing traffic
NOMINAL_SPEED = 0.45
TAKEOFF_S = 2.0
# the fallback case, for layouts whose counts fit no case
FALLBACK_CASE = "III"


def case_of(tall: int, short: int, moving: int) -> str | None:
    """The case of Table I a layout's counts fit (docs/DESIGN.md, "Scenarios"), else None."""
    if moving and tall == 1 and short == 2:
        return "IV"
    if moving:
        return None
    if tall == 1 and short == 1:
        return "I"
    if tall == 2 and short == 1:
        return "II"
    if tall == 1 and short == 2:
        return "III"
    if tall >= 3 and short <= 1:
        return "V"
    if tall <= 1 and short >= 3:
        return "VI"
    return None


def _family(tall: list[Obstacle2D], short: list[Obstacle2D], moving: int) -> str:
    return case_of(len(tall), len(short), moving) or FALLBACK_CASE


def _finish(
    course: Course,
    fp: Footprint,
    shorts: list[Obstacle2D],
    movers: list[dict[str, Any]],
    name: str,
    seed: int,
    **fields: Any,
) -> Scenario | None:
    """A stress family's draw through ``layout.finish``, with its name, suite and the case
    its counts fit."""
    return finish(
        course,
        fp,
        [*course.tall, *shorts],
        movers,
        name=name,
        suite=name,
        family=_family(course.tall, shorts, len(movers)),
        seed=seed,
        **fields,
    )


def _tall_beside(rng: np.random.Generator, course: Course, n: int) -> None:
    start, axis = course.start, course.axis
    left = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(course.goal - start))
    course.tall = [
        rand_tall(
            rng,
            f"tall_{k}",
            start
            + axis * float(rng.uniform(0.25, 0.75)) * length
            + left * float(rng.choice([-1.0, 1.0])) * float(rng.uniform(0.9, 1.6)),
        )
        for k in range(n)
    ]


def _draw_cross(rng: np.random.Generator, fp: Footprint, seed: int) -> Scenario | None:
    course = draw_line(rng, (5.5, 7.0))
    if course is None:
        return None
    _tall_beside(rng, course, int(rng.integers(0, 2)))
    if not route(course, fp):
        return None
    placed_shorts = place_shorts(rng, course, 1 if rng.random() < 0.5 else 0)
    if placed_shorts is None:
        return None
    shorts = placed_shorts
    movers: list[dict[str, Any]] = []
    for k in range(int(rng.integers(1, 4))):
        ob0 = rand_short(rng, f"cart_{k}", half=(0.15, 0.35))
        s = float(rng.uniform(START_ZONE_M - 0.5, course.total - GOAL_ZONE_M))
        point, tangent, left = course.at(s)
        angle = float(rng.uniform(math.radians(45), math.radians(90)))
        side = float(rng.choice([-1.0, 1.0]))
        direction = math.cos(angle) * tangent + side * math.sin(angle) * left
        reach = float(rng.uniform(1.2, 2.5))
        a, b = point - reach * direction, point + reach * direction
        if not all(course.arena.contains(p_, ob0.radius + 0.05) for p_ in (a, b)):
            continue
        if any(
            float(t.distance(np.linspace(a, b, 12)).min()) < ob0.radius + 0.1 for t in course.tall
        ):
            continue
        speed = round(float(rng.uniform(0.2, 0.8)), 3)
        once = bool(rng.random() < 0.4)
        arrive = s / NOMINAL_SPEED + TAKEOFF_S + float(rng.uniform(-4.0, 2.0))
        start_s = round(max(0.0, arrive - reach / speed), 3)
        ob = ob0.moved_to((float(a[0]), float(a[1])))
        if float(np.linalg.norm(ob.center_w - course.start)) < ob.radius + fp.half_diagonal + 0.3:
            continue
        if any(footprint_gap(ob, o) < 0.1 for o in shorts):
            continue
        shorts.append(ob)
        movers.append(
            {
                "obstacle": ob.name,
                "path": [[float(a[0]), float(a[1])], [float(b[0]), float(b[1])]],
                "speed": speed,
                "mode": "once" if once else "shuttle",
                "start_s": start_s,
                "yields": False,
            }
        )
    if not movers:
        return None
    return _finish(
        course,
        fp,
        shorts,
        movers,
        "cross",
        seed,
        description=f"crossing traffic (seed {seed}): {len(movers)} movers",
    )


def _draw_aisle(rng: np.random.Generator, fp: Footprint, seed: int) -> Scenario | None:
    course = draw_line(rng, (6.0, 7.5))
    if course is None:
        return None
    _tall_beside(rng, course, int(rng.integers(0, 2)))
    if not route(course, fp):
        return None
    shorts: list[Obstacle2D] = []
    rows_s: list[float] = []
    for r in range(int(rng.integers(1, 3))):
        s = float(rng.uniform(START_ZONE_M, course.total - GOAL_ZONE_M - 0.5))
        if any(abs(s - s2) < 1.8 for s2 in rows_s):
            continue
        point, tangent, left = course.at(s)
        tilt = math.radians(float(rng.uniform(-15.0, 15.0)))
        across = math.cos(tilt) * left + math.sin(tilt) * tangent
        gap = float(rng.uniform(1.3, 1.8)) * fp.width
        centre = point + across * float(rng.uniform(-0.6, 0.6))
        depth = float(rng.uniform(0.15, 0.3))
        height = float(rng.uniform(0.3, 0.5))
        yaw = math.atan2(float(across[1]), float(across[0]))
        row: list[Obstacle2D] = []
        sides = 0
        for sgn in (-1.0, 1.0):
            sides += 1
            edge = gap / 2
            for k in range(int(rng.integers(2, 4))):
                half = float(rng.uniform(0.4, 0.9))
                c = centre + sgn * across * (edge + half)
                edge += 2 * half + float(rng.uniform(0.0, 0.05))
                seg = Obstacle2D(
                    f"shelf_{r}_{'lr'[sgn > 0]}{k}",
                    "short",
                    "box",
                    (float(c[0]), float(c[1])),
                    (half, depth),
                    height,
                    yaw,
                )
                wall = float(course.arena.wall_distance(seg.center_w[None, :])[0])
                if wall < seg.radius + 0.05:
                    if k == 0:
                        sides -= 1
                    break
                row.append(seg)
        if sides < 2:
            continue
        if rng.random() < 0.5:
            # a small box in the gap (off its centre) or just before or after the row
            box = rand_short(rng, f"box_{r}", half=(0.08, 0.15))
            if rng.random() < 0.5:
                c = centre + across * float(rng.uniform(-0.15, 0.15)) * gap
            else:
                before = float(rng.choice([-1.0, 1.0]))
                c = centre + tangent * before * float(rng.uniform(0.5, 0.9))
                c = c + across * float(rng.uniform(-0.5, 0.5)) * gap
            row.append(box.moved_to((float(c[0]), float(c[1]))))
        if any(footprint_gap(o, t) < 0.3 for o in row for t in course.tall):
            continue
        if any(float(np.linalg.norm(o.center_w - course.start)) < o.radius + 1.2 for o in row):
            continue
        if any(float(np.linalg.norm(o.center_w - course.goal)) < o.radius + 0.9 for o in row):
            continue
        shorts += row
        rows_s.append(s)
    if not rows_s:
        return None
    return _finish(
        course,
        fp,
        shorts,
        [],
        "aisle",
        seed,
        description=f"low shelving rows with gaps (seed {seed}): {len(rows_s)} rows",
    )


def _draw_agile(rng: np.random.Generator, fp: Footprint, seed: int) -> Scenario | None:
    course = draw_line(rng, (6.0, 7.5))
    if course is None:
        return None
    start, axis = course.start, course.axis
    left = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(course.goal - start))
    tall: list[Obstacle2D] = []
    if rng.random() < 0.5:
        # a shelf row across the line: the goal lies behind it
        u = float(rng.uniform(0.45, 0.65)) * length
        n = int(rng.integers(2, 4))
        half = float(rng.uniform(0.3, 0.45))
        gap = float(rng.uniform(0.3, 0.4))
        offset = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(0.5, 1.2))
        width = n * 2 * half + (n - 1) * gap
        for k in range(n):
            lat = offset - width / 2 + half + k * (2 * half + gap)
            c = start + axis * u + left * lat
            tall.append(
                Obstacle2D(
                    f"rack_{k}",
                    "tall",
                    "box",
                    (float(c[0]), float(c[1])),
                    (half, float(rng.uniform(0.15, 0.25))),
                    float(rng.uniform(1.6, 2.5)),
                    math.atan2(float(left[1]), float(left[0])),
                )
            )
    else:
        # a dog-leg: racks on alternate sides, each reaching across the straight line
        u0 = float(rng.uniform(0.25, 0.35)) * length
        du = float(rng.uniform(1.8, 2.6))
        sgn = float(rng.choice([-1.0, 1.0]))
        for k in range(2):
            half = float(rng.uniform(0.6, 0.9))
            reach = float(rng.uniform(0.2, 0.5))
            lat = sgn * (half - reach) * (1 if k == 0 else -1)
            c = start + axis * (u0 + k * du) + left * lat
            tall.append(
                Obstacle2D(
                    f"rack_{k}",
                    "tall",
                    "box",
                    (float(c[0]), float(c[1])),
                    (half, float(rng.uniform(0.15, 0.25))),
                    float(rng.uniform(1.6, 2.5)),
                    math.atan2(float(left[1]), float(left[0])),
                )
            )
    course.tall = tall
    if not route(course, fp, v_max=AGILE_SPEED, a_max=AGILE_ACCEL):
        return None
    shorts = place_shorts(rng, course, int(rng.integers(1, 3)))
    if shorts is None:
        return None
    return _finish(
        course,
        fp,
        shorts,
        [],
        "agile",
        seed,
        description=f"agile drone, sharp turns (seed {seed})",
        drone={"max_speed": AGILE_SPEED, "max_accel": AGILE_ACCEL},
    )


def _draw_clutter(rng: np.random.Generator, fp: Footprint, seed: int) -> Scenario | None:
    course = draw_line(rng, (6.0, 7.5))
    if course is None:
        return None
    _tall_beside(rng, course, int(rng.integers(0, 2)))
    if not route(course, fp):
        return None
    shorts: list[Obstacle2D] = []
    placed: list[float] = []
    want = int(rng.integers(5, 11))
    for k in range(want):
        ob0 = rand_short(rng, f"box_{k}", half=(0.06, 0.3))
        for _ in range(30):
            got = place_on_route(
                rng, course, ob0, [], placed, offset=(0.0, 1.3), spacing=0.5, tries=1
            )
            if got is None:
                continue
            ob = got[0]
            if all(footprint_gap(ob, o) >= 0.15 for o in shorts) and fits(ob, course, [], 0.15):
                shorts.append(ob)
                placed.append(got[1])
                break
    if len(shorts) < 5:
        return None
    return _finish(
        course,
        fp,
        shorts,
        [],
        "clutter",
        seed,
        description=f"clutter of {len(shorts)} short obstacles (seed {seed})",
    )


def _degraded(rng: np.random.Generator, fp: Footprint, seed: int) -> Scenario:
    base = SCENARIO_NAMES[int(rng.integers(0, len(SCENARIO_NAMES)))]
    sc = generate_family(base, seed, fp)
    return sc.model_copy(
        update={
            "name": "degraded",
            "suite": "degraded",
            "sensors": DEGRADED,
            "description": f"{base} layout (seed {seed}) with degraded sensing",
        }
    )


_DRAWS = {
    "cross": _draw_cross,
    "aisle": _draw_aisle,
    "agile": _draw_agile,
    "clutter": _draw_clutter,
}


def generate_stress(name: str, seed: int, footprint: Footprint | None = None) -> Scenario:
    """A layout of the stress family ``name``, fixed by ``seed``."""
    if name not in STRESS_NAMES:
        raise ScenarioError(f"scenario: unknown stress family {name!r}")
    if seed < 0:
        raise ScenarioError(f"--seed: must be a non-negative integer, got {seed}")
    fp = footprint or Footprint()
    rng = stream(name, seed)
    if name == "mixed":
        pick = ("cross", "aisle", "agile", "clutter", "degraded")[int(rng.integers(0, 5))]
        drawn = generate_stress(pick, seed, fp)
        return drawn.model_copy(
            update={"name": "mixed", "suite": "mixed", "description": f"mixed: {drawn.description}"}
        )
    if name == "degraded":
        return _degraded(rng, fp, seed)
    draw = _DRAWS[name]
    for _ in range(MAX_ATTEMPTS):
        sc = draw(rng, fp, seed)
        if sc is not None:
            return sc
    raise ScenarioError(f"--seed: no valid {name} layout found for seed {seed}")
