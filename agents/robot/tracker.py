"""Reference tracking for the differential-drive robot.

The robot follows its reference point ``x_ref`` (from the impedance link) with a
PID on distance and one on heading (docs/DESIGN.md, "Control laws"):

    x_aim   = x_ref + t_look * v_lead                              look-ahead point
    e_theta = wrap(atan2(x_aim - p) - yaw)
    v       = PID_v((x_ref - p) . h) + v_ff * cos(e_theta)        clipped to +-v_max
    omega   = PID_w(e_theta)                                       clipped to +-w_max

where ``h`` is the robot's heading, ``v_lead`` the velocity of what the reference
follows (the drone), ``v_ref`` the reference's own velocity and ``v_ff`` its speed
along ``h`` (feed-forward, so a moving reference is followed without a
steady lag). The heading is chased toward a point ``t_look`` ahead of the reference:
a point only centimetres away would turn every lateral centimetre into a large
heading error, and the loop would swing. Inside
``arrive_radius`` the heading is undefined and the robot only creeps onto the point.
Wheel speeds follow the unicycle-to-differential-drive map
``w_l = (v - omega*b/2) / r``, ``w_r = (v + omega*b/2) / r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agents.robot.pid import Pid, PidGains
from shared.geometry import FloatArray, norm2, wrap_angle


@dataclass(frozen=True)
class TrackerConfig:
    # linear speed limit [m/s]
    v_max: float = 1.0
    # angular speed limit [rad/s]
    w_max: float = 1.5
    # linear acceleration limit [m/s^2]
    a_max: float = 1.5
    # distance PID [1/s, 1/s^2, -]
    distance: PidGains = field(
        default_factory=lambda: PidGains(kp=1.2, ki=0.1, kd=0.0, i_limit=0.2, u_min=-1.0, u_max=1.0)
    )
    # heading PID [1/s, 1/s^2, -]
    heading: PidGains = field(
        default_factory=lambda: PidGains(kp=4.0, ki=0.0, kd=0.3, d_filter_s=0.05)
    )
    # below this distance the heading is not chased [m]
    arrive_radius: float = 0.04
    # use the reference's velocity as feed-forward
    feedforward: bool = True
    # look-ahead time of the heading's aim point [s]
    t_look: float = 1.2
    # the aim point is at most this far ahead of the reference [m]
    look_max: float = 0.8
    # time constant of the reference-velocity filter [s]
    ref_vel_filter_s: float = 0.1
    # a reference behind the robot that moves ahead faster than this is waited for [m/s]
    wait_speed: float = 0.05
    # a point behind the robot closer than this is reached by backing up [m]
    reverse_radius: float = 0.5

    def __post_init__(self) -> None:
        if self.v_max <= 0 or self.w_max <= 0 or self.a_max <= 0:
            raise ValueError("tracker limits must be positive")


@dataclass(frozen=True)
class DiffDrive:
    # effective rolling radius [m] (Husky: 0.1651 nominal, 0.178 measured in the sim)
    wheel_radius: float = 0.178
    # effective track width [m] (Husky: 0.555 between wheel centres)
    track_width: float = 0.555

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """(left, right) wheel speeds [rad/s] for body speeds v [m/s], omega [rad/s]."""
        half = 0.5 * omega * self.track_width
        return (v - half) / self.wheel_radius, (v + half) / self.wheel_radius


class ReferenceTracker:
    def __init__(self, cfg: TrackerConfig = TrackerConfig()) -> None:
        self.cfg = cfg
        self._pid_v = Pid(cfg.distance)
        self._pid_w = Pid(cfg.heading)
        self._v_prev = 0.0
        self._ref_vel = np.zeros(2)

    @property
    def last_v(self) -> float:
        """The linear speed commanded last [m/s]."""
        return self._v_prev

    def hold(self, v: float = 0.0) -> None:
        """Forget the controllers' memory while the robot is held; next command starts
        from speed ``v``."""
        self._pid_v.reset()
        self._pid_w.reset()
        self._v_prev = v
        self._ref_vel = np.zeros(2)

    def limit(self, dt: float, v: float, v_before: float) -> float:
        """Replace the last command's speed by ``v`` [m/s] (a cap from outside the loop:
        yielding, escaping), within the acceleration limit from ``v_before``, the speed
        commanded the period before; returns the speed taken."""
        dv_max = self.cfg.a_max * dt
        v = min(max(v, v_before - dv_max), v_before + dv_max)
        self._v_prev = v
        return v

    def reset(self) -> None:
        self._pid_v.reset()
        self._pid_w.reset()
        self._v_prev = 0.0
        self._ref_vel = np.zeros(2)

    def command(
        self,
        dt: float,
        pos_w: FloatArray,
        yaw: float,
        ref_w: FloatArray,
        ref_vel_w: FloatArray,
        lead_vel_w: FloatArray | None = None,
    ) -> tuple[float, float]:
        """Body commands ``(v [m/s], omega [rad/s])`` that drive ``pos_w`` onto ``ref_w``.

        ``lead_vel_w`` (default: the reference's own velocity) sets the aim point's
        lead; the robot agent passes the drone's velocity, the direction of the route,
        so a sideways swing of the reference is not amplified into the heading.
        """
        cfg = self.cfg
        alpha = dt / (cfg.ref_vel_filter_s + dt)
        self._ref_vel = self._ref_vel + alpha * (np.asarray(ref_vel_w, dtype=float) - self._ref_vel)
        pos = np.asarray(pos_w, dtype=float)
        err = np.asarray(ref_w, dtype=float) - pos
        lead_v = self._ref_vel if lead_vel_w is None else np.asarray(lead_vel_w, dtype=float)
        lead = cfg.t_look * lead_v
        n_lead = norm2(lead)
        if n_lead > cfg.look_max:
            lead = lead * (cfg.look_max / n_lead)
        aim = err + lead
        rho = math.hypot(float(aim[0]), float(aim[1]))
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        ref_speed = float(np.dot(self._ref_vel, heading)) if cfg.feedforward else 0.0
        along = float(np.dot(err, heading))
        if rho < cfg.arrive_radius:
            e_theta = 0.0
        else:
            e_theta = wrap_angle(math.atan2(float(aim[1]), float(aim[0])) - yaw)
            if abs(e_theta) > 0.5 * math.pi and rho < cfg.reverse_radius:
                # A point just behind: back onto it instead of turning round.
                e_theta = wrap_angle(e_theta - math.pi)
        cos_e = math.cos(e_theta)
        v = self._pid_v.update(along, dt, feedforward=ref_speed * max(cos_e, 0.0))
        if along < 0.0 and ref_speed > cfg.wait_speed:
            # the reference is just behind but already moving ahead: wait, don't back up
            v = max(v, 0.0)
        v = min(max(v, -cfg.v_max), cfg.v_max)
        dv_max = cfg.a_max * dt
        v = min(max(v, self._v_prev - dv_max), self._v_prev + dv_max)
        self._v_prev = v
        w = self._pid_w.update(e_theta, dt)
        w = min(max(w, -cfg.w_max), cfg.w_max)
        return v, w
