"""Planar geometry shared by the control laws and the world.

Everything here is in the world frame (ENU, metres, radians, yaw counter-clockwise
from +x) and numpy-only. Points are arrays of shape ``(2,)`` or ``(N, 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ObstacleKind = Literal["tall", "short"]
ShapeName = Literal["box", "cylinder"]


def norm2(v: FloatArray) -> float:
    """Length of a 2-D (or longer: first two components) vector; cheaper than
    ``np.linalg.norm`` for one small vector in a control loop."""
    return math.hypot(float(v[0]), float(v[1]))


def row_norms(v: FloatArray) -> FloatArray:
    """Lengths of the rows of ``v`` (N, D): ``np.linalg.norm(v, axis=1)`` to the last bit (the
    same squares, sum and root), without its Python-level dispatch."""
    out: FloatArray = np.sqrt(np.add.reduce(v * v, axis=1))
    return out


def wrap_angle(a: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rot2(yaw: float) -> FloatArray:
    """2-D rotation matrix, shape (2, 2), body to world."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Footprint:
    """The ground robot's rectangular footprint (Husky by default: its URDF's collision
    shapes span 1.01 m by 0.69 m, wheels included)."""

    # length along the body x axis [m]
    length: float = 1.01
    # width along the body y axis [m]
    width: float = 0.69

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0):
            raise ValueError("footprint length and width must be positive")

    @property
    def half_width(self) -> float:
        return 0.5 * self.width

    @property
    def half_length(self) -> float:
        return 0.5 * self.length

    @property
    def half_diagonal(self) -> float:
        return 0.5 * math.hypot(self.length, self.width)


def rect_distance(
    points_w: FloatArray, center_w: FloatArray, yaw: float, half_extents: FloatArray
) -> FloatArray:
    """Signed distance [m] from points (N, 2) to an oriented rectangle's boundary.

    Negative inside. ``half_extents`` is (2,) along the rectangle's own axes.
    """
    pts = np.atleast_2d(points_w) - center_w
    c, s = math.cos(yaw), math.sin(yaw)
    local_x = pts[:, 0] * c + pts[:, 1] * s
    local_y = -pts[:, 0] * s + pts[:, 1] * c
    qx = np.abs(local_x) - half_extents[0]
    qy = np.abs(local_y) - half_extents[1]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    result: FloatArray = outside + inside
    return result


@dataclass(frozen=True)
class Obstacle2D:
    """An obstacle's footprint on the floor, with its height.

    ``shape`` is ``box`` (half extents ``size`` = (hx, hy), rotated by ``yaw``) or
    ``cylinder`` (radius ``size[0]``).
    """

    name: str
    kind: ObstacleKind
    shape: ShapeName
    center: tuple[float, float]
    size: tuple[float, float]
    height: float
    yaw: float = 0.0

    @property
    def center_w(self) -> FloatArray:
        return np.array(self.center, dtype=float)

    @property
    def radius(self) -> float:
        """Radius [m] of the smallest circle about the centre that holds the footprint."""
        if self.shape == "cylinder":
            return float(self.size[0])
        return float(math.hypot(*self.size))

    def distance(self, points_w: FloatArray) -> FloatArray:
        """Signed distance [m] from points (N, 2) to the footprint's boundary."""
        pts = np.atleast_2d(np.asarray(points_w, dtype=float))
        if self.shape == "cylinder":
            d: FloatArray = np.linalg.norm(pts - self.center_w, axis=1) - self.size[0]
            return d
        return rect_distance(pts, self.center_w, self.yaw, np.array(self.size, dtype=float))

    def normal(self, point_w: FloatArray, eps: float = 1e-4) -> FloatArray:
        """Outward unit normal (2,) of the distance field at a point (numerical gradient)."""
        p = np.asarray(point_w, dtype=float)
        probe = np.array([p + [eps, 0], p - [eps, 0], p + [0, eps], p - [0, eps]])
        d = self.distance(probe)
        g = np.array([d[0] - d[1], d[2] - d[3]])
        n = float(np.linalg.norm(g))
        if n < 1e-12:
            away = p - self.center_w
            na = float(np.linalg.norm(away))
            return away / na if na > 1e-12 else np.array([1.0, 0.0])
        result: FloatArray = g / n
        return result

    def distance_normal(self, x: float, y: float) -> tuple[float, float, float]:
        """Signed distance [m] from the point (x, y) to the boundary, and the outward
        unit normal (nx, ny) there; scalar maths, for the planner's inner loop."""
        cx, cy = self.center
        dx, dy = x - cx, y - cy
        if self.shape == "cylinder":
            r = math.hypot(dx, dy)
            if r < 1e-12:
                return -self.size[0], 1.0, 0.0
            return r - self.size[0], dx / r, dy / r
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx, ly = dx * c + dy * s, -dx * s + dy * c
        qx, qy = abs(lx) - self.size[0], abs(ly) - self.size[1]
        sx, sy = (1.0 if lx >= 0 else -1.0), (1.0 if ly >= 0 else -1.0)
        if qx > 0.0 or qy > 0.0:
            ox, oy = max(qx, 0.0), max(qy, 0.0)
            d = math.hypot(ox, oy)
            nx_l, ny_l = sx * ox / d, sy * oy / d
        elif qx > qy:
            d, nx_l, ny_l = qx, sx, 0.0
        else:
            d, nx_l, ny_l = qy, 0.0, sy
        return d, nx_l * c - ny_l * s, nx_l * s + ny_l * c

    def segment_distance(self, ax: float, ay: float, bx: float, by: float) -> float:
        """Smallest distance [m] from the segment a-b to the footprint (0 if they meet)."""
        cx, cy = self.center
        if self.shape == "cylinder":
            return max(_point_segment(cx, cy, ax, ay, bx, by) - self.size[0], 0.0)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.size
        # the segment in the box's frame
        pax, pay = (ax - cx) * c + (ay - cy) * s, -(ax - cx) * s + (ay - cy) * c
        pbx, pby = (bx - cx) * c + (by - cy) * s, -(bx - cx) * s + (by - cy) * c
        if _segment_hits_box(pax, pay, pbx, pby, hx, hy):
            return 0.0
        best = min(_point_box(pax, pay, hx, hy), _point_box(pbx, pby, hx, hy))
        for kx, ky in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)):
            best = min(best, _point_segment(kx, ky, pax, pay, pbx, pby))
        return best

    def moved_to(self, center: tuple[float, float]) -> Obstacle2D:
        return Obstacle2D(
            self.name, self.kind, self.shape, center, self.size, self.height, self.yaw
        )


def _point_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    abx, aby = bx - ax, by - ay
    den = abx * abx + aby * aby
    t = 0.0 if den <= 0.0 else min(max(((px - ax) * abx + (py - ay) * aby) / den, 0.0), 1.0)
    return math.hypot(px - ax - t * abx, py - ay - t * aby)


def _point_box(px: float, py: float, hx: float, hy: float) -> float:
    return math.hypot(max(abs(px) - hx, 0.0), max(abs(py) - hy, 0.0))


def _segment_hits_box(ax: float, ay: float, bx: float, by: float, hx: float, hy: float) -> bool:
    """Liang-Barsky clipping of a segment against an axis-aligned box at the origin."""
    t0, t1 = 0.0, 1.0
    dx, dy = bx - ax, by - ay
    for p_, q_ in ((-dx, ax + hx), (dx, hx - ax), (-dy, ay + hy), (dy, hy - ay)):
        if p_ == 0.0:
            if q_ < 0.0:
                return False
            continue
        r = q_ / p_
        if p_ < 0.0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return False
    return True


@dataclass(frozen=True)
class Arena:
    """The walled floor: an axis-aligned rectangle of inner bounds [m]."""

    x_min: float = -4.5
    x_max: float = 4.5
    y_min: float = -3.25
    y_max: float = 3.25

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise ValueError("arena bounds must have x_max > x_min and y_max > y_min")

    def wall_distance(self, points_w: FloatArray) -> FloatArray:
        """Distance [m] from points (N, 2) inside the arena to the nearest wall."""
        pts = np.atleast_2d(points_w)
        d: FloatArray = np.minimum.reduce(
            [
                pts[:, 0] - self.x_min,
                self.x_max - pts[:, 0],
                pts[:, 1] - self.y_min,
                self.y_max - pts[:, 1],
            ]
        )
        return d

    def contains(self, point_w: FloatArray, margin: float = 0.0) -> bool:
        return bool(self.wall_distance(np.asarray(point_w, dtype=float))[0] >= margin)
