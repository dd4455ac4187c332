"""The drone-robot virtual impedance link (SwarmVLM, eq. 2).

Per horizontal axis, the deviation ``dx`` of the robot's reference from the
drone's ground track obeys a mass-spring-damper::

    m * ddx'' + d * ddx' + k * (ddx - delta) = F_ext(t),   F_ext(t) = -c_link * v_d(t)

and the robot's reference point is ``x_ref = p_d + ddx`` (docs/DESIGN.md, "Control
laws"). ``delta`` is the sum of the obstacle deflections (eq. 3); it enters through
the spring, so links come and go as smoothly as m, k and d allow.

Symbols and units: m virtual mass [kg], k stiffness [N/m], d damping [N*s/m],
c_link force gain [N*s/m], v_d the drone's horizontal velocity [m/s].

Discretisation: exact zero-order hold. With the state ``s = (ddx, ddx')`` and
``A = [[0, 1], [-k/m, -d/m]]``, ``B = [0, 1/m]``, one step of ``dt`` is
``s+ = Phi s + Gamma u`` with ``Phi = expm(A dt)`` and ``Gamma = A^-1 (Phi - I) B``
for the input ``u = F_ext + k delta`` held over the step. The state therefore
accumulates exactly as the continuous system does; there is no reset per step
(a known pitfall of earlier public code of this family), and changing m, k, d only
recomputes ``Phi`` and ``Gamma``: the state carries over unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.geometry import FloatArray
from shared.params import ImpedanceParams


def expm(a: FloatArray, order: int = 16) -> FloatArray:
    """Matrix exponential of a small square matrix (scaling and squaring, Taylor)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1)))
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = a / (2.0**squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for n in range(1, order + 1):
        term = term @ scaled / n
        result = result + term
    for _ in range(squarings):
        result = result @ result
    out: FloatArray = result
    return out


def discretise(params: ImpedanceParams, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH matrices ``(Phi (2,2), Gamma (2,))`` of the link for a step ``dt`` [s]."""
    if not dt > 0.0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    a = np.array([[0.0, 1.0], [-params.k / params.m, -params.d / params.m]])
    b = np.array([0.0, 1.0 / params.m])
    phi = expm(a * dt)
    gamma: FloatArray = np.linalg.solve(a, (phi - np.eye(2)) @ b)
    return phi, gamma


@dataclass
class LinkState:
    """Deviation ``dx`` [m, world, (2,)] and its rate ``dv`` [m/s, world, (2,)]."""

    dx: FloatArray
    dv: FloatArray


class ImpedanceLink:
    """Two independent mass-spring-dampers, one per horizontal axis (x, y)."""

    def __init__(self, params: ImpedanceParams, dt: float, c_link: float = 1.0) -> None:
        if not c_link >= 0.0:
            raise ValueError(f"c_link must be non-negative, got {c_link!r}")
        self._dt = dt
        self.c_link = c_link
        self.state = LinkState(np.zeros(2), np.zeros(2))
        self._params = params
        self._set_matrices(discretise(params, dt))

    @property
    def params(self) -> ImpedanceParams:
        return self._params

    @property
    def dt(self) -> float:
        return self._dt

    def set_params(self, params: ImpedanceParams) -> None:
        """Adopt new m, k, d; the state (dx, dv) carries over, so nothing jumps."""
        if params == self._params:
            return
        self._params = params
        self._set_matrices(discretise(params, self._dt))

    def _set_matrices(self, matrices: tuple[FloatArray, FloatArray]) -> None:
        """Keep ``Phi`` and ``Gamma`` as the six scalars :meth:`step` multiplies by."""
        phi, gamma = matrices
        self._coeffs = (
            float(phi[0, 0]),
            float(phi[0, 1]),
            float(phi[1, 0]),
            float(phi[1, 1]),
            float(gamma[0]),
            float(gamma[1]),
        )

    def reset(self, dx: FloatArray | None = None, dv: FloatArray | None = None) -> None:
        self.state = LinkState(
            np.zeros(2) if dx is None else np.asarray(dx, dtype=float).copy(),
            np.zeros(2) if dv is None else np.asarray(dv, dtype=float).copy(),
        )

    def step(
        self,
        drone_vel_w: FloatArray,
        delta_w: FloatArray | None = None,
        f_ext_w: FloatArray | None = None,
    ) -> FloatArray:
        """Advance one step; returns the new deviation ``dx`` (2,) [m].

        ``drone_vel_w`` is v_d (2,) [m/s]; ``delta_w`` the obstacle deflection (2,) [m];
        ``f_ext_w`` overrides ``-c_link * v_d`` with an explicit force (2,) [N].
        """
        # per axis, in scalars: the same operations in the same order as the vector form
        # (f = -c_link v_d, u = f + k delta, dx+ = phi00 dx + phi01 dv + gamma0 u, ...), so
        # the same bits, without a numpy call for each
        if f_ext_w is None:
            v = np.asarray(drone_vel_w, dtype=float)
            c = -self.c_link
            ux, uy = c * float(v[0]), c * float(v[1])
        else:
            f = np.asarray(f_ext_w, dtype=float)
            ux, uy = float(f[0]), float(f[1])
        if delta_w is not None:
            k = self._params.k
            ux, uy = ux + k * float(delta_w[0]), uy + k * float(delta_w[1])
        p00, p01, p10, p11, g0, g1 = self._coeffs
        dx, dv = self.state.dx, self.state.dv
        x0, x1, v0, v1 = float(dx[0]), float(dx[1]), float(dv[0]), float(dv[1])
        new_dx = np.array((p00 * x0 + p01 * v0 + g0 * ux, p00 * x1 + p01 * v1 + g0 * uy))
        new_dv = np.array((p10 * x0 + p11 * v0 + g1 * ux, p10 * x1 + p11 * v1 + g1 * uy))
        self.state = LinkState(new_dx, new_dv)
        out: FloatArray = new_dx
        return out
