"""Free room: the distance from a point to the nearest wall or mapped tall obstacle.

    room = room_function(tall, arena)
    room(np.array([0.5, 1.0]))          # one point -> float [m]
    room.many(points)                   # (N, 2) -> (N,) [m]

The obstacle links use it to pick a side for an obstacle dead ahead and to place the summed
swerve where the room allows (docs/DESIGN.md, "Control laws").
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from shared.geometry import Arena, FloatArray, Obstacle2D


def room_function(tall: list[Obstacle2D], arena: Arena) -> Callable[[FloatArray], float]:
    """Free distance [m] at a point to the nearest wall or tall obstacle."""
    many = room_many(tall, arena)

    def room(point: FloatArray) -> float:
        return float(many(np.asarray(point, dtype=float)[None, :2])[0])

    room.many = many  # type: ignore[attr-defined]
    return room


def room_many(tall: list[Obstacle2D], arena: Arena) -> Callable[[FloatArray], FloatArray]:
    """Free distances [m] at points (N, 2) to the nearest wall or tall obstacle, (N,)."""

    def many(points: FloatArray) -> FloatArray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        best: FloatArray = arena.wall_distance(p)
        for ob in tall:
            best = np.minimum(best, ob.distance(p))
        return best

    return many


def vectorised(room: Callable[[FloatArray], float]) -> Callable[[FloatArray], FloatArray]:
    """The vectorised form of a room function (its ``many``), or a loop over points."""
    many = getattr(room, "many", None)
    if many is not None:
        return many  # type: ignore[no-any-return]
    return lambda pts: np.array([room(p) for p in pts])
