"""The drone's onboard flight controller: cascaded PID from a position setpoint to rotor speeds.

Pure maths on plain floats (no simulator import), so the same code can fly the PyBullet body in
``sim/physics/quadrotor.py`` and be unit-tested on its own. World frame is ENU (z up, metres, yaw
counter-clockwise from +x); the body frame is x forward, y left, z up (FLU). ``R`` is the
body-to-world rotation, so its columns are the body axes in the world frame.

Position loop (runs every call, e = error, ``_d`` = setpoint)::

    e_p   = p_d - p                                    [m]
    a_d   = Kp e_p + Ki int(e_p) dt + Kd (v_d - v)     [m/s^2]
    F_d   = m (a_d + g e_z)                            [N]   desired thrust vector, world frame

``Kd v_d`` is the velocity feed-forward and ``-Kd v`` the velocity damping. Every integrator,
here and in the attitude loop, runs on an axis only while that axis' error is inside a band
(integral separation) and is clamped (anti-windup), so a large step does not wind it up.
``F_d`` is limited to a vertical band and a maximum tilt before it is used. The collective
thrust is its projection on the current body z axis, ``T = F_d . b3``, and the desired attitude
(Mellinger & Kumar 2011) is::

    b3_d = F_d / |F_d|,  b1_c = (cos psi_d, sin psi_d, 0)
    b2_d = (b3_d x b1_c) / |b3_d x b1_c|,  b1_d = b2_d x b3_d,  R_d = [b1_d b2_d b3_d]

which fixes roll and pitch from ``F_d`` and yaw from ``psi_d``. Attitude loop (Lee, Leok &
McClamroch 2010, "Geometric tracking control of a quadrotor UAV on SE(3)", eq. 10-11, with a
zero desired body rate)::

    e_R   = 1/2 vee(R_d^T R - R^T R_d)                 [rad]   (small-angle roll, pitch, yaw error)
    alpha = -K_R e_R - K_I int(e_R) dt - K_w w         [rad/s^2]
    tau   = J alpha + w x J w                          [N*m]   body frame

The gains are per-axis natural frequencies (``K_R = wn^2``, ``K_w = 2 zeta wn``) because the
torque is scaled by the inertia ``J``. ``e_R`` is ``sin`` of the yaw error for a pure yaw
offset, so a yaw error of exactly pi gives no torque (an unstable equilibrium the drone leaves).

Mixer, 'X' layout, rotor ``i`` at ``(x_i, y_i, 0)`` in the body frame with thrust ``f_i`` along
body +z; ``d = arm / sqrt(2)`` and ``c = km / kf`` [m]::

    T     = f0 + f1 + f2 + f3
    tau_x = d (-f0 - f1 + f2 + f3)
    tau_y = d (-f0 + f1 + f2 - f3)
    tau_z = c (-f0 + f1 - f2 + f3)

Rotor order and spin (seen from above):

    ==== =========== ============== ========== ======================
    i    position    (x_i, y_i)     spin       yaw torque on the body
    ==== =========== ============== ========== ======================
    0    front-right ``(+d, -d)``   CCW        ``-km rpm^2``
    1    rear-right  ``(-d, -d)``   CW         ``+km rpm^2``
    2    rear-left   ``(-d, +d)``   CCW        ``-km rpm^2``
    3    front-left  ``(+d, +d)``   CW         ``+km rpm^2``
    ==== =========== ============== ========== ======================

When the motors saturate the mixer gives up, in order, yaw torque (limited to the headroom the
other terms leave), then collective thrust (shifted so roll and pitch fit), and only then roll
and pitch torque (scaled down together, keeping their direction): thrust has priority over yaw,
and roll and pitch over both. Rotor speeds come out in [0, max_rpm].
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

GRAVITY = 9.81  # [m/s^2]
Vec = Sequence[float] | NDArray[np.float64]
RPMs = tuple[float, float, float, float]


@dataclass(frozen=True)
class QuadrotorConfig:
    """The airframe: a Bitcraze Crazyflie 2.x in the 'X' layout by default."""

    # total mass [kg]
    mass: float = 0.027
    # distance from the centre of mass to each rotor axis [m]
    arm: float = 0.0397
    # thrust coefficient, thrust = kf * rpm^2 per rotor [N/rpm^2]
    kf: float = 3.16e-10
    # drag-torque coefficient, yaw torque = km * rpm^2 per rotor [N*m/rpm^2]
    km: float = 7.94e-12
    # maximum total thrust over weight [-]
    thrust_to_weight: float = 2.25
    # principal moments of inertia about body x, y, z [kg*m^2]
    ixx: float = 1.4e-5
    iyy: float = 1.4e-5
    izz: float = 2.17e-5
    # radius of the collision sphere [m]
    collision_radius: float = 0.06
    # first-order lag from commanded to actual rotor speed; 0 disables it [s]
    motor_time_constant: float = 0.0
    # linear aerodynamic drag, force = -linear_drag * v_w; 0 disables it [N*s/m]
    linear_drag: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass", "arm", "kf", "km", "ixx", "iyy", "izz", "collision_radius"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"quad.{name} must be a positive finite number, got {value!r}")
        if not self.thrust_to_weight > 1.0:
            raise ValueError(f"quad.thrust_to_weight must exceed 1, got {self.thrust_to_weight!r}")
        if not (self.motor_time_constant >= 0.0 and self.linear_drag >= 0.0):
            raise ValueError("quad.motor_time_constant and quad.linear_drag must be >= 0")

    @property
    def weight(self) -> float:
        """m g [N]."""
        return self.mass * GRAVITY

    @property
    def max_rpm(self) -> float:
        """Rotor speed at which the four rotors give thrust_to_weight * m g [rpm]."""
        return math.sqrt(self.thrust_to_weight * self.weight / (4.0 * self.kf))

    @property
    def hover_rpm(self) -> float:
        """Rotor speed at which the four rotors carry m g [rpm]."""
        return math.sqrt(self.weight / (4.0 * self.kf))

    @property
    def rotor_offset(self) -> float:
        """``d = arm / sqrt(2)``: |x| and |y| of each rotor in the body frame [m]."""
        return self.arm / math.sqrt(2.0)

    def rotor_positions_body(self) -> tuple[tuple[float, float, float], ...]:
        """Rotor positions (4, 3) [m; body frame], in the controller's rotor order."""
        d = self.rotor_offset
        return ((d, -d, 0.0), (-d, -d, 0.0), (-d, d, 0.0), (d, d, 0.0))


# Yaw torque sign of each rotor on the body, +1 for CW rotors (see the module docstring).
ROTOR_YAW_SIGN: tuple[float, float, float, float] = (-1.0, 1.0, -1.0, 1.0)


@dataclass(frozen=True)
class FlightControllerConfig:
    """Gains and limits of the cascaded controller, tuned for the default Crazyflie at 240 Hz."""

    # position proportional gain, horizontal / vertical [1/s^2]
    pos_kp_xy: float = 8.0
    pos_kp_z: float = 10.0
    # position integral gain, horizontal / vertical [1/s^3]
    pos_ki_xy: float = 1.0
    pos_ki_z: float = 3.0
    # velocity gain (feed-forward on v_d, damping on v), horizontal / vertical [1/s]
    pos_kd_xy: float = 5.0
    pos_kd_z: float = 6.0
    # anti-windup clamp on each integrated position error, horizontal / vertical [m*s]
    pos_i_max_xy: float = 0.2
    pos_i_max_z: float = 0.2
    # integral separation: an axis integrates only while its position error is below this [m]
    pos_i_band: float = 0.1
    # largest tilt of the desired thrust vector from vertical [rad]
    max_tilt: float = 0.5
    # vertical thrust the position loop may ask for, as a fraction of the weight m g [-]
    min_thrust_frac: float = 0.25
    # vertical thrust the position loop may ask for, as a fraction of the maximum thrust [-]
    max_thrust_frac: float = 0.9
    # attitude proportional gain, roll and pitch / yaw [1/s^2]
    att_kp_rp: float = 400.0
    att_kp_yaw: float = 36.0
    # attitude integral gain, roll and pitch / yaw [1/s^3]
    att_ki_rp: float = 100.0
    att_ki_yaw: float = 10.0
    # body-rate damping gain, roll and pitch / yaw [1/s]
    att_kd_rp: float = 32.0
    att_kd_yaw: float = 10.8
    # anti-windup clamp on each integrated attitude error, roll and pitch / yaw [rad*s]
    att_i_max_rp: float = 0.01
    att_i_max_yaw: float = 0.02
    # integral separation: an axis integrates only while its attitude error is below this [rad]
    att_i_band: float = 0.05

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"fc.{name} must be a finite number >= 0, got {value!r}")
        if not 0.0 < self.max_tilt < 0.5 * math.pi:
            raise ValueError(f"fc.max_tilt must lie in (0, pi/2), got {self.max_tilt!r}")
        if not 0.0 < self.min_thrust_frac < 1.0:
            raise ValueError("fc.min_thrust_frac must lie in (0, 1)")
        if not 0.0 < self.max_thrust_frac <= 1.0:
            raise ValueError("fc.max_thrust_frac must lie in (0, 1]")


# The default configs: frozen, so one shared instance serves as every default argument.
DEFAULT_QUAD = QuadrotorConfig()
DEFAULT_FC = FlightControllerConfig()


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class FlightController:
    """Cascaded position / attitude PID and 'X' mixer; ``compute`` maps a state to rotor RPMs."""

    def __init__(self, quad: QuadrotorConfig, cfg: FlightControllerConfig = DEFAULT_FC) -> None:
        self.quad = quad
        self.cfg = cfg
        self._m = quad.mass
        self._ixx, self._iyy, self._izz = quad.ixx, quad.iyy, quad.izz
        self._kf = quad.kf
        # per-rotor thrust limit [N] and the mixer's lever arms [m]
        self._f_max = quad.kf * quad.max_rpm**2
        self._d = quad.rotor_offset
        self._c = quad.km / quad.kf
        self._fz_min = cfg.min_thrust_frac * quad.weight
        self._fz_max = cfg.max_thrust_frac * 4.0 * self._f_max
        if self._fz_max <= quad.weight:
            raise ValueError("fc.max_thrust_frac leaves no thrust margin above the weight")
        self._tan_tilt = math.tan(cfg.max_tilt)
        self.reset()

    def reset(self) -> None:
        """Zero the integrators (call when the drone is re-spawned or the mission restarts)."""
        self._ip_x = self._ip_y = self._ip_z = 0.0
        self._ia_x = self._ia_y = self._ia_z = 0.0
        # last desired attitude, columns b1_d, b2_d, b3_d (row-major R_d) [-]
        self._r_des: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self.thrust: float = 0.0
        self.torque_body: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def desired_rpy(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [rad] (ZYX Euler) of the last desired attitude R_d."""
        r = self._r_des
        roll = math.atan2(r[7], r[8])
        pitch = math.asin(_clamp(-r[6], -1.0, 1.0))
        yaw = math.atan2(r[3], r[0])
        return roll, pitch, yaw

    def compute(
        self,
        dt: float,
        pos_w: Vec,
        quat_xyzw: Vec,
        vel_w: Vec,
        omega_body: Vec,
        target_pos_w: Vec,
        target_vel_w: Vec,
        target_yaw: float,
    ) -> RPMs:
        """Rotor speeds [rpm] (order and spin in the module docstring) for one control period.

        ``pos_w`` (3,) [m; world], ``quat_xyzw`` (4,) body-to-world, ``vel_w`` (3,) [m/s; world],
        ``omega_body`` (3,) [rad/s; body], ``target_pos_w`` (3,) [m; world], ``target_vel_w``
        (3,) [m/s; world], ``target_yaw`` [rad]; ``dt`` [s] is the time since the last call.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        cfg = self.cfg
        m = self._m

        # --- position loop -> desired thrust vector F_d [N; world] ---
        ex = float(target_pos_w[0]) - float(pos_w[0])
        ey = float(target_pos_w[1]) - float(pos_w[1])
        ez = float(target_pos_w[2]) - float(pos_w[2])
        evx = float(target_vel_w[0]) - float(vel_w[0])
        evy = float(target_vel_w[1]) - float(vel_w[1])
        evz = float(target_vel_w[2]) - float(vel_w[2])
        # integrators: separation band, then anti-windup clamp
        band = cfg.pos_i_band
        imax = cfg.pos_i_max_xy
        if -band < ex < band:
            self._ip_x = _clamp(self._ip_x + ex * dt, -imax, imax)
        if -band < ey < band:
            self._ip_y = _clamp(self._ip_y + ey * dt, -imax, imax)
        if -band < ez < band:
            self._ip_z = _clamp(self._ip_z + ez * dt, -cfg.pos_i_max_z, cfg.pos_i_max_z)
        ipx, ipy, ipz = self._ip_x, self._ip_y, self._ip_z
        fx = m * (cfg.pos_kp_xy * ex + cfg.pos_ki_xy * ipx + cfg.pos_kd_xy * evx)
        fy = m * (cfg.pos_kp_xy * ey + cfg.pos_ki_xy * ipy + cfg.pos_kd_xy * evy)
        fz = m * (cfg.pos_kp_z * ez + cfg.pos_ki_z * ipz + cfg.pos_kd_z * evz + GRAVITY)
        fz = _clamp(fz, self._fz_min, self._fz_max)
        f_xy = math.hypot(fx, fy)
        f_xy_max = fz * self._tan_tilt
        if f_xy > f_xy_max:
            s = f_xy_max / f_xy
            fx *= s
            fy *= s

        # --- current attitude R (body-to-world) from the quaternion ---
        qx, qy, qz, qw = (
            float(quat_xyzw[0]),
            float(quat_xyzw[1]),
            float(quat_xyzw[2]),
            float(quat_xyzw[3]),
        )
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qz * qw)
        r02 = 2.0 * (qx * qz + qy * qw)
        r10 = 2.0 * (qx * qy + qz * qw)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qx * qw)
        r20 = 2.0 * (qx * qz - qy * qw)
        r21 = 2.0 * (qy * qz + qx * qw)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

        # collective thrust: F_d projected on the current body z axis b3 = R[:, 2] [N]
        thrust = max(fx * r02 + fy * r12 + fz * r22, 0.0)

        # --- desired attitude R_d = [b1_d b2_d b3_d] ---
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        cy, sy = math.cos(target_yaw), math.sin(target_yaw)
        # b2_d = b3_d x b1_c, b1_c = (cy, sy, 0); b3z > 0 under the tilt limit, so it is nonzero
        b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x = b2y * b3z - b2z * b3y
        b1y = b2z * b3x - b2x * b3z
        b1z = b2x * b3y - b2y * b3x
        self._r_des = (b1x, b2x, b3x, b1y, b2y, b3y, b1z, b2z, b3z)

        # --- attitude error e_R = 1/2 vee(M - M^T), M = R_d^T R, M_ij = col_i(R_d) . col_j(R) ---
        m01 = b1x * r01 + b1y * r11 + b1z * r21
        m02 = b1x * r02 + b1y * r12 + b1z * r22
        m10 = b2x * r00 + b2y * r10 + b2z * r20
        m12 = b2x * r02 + b2y * r12 + b2z * r22
        m20 = b3x * r00 + b3y * r10 + b3z * r20
        m21 = b3x * r01 + b3y * r11 + b3z * r21
        erx = 0.5 * (m21 - m12)
        ery = 0.5 * (m02 - m20)
        erz = 0.5 * (m10 - m01)

        # --- attitude PID -> body torques [N*m] ---
        wx, wy, wz = float(omega_body[0]), float(omega_body[1]), float(omega_body[2])
        band = cfg.att_i_band
        irp = cfg.att_i_max_rp
        if -band < erx < band:
            self._ia_x = _clamp(self._ia_x + erx * dt, -irp, irp)
        if -band < ery < band:
            self._ia_y = _clamp(self._ia_y + ery * dt, -irp, irp)
        if -band < erz < band:
            iyw = cfg.att_i_max_yaw
            self._ia_z = _clamp(self._ia_z + erz * dt, -iyw, iyw)
        iax, iay, iaz = self._ia_x, self._ia_y, self._ia_z
        ax = -cfg.att_kp_rp * erx - cfg.att_ki_rp * iax - cfg.att_kd_rp * wx
        ay = -cfg.att_kp_rp * ery - cfg.att_ki_rp * iay - cfg.att_kd_rp * wy
        az = -cfg.att_kp_yaw * erz - cfg.att_ki_yaw * iaz - cfg.att_kd_yaw * wz
        jx, jy, jz = self._ixx, self._iyy, self._izz
        # tau = J alpha + w x (J w)
        tx = jx * ax + (jz - jy) * wy * wz
        ty = jy * ay + (jx - jz) * wz * wx
        tz = jz * az + (jy - jx) * wx * wy
        if not math.isfinite(thrust + tx + ty + tz):
            raise ValueError("non-finite state or setpoint given to the flight controller")
        self.thrust = thrust
        self.torque_body = (tx, ty, tz)
        return self._mix(thrust, tx, ty, tz)

    def _mix(self, thrust: float, tx: float, ty: float, tz: float) -> RPMs:
        """Invert the 'X' mixer with motor limits; see the module docstring for priorities."""
        f_max = self._f_max
        a = tx / (4.0 * self._d)
        b = ty / (4.0 * self._d)
        e = tz / (4.0 * self._c)
        # roll and pitch part of each rotor's thrust [N]; scaled down if no thrust can fit it
        d0, d1, d2, d3 = -a - b, -a + b, a + b, a - b
        lo = min(d0, d1, d2, d3)
        hi = max(d0, d1, d2, d3)
        if hi - lo > f_max:
            s = f_max / (hi - lo)
            d0, d1, d2, d3, lo, hi = d0 * s, d1 * s, d2 * s, d3 * s, lo * s, hi * s
        # collective share, shifted so every rotor stays within [0, f_max]
        base = _clamp(0.25 * thrust, -lo, f_max - hi)
        u0, u1, u2, u3 = base + d0, base + d1, base + d2, base + d3
        # yaw last: rotors 1, 3 take +e, rotors 0, 2 take -e; limit |e| to the headroom left
        if e > 0.0:
            e = min(e, f_max - u1, f_max - u3, u0, u2)
        elif e < 0.0:
            e = max(e, u1 - f_max, u3 - f_max, -u0, -u2)
        kf = self._kf
        return (
            math.sqrt(_clamp(u0 - e, 0.0, f_max) / kf),
            math.sqrt(_clamp(u1 + e, 0.0, f_max) / kf),
            math.sqrt(_clamp(u2 - e, 0.0, f_max) / kf),
            math.sqrt(_clamp(u3 + e, 0.0, f_max) / kf),
        )
