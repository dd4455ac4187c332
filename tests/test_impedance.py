"""The drone-robot impedance link (paper eq. 2) against closed-form solutions.

What these tests prove:

* the discretised link reproduces the closed-form step response of
  ``m x'' + d x' + k x = F`` from rest for under-, critically and over-damped
  parameter sets, whether the constant input comes as an explicit force
  (``f_ext_w``) or through the spring's rest point (``delta_w``, since ``k*delta``
  enters like a force);
* the state accumulates (a constant force reaches F/k), which a link that resets its
  state every step (a known pitfall of earlier public code) would not;
* a drone at constant velocity v is trailed by the steady lag ``-c_link*v/k``;
* ``set_params`` mid-motion carries ``dx`` and ``dv`` over and the output stays
  continuous;
* ``expm`` is a matrix exponential, and the inputs are validated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.impedance import ImpedanceLink, discretise, expm
from shared.params import TABLE_I, ImpedanceParams

DT = 1.0 / 48.0
T_END = 10.0

UNDER = TABLE_I["I"]  # zeta ~ 0.56
CRITICAL = ImpedanceParams(m=1.2, k=3.5, d=2.0 * math.sqrt(3.5 * 1.2), f_coeff=0.45)
OVER = ImpedanceParams(m=1.0, k=2.0, d=5.5, f_coeff=0.3)  # zeta ~ 1.94

PARAM_SETS = pytest.mark.parametrize(
    "params", [UNDER, CRITICAL, OVER], ids=["under", "critical", "over"]
)


def step_response(params: ImpedanceParams, force: float, t: np.ndarray) -> np.ndarray:
    """Closed-form x(t) of m x'' + d x' + k x = F, x(0) = x'(0) = 0."""
    m, k, d = params.m, params.k, params.d
    wn = math.sqrt(k / m)
    zeta = d / (2.0 * math.sqrt(k * m))
    x_inf = force / k
    if abs(zeta - 1.0) < 1e-12:
        return x_inf * (1.0 - np.exp(-wn * t) * (1.0 + wn * t))
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta**2)
        env = np.exp(-zeta * wn * t)
        return x_inf * (
            1.0 - env * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))
        )
    root = math.sqrt(zeta**2 - 1.0)
    r1, r2 = -wn * (zeta - root), -wn * (zeta + root)
    return x_inf * (1.0 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))


def run_link(link: ImpedanceLink, steps: int, **kwargs: np.ndarray) -> np.ndarray:
    """Step the link ``steps`` times with fixed inputs; returns dx after each step (N, 2)."""
    vel = kwargs.pop("drone_vel_w", np.zeros(2))
    return np.array([link.step(vel, **kwargs).copy() for _ in range(steps)])


def test_parameter_sets_span_the_three_damping_regimes() -> None:
    # The regimes the step-response tests claim to cover must really be those regimes.
    assert UNDER.damping_ratio < 1.0
    assert CRITICAL.damping_ratio == pytest.approx(1.0, abs=1e-12)
    assert OVER.damping_ratio > 1.0


@PARAM_SETS
def test_constant_force_matches_closed_form_step_response(params: ImpedanceParams) -> None:
    force = np.array([1.5, -0.8])  # N, a different amplitude on each axis
    link = ImpedanceLink(params, DT)
    n = int(round(T_END / DT))
    dx = run_link(link, n, f_ext_w=force)
    t = DT * np.arange(1, n + 1)
    for axis in range(2):
        exact = step_response(params, float(force[axis]), t)
        final = abs(float(force[axis])) / params.k
        assert np.max(np.abs(dx[:, axis] - exact)) <= 0.01 * final


@PARAM_SETS
def test_deflection_through_the_spring_matches_the_same_step_response(
    params: ImpedanceParams,
) -> None:
    # k * delta enters like a force: a step in delta is the step response to F = k * delta,
    # so the link settles onto the new rest point delta.
    delta = np.array([0.3, 0.25])
    link = ImpedanceLink(params, DT)
    n = int(round(T_END / DT))
    dx = run_link(link, n, delta_w=delta)
    t = DT * np.arange(1, n + 1)
    for axis in range(2):
        exact = step_response(params, params.k * float(delta[axis]), t)
        assert np.max(np.abs(dx[:, axis] - exact)) <= 0.01 * float(delta[axis])


def test_state_accumulates_to_the_static_deflection() -> None:
    # A link that reset its state each step (dx = v*dt) would stay near one step's worth;
    # the real one integrates: after 10 s of a constant force dx is F/k within 1%.
    force = np.array([2.0, 0.0])
    link = ImpedanceLink(UNDER, DT)
    dx = run_link(link, int(round(T_END / DT)), f_ext_w=force)
    final = float(force[0]) / UNDER.k
    assert dx[-1, 0] == pytest.approx(final, rel=0.01)
    assert dx[0, 0] < 0.01 * final  # the first step alone is far from it
    assert link.state.dx[0] == dx[-1, 0]


def test_two_half_steps_equal_one_full_step() -> None:
    # Exact ZOH: under a constant input, stepping dt/2 twice lands where one dt step does.
    force = np.array([1.0, -0.5])
    full = ImpedanceLink(OVER, DT)
    half = ImpedanceLink(OVER, DT / 2.0)
    for _ in range(20):
        a = full.step(np.zeros(2), f_ext_w=force)
        half.step(np.zeros(2), f_ext_w=force)
        b = half.step(np.zeros(2), f_ext_w=force)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(full.state.dv, half.state.dv, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("c_link", [1.0, 1.7])
def test_steady_lag_behind_a_drone_at_constant_velocity(c_link: float) -> None:
    v_d = np.array([0.45, -0.2])
    params = TABLE_I["III"]
    link = ImpedanceLink(params, DT, c_link=c_link)
    run_link(link, int(round(20.0 / DT)), drone_vel_w=v_d)
    np.testing.assert_allclose(link.state.dx, -c_link * v_d / params.k, atol=1e-4)
    np.testing.assert_allclose(link.state.dv, 0.0, atol=1e-4)


def test_drone_velocity_is_the_force_minus_c_link_v() -> None:
    # Without f_ext_w the force is -c_link * v_d: the two ways of stepping agree exactly.
    v_d = np.array([0.3, 0.1])
    by_vel = ImpedanceLink(UNDER, DT, c_link=1.3)
    by_force = ImpedanceLink(UNDER, DT, c_link=1.3)
    for _ in range(50):
        np.testing.assert_array_equal(
            by_vel.step(v_d), by_force.step(np.zeros(2), f_ext_w=-1.3 * v_d)
        )


def test_set_params_mid_motion_carries_the_state_and_keeps_the_output_continuous() -> None:
    link = ImpedanceLink(TABLE_I["I"], DT)
    twin = ImpedanceLink(TABLE_I["I"], DT)  # never swapped, to show the swap has effect
    v_d = np.array([0.4, 0.0])
    delta = np.array([0.0, 0.2])
    history = run_link(link, 60, drone_vel_w=v_d, delta_w=delta)  # mid-swing at 1.25 s
    run_link(twin, 60, drone_vel_w=v_d, delta_w=delta)
    dx_before, dv_before = link.state.dx.copy(), link.state.dv.copy()
    assert np.linalg.norm(dv_before) > 0.05  # really moving

    new = TABLE_I["V"]
    link.set_params(new)
    assert link.params == new
    np.testing.assert_array_equal(link.state.dx, dx_before)
    np.testing.assert_array_equal(link.state.dv, dv_before)

    step_before = float(np.linalg.norm(history[-1] - history[-2]))
    after = link.step(v_d, delta_w=delta)
    assert float(np.linalg.norm(after - dx_before)) <= 3.0 * step_before
    # The swap step is the new law applied to the carried state.
    phi, gamma = discretise(new, DT)
    u = -link.c_link * v_d + new.k * delta
    np.testing.assert_allclose(
        after, phi[0, 0] * dx_before + phi[0, 1] * dv_before + gamma[0] * u, rtol=1e-12, atol=1e-14
    )
    # ...and the new parameters do change where the link goes afterwards.
    run_link(link, 100, drone_vel_w=v_d, delta_w=delta)
    run_link(twin, 101, drone_vel_w=v_d, delta_w=delta)
    assert float(np.linalg.norm(link.state.dx - twin.state.dx)) > 1e-3


def test_set_params_with_the_same_set_changes_nothing() -> None:
    link = ImpedanceLink(UNDER, DT)
    run_link(link, 10, f_ext_w=np.array([1.0, 1.0]))
    before = (link.state.dx.copy(), link.state.dv.copy())
    link.set_params(ImpedanceParams(**UNDER.to_dict()))
    np.testing.assert_array_equal(link.state.dx, before[0])
    np.testing.assert_array_equal(link.state.dv, before[1])


def _expm_eigen(a: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eig(a)
    return np.real(v @ np.diag(np.exp(w)) @ np.linalg.inv(v))


def _expm_series(a: np.ndarray, terms: int = 60) -> np.ndarray:
    out = np.eye(2)
    term = np.eye(2)
    for n in range(1, terms):
        term = term @ a / n
        out = out + term
    return out


@pytest.mark.parametrize("seed", range(8))
def test_expm_matches_eigen_decomposition_for_random_matrices(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(scale=3.0, size=(2, 2))
    w, v = np.linalg.eig(a)
    assert np.linalg.cond(v) < 1e3  # eigen route well conditioned, so it is a fair reference
    ref = _expm_eigen(a)
    np.testing.assert_allclose(expm(a), ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))


@pytest.mark.parametrize("seed", range(8))
def test_expm_matches_a_long_taylor_series_for_small_matrices(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    a = rng.uniform(-1.0, 1.0, size=(2, 2))
    np.testing.assert_allclose(expm(a), _expm_series(a), rtol=1e-12, atol=1e-14)


def test_expm_of_a_rotation_generator_is_a_rotation() -> None:
    theta = 2.3
    a = np.array([[0.0, -theta], [theta, 0.0]])
    c, s = math.cos(theta), math.sin(theta)
    np.testing.assert_allclose(expm(a), np.array([[c, -s], [s, c]]), atol=1e-12)
    np.testing.assert_array_equal(expm(np.zeros((2, 2))), np.eye(2))


def test_discretise_gamma_is_the_integral_of_the_transition() -> None:
    # Gamma = int_0^dt expm(A s) ds B, checked by Simpson's rule on a fine grid.
    params = TABLE_I["II"]
    dt = 0.05
    phi, gamma = discretise(params, dt)
    a = np.array([[0.0, 1.0], [-params.k / params.m, -params.d / params.m]])
    b = np.array([0.0, 1.0 / params.m])
    s = np.linspace(0.0, dt, 201)
    vals = np.array([_expm_eigen(a * si) @ b for si in s])
    h = s[1] - s[0]
    simpson = (
        h
        / 3.0
        * (vals[0] + vals[-1] + 4.0 * vals[1:-1:2].sum(axis=0) + 2.0 * vals[2:-1:2].sum(axis=0))
    )
    np.testing.assert_allclose(gamma, simpson, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(phi, _expm_eigen(a * dt), rtol=1e-10)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan])
def test_discretise_rejects_non_positive_dt(dt: float) -> None:
    with pytest.raises(ValueError, match="dt"):
        discretise(UNDER, dt)
    with pytest.raises(ValueError, match="dt"):
        ImpedanceLink(UNDER, dt)


def test_link_rejects_negative_c_link() -> None:
    with pytest.raises(ValueError, match="c_link"):
        ImpedanceLink(UNDER, DT, c_link=-0.1)


@pytest.mark.parametrize("field", ["m", "k", "d"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_params_reject_non_positive_or_non_finite_m_k_d(field: str, value: float) -> None:
    values = {"m": 1.0, "k": 2.0, "d": 3.0, "f_coeff": 0.5, field: value}
    with pytest.raises(ValueError, match=f"params.{field}"):
        ImpedanceParams(**values)


@pytest.mark.parametrize("f_coeff", [-0.01, 2.01, math.nan])
def test_params_reject_f_coeff_outside_zero_two(f_coeff: float) -> None:
    with pytest.raises(ValueError, match="f_coeff"):
        ImpedanceParams(m=1.0, k=2.0, d=3.0, f_coeff=f_coeff)


@pytest.mark.parametrize("f_coeff", [0.0, 2.0])
def test_params_accept_f_coeff_at_the_bounds(f_coeff: float) -> None:
    # a slow, critically damped link: the widest deflection still swings slower than the robot
    assert ImpedanceParams(m=1.0, k=1.0, d=2.0, f_coeff=f_coeff).f_coeff == f_coeff


def test_step_gives_the_matrix_forms_bits() -> None:
    # the per-axis scalar step is the vector recursion s+ = Phi s + Gamma u, to the last bit
    rng = np.random.default_rng(7)
    params = TABLE_I["IV"]
    link = ImpedanceLink(params, 1.0 / 48.0, c_link=1.3)
    phi, gamma = discretise(params, 1.0 / 48.0)
    dx, dv = np.zeros(2), np.zeros(2)
    for i in range(500):
        v_d = rng.normal(0.0, 0.5, 2)
        delta = rng.normal(0.0, 0.2, 2) if i % 3 else None
        u = -1.3 * v_d if delta is None else -1.3 * v_d + params.k * delta
        dx, dv = (
            phi[0, 0] * dx + phi[0, 1] * dv + gamma[0] * u,
            phi[1, 0] * dx + phi[1, 1] * dv + gamma[1] * u,
        )
        out = link.step(v_d, delta)
        assert out.tolist() == dx.tolist()
        assert link.state.dv.tolist() == dv.tolist()
