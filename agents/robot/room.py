"""Free room: the distance from a point to the nearest wall or mapped tall obstacle.

    room = room_function(tall, arena)
    room(np.array([0.5, 1.0]))          # one point -> float [m]
    room.many(points)                   # (N, 2) -> (N,) [m]

The obstacle links use it to pick a side for an obstacle dead ahead and to place the summed
swerve where the room allows (docs/DESIGN.md, "Control laws").
"""

from __future__ import annotations

import numpy as np

from shared.geometry import Arena, FloatArray, Obstacle2D


class Room:
    """Free distance [m] to the nearest wall or tall obstacle, at one point or at many."""

    def __init__(self, tall: list[Obstacle2D], arena: Arena) -> None:
        self.tall = list(tall)
        self.arena = arena

    def many(self, points: FloatArray) -> FloatArray:
        """Free distances [m] at points (N, 2), (N,)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        best: FloatArray = self.arena.wall_distance(p)
        for ob in self.tall:
            best = np.minimum(best, ob.distance(p))
        return best

    def __call__(self, point: FloatArray) -> float:
        return float(self.many(np.asarray(point, dtype=float)[None, :2])[0])


def room_function(tall: list[Obstacle2D], arena: Arena) -> Room:
    """The free room of a map: walls and tall obstacles."""
    return Room(tall, arena)
