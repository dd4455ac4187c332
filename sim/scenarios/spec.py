"""Scenarios as data: the schema and the checks of its parts (``sim.scenarios.reader`` reads
and fully validates files).

A scenario file names its family (a case id of Table I), the arena, the start pose,
the goal, the obstacles and the scripted paths of the moving ones. Files for the six
names of docs/DESIGN.md ("Scenarios") ship in ``sim/scenarios/``; ``--seed N`` draws a random layout
of the same family instead (``sim.scenarios.generate``).

Malformed or impossible scenarios are refused with a message that names the field::

    obstacles[1].center: obstacle 'box1' covers the robot's start pose
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from shared.geometry import Arena, Footprint, Obstacle2D
from shared.params import CASE_IDS

SCENARIO_DIR = Path(__file__).resolve().parent
SCENARIO_NAMES: tuple[str, ...] = ("case1", "case2", "case3", "case4", "case5", "case6")
# the stress families (docs/DESIGN.md, "Scenarios"): seeded only, no fixed layout
STRESS_NAMES: tuple[str, ...] = ("cross", "aisle", "agile", "clutter", "degraded", "mixed")
FAMILY_OF: dict[str, str] = dict(zip(SCENARIO_NAMES, CASE_IDS, strict=True))

# Heights that make an obstacle tall or short (docs/DESIGN.md, "Frames and units").
CRUISE_ALT_M = 1.0
TALL_MARGIN_M = 0.3
SHORT_MAX_M = 0.5
# The lidar is mounted below the lowest short obstacle.
LIDAR_HEIGHT_M = 0.15
SHORT_MIN_M = 0.2
# Moving obstacles of the six paper families: 0.1 m/s up to half the robot's top speed
# (1.0 m/s); they pause while an agent is near. Movers that do not yield (the stress
# families' crossing traffic) may go up to the robot's top speed.
MOVER_SPEED_RANGE = (0.1, 0.5)
FAST_MOVER_SPEED_RANGE = (0.1, 1.0)


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message starts with the offending field."""


# Limits of a scenario file, far above any warehouse layout and far below what would make a
# run take minutes or gigabytes: the file's size [bytes] and the counts of its parts.
MAX_FILE_BYTES = 1_000_000
MAX_OBSTACLES = 64
MAX_MOVERS = 16
MAX_WAYPOINTS = 64
MAX_NAME_CHARS = 64
MAX_DESCRIPTION_CHARS = 2_000


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ArenaSpec(_Model):
    x_min: float = -4.5
    x_max: float = 4.5
    y_min: float = -3.25
    y_max: float = 3.25


class PoseSpec(_Model):
    x: float
    y: float
    yaw: float = 0.0


class PointSpec(_Model):
    x: float
    y: float


class ObstacleSpec(_Model):
    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS)
    kind: Literal["tall", "short"]
    shape: Literal["box", "cylinder"]
    center: tuple[float, float]
    # box: half extents (hx, hy); cylinder: (radius,) or (radius, radius)
    size: tuple[float, ...]
    height: float = Field(gt=0.0)
    yaw: float = 0.0

    @field_validator("size")
    @classmethod
    def _size(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) not in (1, 2) or any(not (x > 0 and math.isfinite(x)) for x in v):
            raise ValueError("size must be one or two positive numbers")
        return v

    def to_obstacle(self) -> Obstacle2D:
        size = (
            (self.size[0], self.size[0])
            if self.shape == "cylinder" or len(self.size) == 1
            else (self.size[0], self.size[1])
        )
        return Obstacle2D(
            self.name, self.kind, self.shape, self.center, size, self.height, self.yaw
        )


class MoverSpec(_Model):
    obstacle: str = Field(max_length=MAX_NAME_CHARS)
    # waypoints of the obstacle's centre, travelled back and forth [m, world]
    path: list[tuple[float, float]] = Field(min_length=2, max_length=MAX_WAYPOINTS)
    # speed along the path [m/s]
    speed: float = Field(gt=0.0)
    # "shuttle": back and forth for the whole run; "once": from the first waypoint to the
    # last, then it stands there
    mode: Literal["shuttle", "once"] = "shuttle"
    # it waits this long [s] at its first waypoint before it sets off
    start_s: float = Field(default=0.0, ge=0.0, le=600.0)
    # a yielding mover pauses while an agent is near it; one that does not yield keeps going
    yields: bool = True


class DroneSpec(_Model):
    """The drone's speed and acceleration limits, where a layout asks for a more agile
    drone than the default (docs/DESIGN.md, "Scenarios")."""

    max_speed: float = Field(default=0.45, gt=0.0, le=2.0)
    max_accel: float = Field(default=0.8, gt=0.0, le=5.0)


class SensorSpec(_Model):
    """Degraded sensing: range noise and dropped returns of the robot's lidar, and the age
    of the poses the agents act on."""

    lidar_noise_m: float = Field(default=0.0, ge=0.0, le=0.2)
    lidar_dropout: float = Field(default=0.0, ge=0.0, le=0.5)
    pose_latency_s: float = Field(default=0.0, ge=0.0, le=0.5)


class Scenario(_Model):
    name: str = Field(max_length=MAX_NAME_CHARS)
    family: Literal["I", "II", "III", "IV", "V", "VI"]
    description: str = Field(default="", max_length=MAX_DESCRIPTION_CHARS)
    seed: int | None = None
    arena: ArenaSpec = ArenaSpec()
    start: PoseSpec
    goal: PointSpec
    time_limit_s: float = Field(default=60.0, gt=0.0)
    obstacles: list[ObstacleSpec] = Field(default=[], max_length=MAX_OBSTACLES)
    movers: list[MoverSpec] = Field(default=[], max_length=MAX_MOVERS)
    # the stress family that drew this layout (None for the six paper families and files)
    suite: str | None = Field(default=None, max_length=MAX_NAME_CHARS)
    drone: DroneSpec | None = None
    sensors: SensorSpec | None = None

    @property
    def arena_geom(self) -> Arena:
        a = self.arena
        return Arena(a.x_min, a.x_max, a.y_min, a.y_max)

    def obstacles2d(self) -> list[Obstacle2D]:
        return [o.to_obstacle() for o in self.obstacles]

    def tall(self) -> list[Obstacle2D]:
        return [o for o in self.obstacles2d() if o.kind == "tall"]

    def short(self) -> list[Obstacle2D]:
        return [o for o in self.obstacles2d() if o.kind == "short"]

    def mover_names(self) -> set[str]:
        return {m.obstacle for m in self.movers}


def _err(field: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{field}: {msg}")


def passable(scenario: Scenario, footprint: Footprint, resolution: float = 0.05) -> bool:
    """Is there a corridor from start to goal for a robot of ``footprint``'s width?

    Static obstacles and the whole swept track of every mover block the grid, each
    inflated by the robot's half-width, so a mover can never close every corridor.
    """
    arena = scenario.arena_geom
    xs = np.arange(arena.x_min + resolution / 2, arena.x_max, resolution)
    ys = np.arange(arena.y_min + resolution / 2, arena.y_max, resolution)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    inflate = footprint.half_width + 0.02
    free = arena.wall_distance(pts) >= inflate
    movers = {m.obstacle: m for m in scenario.movers}
    for ob in scenario.obstacles2d():
        if ob.name in movers:
            path = np.array(movers[ob.name].path, dtype=float)
            for a, b in zip(path[:-1], path[1:], strict=True):
                n = max(2, int(np.linalg.norm(b - a) / resolution) + 1)
                for s in np.linspace(0, 1, n):
                    free &= ob.moved_to(tuple(a + s * (b - a))).distance(pts) >= inflate
        else:
            free &= ob.distance(pts) >= inflate
    grid = free.reshape(gx.shape)

    def cell(x: float, y: float) -> tuple[int, int]:
        return (
            int(np.clip((x - arena.x_min) / resolution, 0, grid.shape[0] - 1)),
            int(np.clip((y - arena.y_min) / resolution, 0, grid.shape[1] - 1)),
        )

    s, g = cell(scenario.start.x, scenario.start.y), cell(scenario.goal.x, scenario.goal.y)
    reached = np.zeros_like(grid)
    reached[s] = grid[s]
    if not reached[s] or not grid[g]:
        return False
    for _ in range(grid.size):
        grown = reached.copy()
        grown[1:, :] |= reached[:-1, :]
        grown[:-1, :] |= reached[1:, :]
        grown[:, 1:] |= reached[:, :-1]
        grown[:, :-1] |= reached[:, 1:]
        grown &= grid
        if grown[g]:
            return True
        if np.array_equal(grown, reached):
            return False
        reached = grown
    return False


def validate_static(scenario: Scenario, footprint: Footprint | None = None) -> Scenario:
    """The checks of a scenario's parts: the arena, the start and goal, each obstacle (its
    name, size, height, place) and each mover (its obstacle, speed, waypoints)."""
    fp = footprint or Footprint()
    a = scenario.arena
    if not (a.x_max - a.x_min > 2.0 and a.y_max - a.y_min > 2.0):
        raise _err("arena", "must be at least 2 m across in x and y")
    arena = scenario.arena_geom
    start = np.array([scenario.start.x, scenario.start.y])
    goal = np.array([scenario.goal.x, scenario.goal.y])
    if not arena.contains(start, fp.half_diagonal):
        raise _err(
            "start", f"the robot at ({start[0]:.2f}, {start[1]:.2f}) does not fit inside the arena"
        )
    if not arena.contains(goal, fp.half_width):
        raise _err("goal", f"({goal[0]:.2f}, {goal[1]:.2f}) lies outside the arena")
    names: set[str] = set()
    half = np.array([fp.half_length, fp.half_width])
    from shared.geometry import rect_distance  # local: keeps the import list short

    for i, spec in enumerate(scenario.obstacles):
        field = f"obstacles[{i}]"
        if spec.name in names:
            raise _err(f"{field}.name", f"duplicate obstacle name {spec.name!r}")
        names.add(spec.name)
        if spec.shape == "box" and len(spec.size) != 2:
            raise _err(f"{field}.size", "a box needs two half extents (hx, hy)")
        limit = CRUISE_ALT_M + TALL_MARGIN_M
        if spec.kind == "tall" and spec.height <= limit:
            raise _err(f"{field}.height", f"a tall obstacle must be taller than {limit} m")
        if spec.kind == "short" and not (SHORT_MIN_M <= spec.height <= SHORT_MAX_M):
            raise _err(
                f"{field}.height", f"a short obstacle must be {SHORT_MIN_M} to {SHORT_MAX_M} m high"
            )
        ob = spec.to_obstacle()
        if (
            not arena.contains(ob.center_w, 0.0)
            or float(np.min(arena.wall_distance(ob.center_w[None, :]))) < 0
        ):
            raise _err(f"{field}.center", f"obstacle {spec.name!r} lies outside the arena")
        # the robot's footprint at the start, against the obstacle
        corners = np.array([[sx * half[0], sy * half[1]] for sx in (-1, 1) for sy in (-1, 1)])
        c, s = math.cos(scenario.start.yaw), math.sin(scenario.start.yaw)
        corners_w = start + corners @ np.array([[c, s], [-s, c]])
        d_start = min(
            float(np.min(ob.distance(corners_w))),
            float(rect_distance(ob.center_w[None, :], start, scenario.start.yaw, half)[0])
            - ob.radius,
        )
        if float(ob.distance(start)[0]) < fp.half_diagonal and d_start < 0.05:
            raise _err(f"{field}.center", f"obstacle {spec.name!r} covers the robot's start pose")
        if float(ob.distance(goal)[0]) < fp.half_width:
            raise _err(f"{field}.center", f"obstacle {spec.name!r} covers the goal")
    for i, mv in enumerate(scenario.movers):
        field = f"movers[{i}]"
        if mv.obstacle not in names:
            raise _err(f"{field}.obstacle", f"no obstacle named {mv.obstacle!r}")
        spec = next(o for o in scenario.obstacles if o.name == mv.obstacle)
        if spec.kind != "short":
            raise _err(f"{field}.obstacle", "only short obstacles move")
        lo, hi = MOVER_SPEED_RANGE if mv.yields else FAST_MOVER_SPEED_RANGE
        if not (lo - 1e-9 <= mv.speed <= hi + 1e-9):
            raise _err(f"{field}.speed", f"must be {lo} to {hi} m/s, got {mv.speed}")
        for j, p in enumerate(mv.path):
            if not arena.contains(np.array(p), 0.0):
                raise _err(f"{field}.path[{j}]", "waypoint lies outside the arena")
    return scenario
