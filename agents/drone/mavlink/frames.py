"""Frame conversions between the world (ENU) and a MAVLink vehicle's local frame (NED).

Pure: plain ``math``, no I/O, no pymavlink. The world is ENU (x east, y north, z up; a heading
counter-clockwise from east), the vehicle's local frame is NED (x north, y east, z down; a
heading clockwise from north), and adapters convert at the edge (docs/DESIGN.md, "Frames,
units, geometry"). The vehicle's local NED origin sits at ``origin_enu`` in the world::

    p_ned   = (y, x, -z) of (p_enu - origin_enu)      v_ned = (v_y, v_x, -v_z) of v_enu
    yaw_ned = wrap(pi/2 - yaw_enu)                    yaw_enu = wrap(pi/2 - yaw_ned)

Positions in m, velocities in m/s, angles in rad wrapped to [-pi, pi); each conversion is its
own inverse.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shared.messages import Vec3

TWO_PI = 2.0 * math.pi
ZERO3: Vec3 = (0.0, 0.0, 0.0)


def wrap_pi(angle: float) -> float:
    """``angle`` [rad] wrapped to [-pi, pi); an angle already inside comes back unchanged."""
    if -math.pi <= angle < math.pi:
        return angle
    return (angle + math.pi) % TWO_PI - math.pi


def enu_to_ned(v: Sequence[float]) -> Vec3:
    """A vector (3,) of the ENU world frame in NED: (north, east, down) = (y, x, -z)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """A vector (3,) of a NED frame in ENU: (east, north, up) = (y, x, -z)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading [rad] counter-clockwise from east -> clockwise from north, in [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu)


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading [rad] clockwise from north -> counter-clockwise from east, in [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned)


def position_enu_to_ned(p_enu: Sequence[float], origin_enu: Vec3 = ZERO3) -> Vec3:
    """A world position (3,) [m; ENU] in the vehicle's local NED frame, whose origin is at
    ``origin_enu`` [m; ENU]."""
    return enu_to_ned([p_enu[i] - origin_enu[i] for i in range(3)])


def position_ned_to_enu(p_ned: Sequence[float], origin_enu: Vec3 = ZERO3) -> Vec3:
    """A local NED position (3,) [m] in the world frame [m; ENU]."""
    e, n, u = ned_to_enu(p_ned)
    return (origin_enu[0] + e, origin_enu[1] + n, origin_enu[2] + u)
