"""Impedance parameters and the paper's Table I.

``params`` = ``{m, k, d, f_coeff}``: virtual mass m [kg], stiffness k [N/m],
damping d [N*s/m] of the drone-robot link (paper eq. 2) and the dimensionless
deflection coefficient ``f_coeff`` ("F" in the paper's Table I) that scales the
robot's obstacle links (paper eq. 3).

One envelope bounds them everywhere (``PARAM_BOUNDS``): the service's case database and its
answers, the bus messages that carry a set (``PerceptionParams``, ``ActiveParamsMsg``) and the
robot's own ``ImpedanceParams``. A message outside it is dropped where it enters a process,
like any malformed payload, and the robot keeps the set it has (docs/DESIGN.md, "Parameters").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

CASE_IDS: tuple[str, ...] = ("I", "II", "III", "IV", "V", "VI")
ParamsSource = Literal["default", "operator", "perception", "tuned"]


@dataclass(frozen=True)
class Bound:
    """The range a parameter may take: ``low < x`` (``low_open``) or ``low <= x``, and
    ``x <= high``; always finite."""

    low: float
    high: float
    low_open: bool = True

    def check(self, name: str, value: float) -> None:
        """Raise ``ValueError`` naming ``params.<name>`` and the range when ``value`` is out."""
        if not self.holds(value):
            raise ValueError(f"params.{name} must be {self.describe()}, got {value!r}")

    def holds(self, value: float) -> bool:
        """Whether ``value`` is a finite number (not a string or a bool) inside the range."""
        if isinstance(value, str | bytes | bool):
            return False
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False
        above = v > self.low if self.low_open else v >= self.low
        return math.isfinite(v) and above and v <= self.high

    def describe(self) -> str:
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"


# The one envelope of every parameter set, wherever it comes from. m, k and d are strictly
# positive (a link without mass, stiffness or damping is no mass-spring-damper) and bounded
# above where Table I's rows are a small fraction of the bound; f_coeff scales a deflection
# of k_impF * r_imp, so above 2 a link would push the robot twice its influence radius aside.
PARAM_BOUNDS: dict[str, Bound] = {
    # virtual mass [kg]
    "m": Bound(0.0, 50.0),
    # virtual stiffness [N/m]
    "k": Bound(0.0, 500.0),
    # virtual damping [N*s/m]
    "d": Bound(0.0, 500.0),
    # deflection coefficient [-]
    "f_coeff": Bound(0.0, 2.0, low_open=False),
}


@dataclass(frozen=True)
class Envelope:
    """What the robot can track, as limits on the drone-robot link's dynamics.

    The link's reference swings as a second-order system with natural frequency
    ``w_n = sqrt(k/m)`` [rad/s] and damping ratio ``zeta = d / (2 sqrt(k m))``. A set is inside
    the envelope when all of these hold (docs/DESIGN.md, "Parameters", gives the reasoning):

    - ``w_n <= 2 pi f_control / periods_per_cycle``: the robot's controller sees every swing
      over at least ``periods_per_cycle`` control periods (48 Hz: w_n <= 5.0 rad/s);
    - ``zeta_min <= zeta <= zeta_max``: the reference neither rings (each overshoot under 37 %
      of the last at 0.3) nor crawls (at 2 the slow pole is 0.27 w_n);
    - ``hypot(v_drone, f_coeff r_imp_max w_n g(zeta)) <= v_robot``: the fastest swing, the
      step response to the largest deflection ``f_coeff r_imp_max`` (peak speed
      ``delta w_n g(zeta)``), on top of the drone's cruise, is within the robot's top speed;
    - ``c_link v_drone / k <= trail_max``: the reference trails the drone by at most
      ``trail_max`` at cruise;
    - ``8 m / d <= settle_max_s``: the link settles within ``settle_max_s``.

    The defaults are the default robot's (a Husky: top speed 1.0 m/s, half-width 0.345 m,
    obstacle-link margin 0.3 m, short obstacles up to 0.4 m in radius, so r_imp <= 1.05 m),
    the default drone's cruise (0.45 m/s), ``c_link`` 1.0 N*s/m and 48 Hz control; a test
    keeps them equal to those modules' defaults.
    """

    # control rate [Hz]
    control_hz: float = 48.0
    # control periods per natural period, at least [-]
    periods_per_cycle: float = 60.0
    # damping ratio range [-]
    zeta_min: float = 0.3
    zeta_max: float = 2.0
    # robot top speed [m/s]
    v_robot: float = 1.0
    # drone cruise speed [m/s]
    v_drone: float = 0.45
    # largest obstacle-link influence radius [m]
    r_imp_max: float = 1.05
    # drone-robot force gain [N*s/m]
    c_link: float = 1.0
    # largest trail of the reference behind the drone at cruise [m]
    trail_max: float = 1.0
    # longest 2 % settling time 8 m / d [s]
    settle_max_s: float = 12.0

    @property
    def w_max(self) -> float:
        """The largest natural frequency [rad/s]."""
        return 2.0 * math.pi * self.control_hz / self.periods_per_cycle

    def violation(self, m: float, k: float, d: float, f_coeff: float) -> str | None:
        """Why the set ``(m, k, d, f_coeff)`` is outside the envelope, or None when inside."""
        try:
            w_n = math.sqrt(k / m)
            zeta = d / (2.0 * math.sqrt(k * m))
        except (ArithmeticError, ValueError):  # m or k m so small it rounds to zero
            return f"m = {m!r} and k = {k!r} give no natural frequency or damping ratio"
        if w_n > self.w_max:
            return f"natural frequency sqrt(k/m) = {w_n:.3g} rad/s above {self.w_max:.3g}"
        if not self.zeta_min <= zeta <= self.zeta_max:
            return (
                f"damping ratio d/(2 sqrt(km)) = {zeta:.3g} outside "
                f"[{self.zeta_min:g}, {self.zeta_max:g}]"
            )
        swing = f_coeff * self.r_imp_max * w_n * step_peak_speed(zeta)
        if math.hypot(self.v_drone, swing) > self.v_robot:
            return (
                f"the largest swing ({swing:.3g} m/s) on top of the drone's cruise exceeds the "
                f"robot's top speed {self.v_robot:g} m/s"
            )
        trail = self.c_link * self.v_drone / k
        if trail > self.trail_max:
            return f"the reference would trail the drone by {trail:.3g} m (> {self.trail_max:g})"
        settle = 8.0 * m / d
        if settle > self.settle_max_s:
            return f"settling time 8m/d = {settle:.3g} s above {self.settle_max_s:g} s"
        return None


def step_peak_speed(zeta: float) -> float:
    """The peak speed of a unit step response of ``x'' + 2 zeta w x' + w^2 x = w^2``, in units of
    ``w`` [-]: ``exp(-zeta acos(zeta) / sqrt(1 - zeta^2))`` below critical damping, ``1/e`` at
    it, and above it ``(exp(-r1 s) - exp(-r2 s)) / (r2 - r1)`` at ``s = ln(r2/r1) / (r2 - r1)``
    from the two real poles ``-w r1``, ``-w r2``."""
    if zeta < 1.0 - 1e-9:
        root = math.sqrt(1.0 - zeta * zeta)
        return math.exp(-zeta * math.acos(zeta) / root)
    if zeta <= 1.0 + 1e-9:
        return math.exp(-1.0)
    root = math.sqrt(zeta * zeta - 1.0)
    r1, r2 = zeta - root, zeta + root  # the poles' magnitudes in units of w, r1 < r2
    # x'(t) = w (e^(-w r1 t) - e^(-w r2 t)) / (r2 - r1), largest where r1 e^(-r1 s) = r2 e^(-r2 s)
    s_star = math.log(r2 / r1) / (r2 - r1)
    return (math.exp(-r1 * s_star) - math.exp(-r2 * s_star)) / (r2 - r1)


ENVELOPE = Envelope()


@dataclass(frozen=True)
class ImpedanceParams:
    """One set of impedance parameters, inside ``PARAM_BOUNDS``."""

    # virtual mass [kg]
    m: float
    # virtual stiffness [N/m]
    k: float
    # virtual damping [N*s/m]
    d: float
    # deflection force coefficient [-]
    f_coeff: float

    def __post_init__(self) -> None:
        for name, bound in PARAM_BOUNDS.items():
            bound.check(name, getattr(self, name))
        why = ENVELOPE.violation(self.m, self.k, self.d, self.f_coeff)
        if why is not None:
            raise ValueError(f"params outside the envelope: {why}")

    @property
    def damping_ratio(self) -> float:
        """zeta = d / (2 sqrt(k m)) [-]."""
        return self.d / (2.0 * math.sqrt(self.k * self.m))

    @property
    def settling_time_s(self) -> float:
        """t_s ~ 8 m / d [s], the 2% settling time 4/(zeta*omega_n) of the link."""
        return 8.0 * self.m / self.d

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


# SwarmVLM, Table I: found by the authors in simulation with the APF-led drone.
TABLE_I: dict[str, ImpedanceParams] = {
    "I": ImpedanceParams(m=1.0, k=5.0, d=2.5, f_coeff=0.68),
    "II": ImpedanceParams(m=1.5, k=3.0, d=3.5, f_coeff=0.35),
    "III": ImpedanceParams(m=1.2, k=3.5, d=3.0, f_coeff=0.45),
    "IV": ImpedanceParams(m=1.3, k=3.4, d=3.6, f_coeff=0.45),
    "V": ImpedanceParams(m=1.4, k=3.3, d=3.7, f_coeff=0.15),
    "VI": ImpedanceParams(m=1.2, k=3.8, d=4.0, f_coeff=0.65),
}


@dataclass(frozen=True)
class ActiveParams:
    """The parameter set in use, with where it came from and its version."""

    case_id: str
    params: ImpedanceParams
    source: ParamsSource = "default"
    version: int = 0

    def to_dict(self) -> dict[str, object]:
        return {
            "case_id": self.case_id,
            **self.params.to_dict(),
            "source": self.source,
            "version": self.version,
        }


def resolve_params(spec: str) -> tuple[str, ImpedanceParams]:
    """Turn a ``--params`` value (a case id of Table I, e.g. ``III``) into a set.

    Raises ``ValueError`` with the accepted values when ``spec`` names no case.
    """
    key = spec.strip().upper()
    if key.startswith("FIXED:"):
        key = key.split(":", 1)[1]
    if key not in TABLE_I:
        raise ValueError(f"unknown params {spec!r}: expected one of {', '.join(CASE_IDS)}")
    return key, TABLE_I[key]
