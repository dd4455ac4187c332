"""A 2-D lidar cast against the world's own obstacle shapes, in numpy.

Every obstacle stands on the floor and is at least as tall as the lidar's height
(short obstacles are 0.2 m or more, the beams 0.15 m up), so in the beam plane each
obstacle is exactly its footprint: a circle or an oriented rectangle, the walls the
inside of the arena's rectangle. Casting the rays against those shapes is the same
geometry as PyBullet's ``rayTestBatch`` against the collision shapes (a test checks
the two agree to a millimetre), at a tenth of the cost: a scan of 180 beams takes
about 0.1 ms here instead of 0.9 ms.
"""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import Arena, FloatArray, Obstacle2D


def cast(
    origin_w: FloatArray,
    angles_w: FloatArray,
    max_range: float,
    obstacles: list[Obstacle2D],
    arena: Arena,
) -> FloatArray:
    """Range [m] of the first hit of each beam (N,), ``max_range`` where none."""
    ox, oy = float(origin_w[0]), float(origin_w[1])
    dx, dy = np.cos(angles_w), np.sin(angles_w)
    best = np.full(len(angles_w), max_range)
    # walls: the beam leaves the arena's inner rectangle
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(
            dx > 0, (arena.x_max - ox) / dx, np.where(dx < 0, (arena.x_min - ox) / dx, np.inf)
        )
        ty = np.where(
            dy > 0, (arena.y_max - oy) / dy, np.where(dy < 0, (arena.y_min - oy) / dy, np.inf)
        )
    best = np.minimum(best, np.minimum(tx, ty))
    for ob in obstacles:
        cx, cy = ob.center
        if ob.shape == "cylinder":
            r = ob.size[0]
            fx, fy = ox - cx, oy - cy
            b = fx * dx + fy * dy
            c = fx * fx + fy * fy - r * r
            disc = b * b - c
            hit = disc >= 0.0
            sq = np.sqrt(np.where(hit, disc, 0.0))
            t = -b - sq
            t = np.where(t < 0.0, -b + sq, t) if c < 0.0 else t
            best = np.where(hit & (t >= 0.0) & (t < best), t, best)
        else:
            co, si = math.cos(ob.yaw), math.sin(ob.yaw)
            lx, ly = (ox - cx) * co + (oy - cy) * si, -(ox - cx) * si + (oy - cy) * co
            ldx, ldy = dx * co + dy * si, -dx * si + dy * co
            hx, hy = ob.size
            with np.errstate(divide="ignore", invalid="ignore"):
                t1x, t2x = (-hx - lx) / ldx, (hx - lx) / ldx
                t1y, t2y = (-hy - ly) / ldy, (hy - ly) / ldy
            inside_x = abs(lx) <= hx
            inside_y = abs(ly) <= hy
            tminx = np.where(ldx == 0, np.where(inside_x, -np.inf, np.inf), np.minimum(t1x, t2x))
            tmaxx = np.where(ldx == 0, np.where(inside_x, np.inf, -np.inf), np.maximum(t1x, t2x))
            tminy = np.where(ldy == 0, np.where(inside_y, -np.inf, np.inf), np.minimum(t1y, t2y))
            tmaxy = np.where(ldy == 0, np.where(inside_y, np.inf, -np.inf), np.maximum(t1y, t2y))
            t_in = np.maximum(tminx, tminy)
            t_out = np.minimum(tmaxx, tmaxy)
            t = np.where(t_in >= 0.0, t_in, t_out)
            hit = (t_in <= t_out) & (t >= 0.0)
            best = np.where(hit & (t < best), t, best)
    out: FloatArray = np.clip(best, 0.0, max_range)
    return out
