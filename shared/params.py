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
        """Whether ``value`` is a finite number inside the range."""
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
