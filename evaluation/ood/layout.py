"""Layouts of the out-of-distribution set: what is where, drawn from a seed, no rendering.

    requests = build_set(seed=DEFAULT_SEED, frames_per_lighting=300)
    requests[0].case, requests[0].counts(), requests[0].obstacles[0].shape
    requests[0].label()                 # what evaluation/ood/labels.json holds of it

Request ``i`` of the set draws from ``Generator(PCG64(SeedSequence([seed, i])))``: its arena (a
floor rectangle of its own size inside the camera's view, with or without low walls), the
Husky's place and heading, the drone's place at cruise altitude, the obstacles and the flat
things that are not obstacles (painted markings and clutter, all flatter than
``FLAT_MAX_M``). The layout uses only uniform draws, comparisons, sums, products and square
roots (no trigonometry), and its labels are rounded to the millimetre, so the labels come out
the same on any machine.

Every layout fits exactly one case of Table I by its counts (docs/DESIGN.md, "Perception";
``services/vlm_rag/data/cases.json``): I = 1 tall + 1 short, II = 2 + 1, III = 1 + 2,
V = 3-5 tall + 0-1 short, VI = 0-1 tall + 3-5 short, and IV = III's counts with one short
obstacle that moves ``MIN_SHIFT_M`` or more between two frames 1 s apart (a IV request is that
pair; a single frame of IV is not in the set). Tall obstacles are ``TALL_M`` high, short ones
``SHORT_M`` (cruise altitude 1.0 m, plus a 0.3 m margin, then 0.2 m more: nothing is near the
threshold). Obstacles keep clear of each other, of the robot and of the drone's ground spot,
and lie inside the view, tops included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from shared.camera_model import CameraCalibration
from shared.params import CASE_IDS

Kind = Literal["tall", "short"]
Vec2 = tuple[float, float]

# the committed set's seed and size
DEFAULT_SEED = 20261223
DEFAULT_FRAMES_PER_LIGHTING = 300
LIGHTINGS: tuple[str, ...] = ("good", "poor")

# heights [m]: short obstacles, tall obstacles (cruise 1.0 m + 0.3 m margin, then 0.2 m more)
SHORT_M: Vec2 = (0.1, 0.5)
TALL_M: Vec2 = (1.5, 3.0)
# markings and clutter are at most this high [m]
FLAT_MAX_M = 0.03
# the drone's altitude [m]
DRONE_ALT_M: Vec2 = (0.9, 1.1)
# the mover of a IV pair shifts this far between its two frames, 1 s apart [m]
MIN_SHIFT_M = 0.3
MAX_SHIFT_M = 0.8
PAIR_GAP_S = 1.0
# bounding-circle radii of the Husky and of the drone's ground spot [m]
ROBOT_RADIUS_M = 0.62
DRONE_SPOT_M = 0.35
# gaps between obstacles, and between an obstacle and an agent [m]
OBSTACLE_GAP_M = 0.15
AGENT_GAP_M = 0.1
# everything drawn stays this many pixels inside the image
VIEW_MARGIN_PX = 10.0
# arena size ranges [m] (the camera sees about 10.8 x 8.1 of the floor)
ARENA_W_M: Vec2 = (5.0, 10.2)
ARENA_H_M: Vec2 = (4.0, 7.6)
# share of arenas drawn with walls (those that then fit the view: about a fifth of the set)
WALL_SHARE = 0.5
WALL_HEIGHT_M: Vec2 = (0.25, 0.8)
WALL_THICKNESS_M: Vec2 = (0.05, 0.2)

TALL_SHAPES: tuple[str, ...] = ("pole", "tank", "capsule", "prism", "mesh")
SHORT_SHAPES: tuple[str, ...] = ("sphere", "disc", "bollard", "capsule", "prism", "mesh")
# meshes of pybullet_data (render.MESHES has their files and axes)
TALL_MESHES: tuple[str, ...] = ("bunny", "teddy", "duck", "rock")
SHORT_MESHES: tuple[str, ...] = ("duck", "teddy", "bunny", "mug", "ball", "torus", "rock", "block")
FLAT_KINDS: tuple[str, ...] = ("line", "zone", "mat", "sheet", "board", "cable")
# obstacles per case: (tall options, short options); a single value or an inclusive range
CASE_COUNTS: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    "I": ((1, 1), (1, 1)),
    "II": ((2, 2), (1, 1)),
    "III": ((1, 1), (2, 2)),
    "IV": ((1, 1), (2, 2)),
    "V": ((3, 5), (0, 1)),
    "VI": ((0, 1), (3, 5)),
}
CAMERA = CameraCalibration()


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: ``half`` are its footprint's half extents along ``axis`` and across it;
    ``radius`` bounds its footprint; ``to`` is a mover's centre in the second frame."""

    kind: Kind
    shape: str
    height: float
    centre: Vec2
    half: Vec2
    axis: Vec2
    radius: float
    # a prism's vertex radii (fractions of ``radius``), a mesh's name in ``mesh``
    polygon: tuple[float, ...] = ()
    mesh: str = ""
    to: Vec2 | None = None


@dataclass(frozen=True)
class Flat:
    """A painted marking or a piece of clutter: a thin box (a cable: a lying cylinder)."""

    kind: str
    centre: Vec2
    half: Vec2
    axis: Vec2
    height: float


@dataclass(frozen=True)
class Request:
    """One request of the set: a frame (a pair 1 s apart for IV) and what it shows."""

    index: int
    case: str
    lighting: str
    # x_min, x_max, y_min, y_max [m]
    arena: tuple[float, float, float, float]
    # wall height and thickness [m], or None for an open arena
    walls: Vec2 | None
    # the Husky: x, y and heading unit vector; in the second frame of a pair too
    robot: tuple[float, float, float, float]
    # the drone: x, y, z and heading unit vector
    drone: tuple[float, float, float, float, float]
    obstacles: tuple[Obstacle, ...]
    flats: tuple[Flat, ...]
    robot_to: tuple[float, float, float, float] | None = None
    drone_to: tuple[float, float, float, float, float] | None = None

    @property
    def frames(self) -> int:
        return 2 if self.case == "IV" else 1

    def counts(self) -> tuple[int, int, int]:
        """Tall, short and moving obstacles."""
        tall = sum(o.kind == "tall" for o in self.obstacles)
        moving = sum(o.to is not None for o in self.obstacles)
        return tall, len(self.obstacles) - tall, moving

    def label(self) -> dict[str, Any]:
        tall, short, moving = self.counts()
        obstacles = []
        for o in self.obstacles:
            entry: dict[str, Any] = {
                "kind": o.kind,
                "shape": f"mesh:{o.mesh}" if o.mesh else o.shape,
                "height": _r(o.height),
                "centre": [_r(o.centre[0]), _r(o.centre[1])],
            }
            if o.to is not None:
                entry["centre_2"] = [_r(o.to[0]), _r(o.to[1])]
            obstacles.append(entry)
        return {
            "index": self.index,
            "case": self.case,
            "lighting": self.lighting,
            "frames": self.frames,
            "counts": {"tall": tall, "short": short, "moving": moving},
            "obstacles": obstacles,
        }


def _r(x: float) -> float:
    return round(float(x), 3)


def case_of_counts(tall: int, short: int, moving: int) -> str | None:
    """The one case of Table I that ``tall``/``short``/``moving`` counts fit, else None."""
    fits = [
        c
        for c, ((t0, t1), (s0, s1)) in CASE_COUNTS.items()
        if t0 <= tall <= t1 and s0 <= short <= s1 and (moving > 0) == (c == "IV")
    ]
    return fits[0] if len(fits) == 1 else None


# -- drawing ----------------------------------------------------------------------------------


def _u(rng: np.random.Generator, lo_hi: Vec2) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _unit(rng: np.random.Generator) -> Vec2:
    """A uniformly random unit vector (disk rejection, no trigonometry)."""
    while True:
        x, y = float(rng.uniform(-1.0, 1.0)), float(rng.uniform(-1.0, 1.0))
        n2 = x * x + y * y
        if 0.01 < n2 <= 1.0:
            n = math.sqrt(n2)
            return x / n, y / n


def in_view(points: list[tuple[float, float, float]], margin: float = VIEW_MARGIN_PX) -> bool:
    """Every world point [m] projects at least ``margin`` pixels inside the image."""
    uv = CAMERA.world_to_pixel(np.asarray(points, dtype=np.float64))
    if not np.all(np.isfinite(uv)):
        return False
    u, v = uv[:, 0], uv[:, 1]
    w, h = CAMERA.width, CAMERA.height
    return bool(np.all((u >= margin) & (u <= w - margin) & (v >= margin) & (v <= h - margin)))


def _box_points(c: Vec2, r: float, z_top: float) -> list[tuple[float, float, float]]:
    """The corners of the square of half side ``r`` about ``c``, at the floor and at z_top."""
    return [
        (c[0] + sx * r, c[1] + sy * r, z)
        for sx in (-1.0, 1.0)
        for sy in (-1.0, 1.0)
        for z in (0.0, z_top)
    ]


def _dist(a: Vec2, b: Vec2) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2)


def _shape(rng: np.random.Generator, kind: Kind) -> dict[str, Any]:
    """An obstacle's shape, height and footprint (no place yet)."""
    shape = str(rng.choice(TALL_SHAPES if kind == "tall" else SHORT_SHAPES))
    h = _u(rng, TALL_M if kind == "tall" else SHORT_M)
    out: dict[str, Any] = {"shape": shape, "polygon": (), "mesh": ""}
    if shape in ("pole", "bollard", "tank", "disc"):
        r = _u(
            rng,
            {"pole": (0.05, 0.12), "bollard": (0.04, 0.08), "tank": (0.35, 0.6)}.get(
                shape, (0.25, 0.45)
            ),
        )
        if shape == "disc":
            h = _u(rng, (SHORT_M[0], 0.25))
        half = (r, r)
    elif shape == "sphere":
        r = h / 2.0
        half = (r, r)
    elif shape == "capsule":
        r = _u(rng, (0.12, 0.3) if kind == "tall" else (0.05, 0.14))
        h = max(h, 2.0 * r + 0.02)
        half = (r, r)
    elif shape == "prism":
        r = _u(rng, (0.2, 0.5) if kind == "tall" else (0.1, 0.35))
        n = int(rng.integers(5, 9))
        out["polygon"] = tuple(_r(_u(rng, (0.6, 1.0))) for _ in range(n))
        half = (r, r)
    else:
        out["mesh"] = str(rng.choice(TALL_MESHES if kind == "tall" else SHORT_MESHES))
        lo_hi = (0.15, 0.45) if kind == "tall" else (0.08, 0.3)
        half = (_u(rng, lo_hi), _u(rng, lo_hi))
        r = math.sqrt(half[0] ** 2 + half[1] ** 2)
    out.update(height=h, half=half, radius=r, axis=_unit(rng))
    return out


def _clear_of_agents(c: Vec2, r: float, robot: tuple[float, ...], drone: tuple[float, ...]) -> bool:
    return (
        _dist(c, (robot[0], robot[1])) >= r + ROBOT_RADIUS_M + AGENT_GAP_M
        and _dist(c, (drone[0], drone[1])) >= r + DRONE_SPOT_M + AGENT_GAP_M
    )


def _free(
    c: Vec2,
    r: float,
    h: float,
    arena: tuple[float, float, float, float],
    others: list[Obstacle],
    robot: tuple[float, ...],
    drone: tuple[float, ...],
    skip: int = -1,
) -> bool:
    x0, x1, y0, y1 = arena
    if not (x0 + r <= c[0] <= x1 - r and y0 + r <= c[1] <= y1 - r):
        return False
    if not _clear_of_agents(c, r, robot, drone):
        return False
    for i, o in enumerate(others):
        if i != skip and _dist(c, o.centre) < r + o.radius + OBSTACLE_GAP_M:
            return False
    return in_view(_box_points(c, r, h))


def _arena(rng: np.random.Generator) -> tuple[tuple[float, float, float, float], Vec2 | None]:
    while True:
        w, h = _u(rng, ARENA_W_M), _u(rng, ARENA_H_M)
        cx = _u(rng, (-(10.8 - w) / 2, (10.8 - w) / 2))
        cy = _u(rng, (-(8.1 - h) / 2, (8.1 - h) / 2))
        arena = (cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2)
        walls = (
            (_u(rng, WALL_HEIGHT_M), _u(rng, WALL_THICKNESS_M))
            if rng.uniform() < WALL_SHARE
            else None
        )
        wh, wt = walls if walls else (0.0, 0.0)
        corners = [
            (x, y, z)
            for x in (arena[0] - wt, arena[1] + wt)
            for y in (arena[2] - wt, arena[3] + wt)
            for z in (0.0, wh)
        ]
        if in_view(corners, margin=2.0):
            return arena, walls


def _agents(
    rng: np.random.Generator, arena: tuple[float, float, float, float]
) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float, float]]:
    x0, x1, y0, y1 = arena
    m = ROBOT_RADIUS_M
    robot_xy = (_u(rng, (x0 + m, x1 - m)), _u(rng, (y0 + m, y1 - m)))
    robot = (*robot_xy, *_unit(rng))
    while True:
        if rng.uniform() < 0.5:  # near the robot, as when it leads it
            d, e = _unit(rng), _u(rng, (0.5, 2.0))
            xy = (robot_xy[0] + d[0] * e, robot_xy[1] + d[1] * e)
        else:
            xy = (_u(rng, (x0 + 0.3, x1 - 0.3)), _u(rng, (y0 + 0.3, y1 - 0.3)))
        z = _u(rng, DRONE_ALT_M)
        if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1 and in_view(_box_points(xy, 0.3, z)):
            return robot, (*xy, z, *_unit(rng))


def _flats(
    rng: np.random.Generator,
    arena: tuple[float, float, float, float],
    obstacles: list[Obstacle],
    robot: tuple[float, ...],
    drone: tuple[float, ...],
) -> tuple[Flat, ...]:
    """Painted markings (anywhere in the arena, under things too) and clutter (clear of the
    obstacles and the robot)."""
    x0, x1, y0, y1 = arena
    out: list[Flat] = []
    wanted = int(rng.integers(0, 7))
    for _ in range(40):
        if len(out) >= wanted:
            break
        kind = str(rng.choice(FLAT_KINDS))
        axis = _unit(rng)
        if kind == "line":
            half, h = (_u(rng, (0.5, 3.0)), _u(rng, (0.02, 0.06))), 0.004
        elif kind == "zone":
            half, h = (_u(rng, (0.4, 1.2)), _u(rng, (0.3, 1.0))), 0.004
        elif kind == "cable":
            r = _u(rng, (0.006, 0.012))
            half, h = (_u(rng, (0.25, 1.0)), r), 2.0 * r
        else:
            half = (_u(rng, (0.1, 0.45)), _u(rng, (0.08, 0.35)))
            h = _u(
                rng, {"mat": (0.005, 0.012), "sheet": (0.002, 0.004)}.get(kind, (0.015, FLAT_MAX_M))
            )
        c = (_u(rng, (x0, x1)), _u(rng, (y0, y1)))
        reach = math.sqrt(half[0] ** 2 + half[1] ** 2)
        if not (x0 + reach <= c[0] <= x1 - reach and y0 + reach <= c[1] <= y1 - reach):
            continue
        if kind not in ("line", "zone"):
            if not _clear_of_agents(c, reach, robot, drone):
                continue
            if any(_dist(c, o.centre) < reach + o.radius + 0.05 for o in obstacles):
                continue
        out.append(Flat(kind, c, half, axis, h))
    return tuple(out)


def _count(rng: np.random.Generator, lo_hi: tuple[int, int]) -> int:
    return int(rng.integers(lo_hi[0], lo_hi[1] + 1))


def _try_layout(rng: np.random.Generator, index: int, case: str, lighting: str) -> Request | None:
    arena, walls = _arena(rng)
    robot, drone = _agents(rng, arena)
    (t_range, s_range) = CASE_COUNTS[case]
    tall: list[Kind] = ["tall"] * _count(rng, t_range)
    short: list[Kind] = ["short"] * _count(rng, s_range)
    kinds = tall + short
    obstacles: list[Obstacle] = []
    x0, x1, y0, y1 = arena
    for kind in kinds:
        s = _shape(rng, kind)
        for _ in range(200):
            c = (_u(rng, (x0, x1)), _u(rng, (y0, y1)))
            if _free(c, s["radius"], s["height"], arena, obstacles, robot, drone):
                obstacles.append(Obstacle(kind, centre=c, **s))
                break
        else:
            return None
    robot_to = drone_to = None
    if case == "IV":
        shorts = [i for i, o in enumerate(obstacles) if o.kind == "short"]
        k = shorts[int(rng.integers(0, len(shorts)))]
        for _ in range(200):
            d = _u(rng, (0.0, 0.3))
            robot_to = (robot[0] + robot[2] * d, robot[1] + robot[3] * d, robot[2], robot[3])
            step, e = _unit(rng), _u(rng, (0.0, 0.5))
            drone_to = (drone[0] + step[0] * e, drone[1] + step[1] * e, *drone[2:])
            way, shift = _unit(rng), _u(rng, (MIN_SHIFT_M, MAX_SHIFT_M))
            mover = obstacles[k]
            to = (mover.centre[0] + way[0] * shift, mover.centre[1] + way[1] * shift)
            ok = _free(to, mover.radius, mover.height, arena, obstacles, robot_to, drone_to, k)
            ok = ok and _free(to, mover.radius, mover.height, arena, [], robot, drone)
            ok = ok and in_view(_box_points((robot_to[0], robot_to[1]), 0.6, 0.4))
            ok = ok and in_view(_box_points((drone_to[0], drone_to[1]), 0.3, drone[2]))
            ok = ok and all(
                _clear_of_agents(o.centre, o.radius, robot_to, drone_to)
                for i, o in enumerate(obstacles)
                if i != k
            )
            if ok:
                obstacles[k] = Obstacle(**{**mover.__dict__, "to": to})
                break
        else:
            return None
    flats = _flats(rng, arena, obstacles, robot, drone)
    return Request(
        index,
        case,
        lighting,
        arena,
        walls,
        robot,
        drone,
        tuple(obstacles),
        flats,
        robot_to,
        drone_to,
    )


def draw_request(seed: int, index: int, case: str, lighting: str) -> Request:
    """Request ``index`` of the set of ``seed``: a layout of ``case`` (retried until one fits)."""
    if case not in CASE_IDS:
        raise ValueError(f"case must be one of {CASE_IDS}, got {case!r}")
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, index])))
    while True:
        req = _try_layout(rng, index, case, lighting)
        if req is not None:
            return req


def build_set(seed: int = DEFAULT_SEED, frames_per_lighting: int = 300) -> list[Request]:
    """The set: per lighting, ``frames_per_lighting`` requests (rounded up to a multiple of six)
    cycling through the cases I..VI, so the cases are balanced."""
    if frames_per_lighting < 1:
        raise ValueError(f"frames per lighting must be positive, got {frames_per_lighting}")
    n = math.ceil(frames_per_lighting / len(CASE_IDS)) * len(CASE_IDS)
    return [
        draw_request(seed, li * n + i, CASE_IDS[i % len(CASE_IDS)], light)
        for li, light in enumerate(LIGHTINGS)
        for i in range(n)
    ]
