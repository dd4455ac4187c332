"""The flight controller on its own, then the quadrotor flown in headless PyBullet at 240 Hz."""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from sim.physics.flight_controller import (
    GRAVITY,
    ROTOR_YAW_SIGN,
    FlightController,
    FlightControllerConfig,
    QuadrotorConfig,
)
from sim.physics.quadrotor import Quadrotor

pytestmark = pytest.mark.sim

DT = 1.0 / 240.0
QUAD = QuadrotorConfig()
LEVEL = (0.0, 0.0, 0.0, 1.0)
ZERO = (0.0, 0.0, 0.0)

Setpoint = tuple[tuple[float, float, float], tuple[float, float, float], float]


def wrench(rpm: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Collective thrust [N] and body torques [N*m] that rotor speeds [rpm] produce."""
    f = [QUAD.kf * r * r for r in rpm]
    d, c = QUAD.rotor_offset, QUAD.km / QUAD.kf
    tau_z = sum(s * c * fi for s, fi in zip(ROTOR_YAW_SIGN, f, strict=True))
    return sum(f), d * (-f[0] - f[1] + f[2] + f[3]), d * (-f[0] + f[1] + f[2] - f[3]), tau_z


# --- the pure controller ---


def test_hover_state_with_zero_error_gives_equal_rpms_carrying_the_weight() -> None:
    fc = FlightController(QUAD)
    pos = (0.3, -0.2, 1.0)
    rpm = fc.compute(DT, pos, LEVEL, ZERO, ZERO, pos, ZERO, 0.0)
    assert max(rpm) - min(rpm) < 1e-6 * QUAD.hover_rpm
    total = sum(QUAD.kf * r * r for r in rpm)
    assert total == pytest.approx(QUAD.mass * GRAVITY, rel=0.01)
    assert rpm[0] == pytest.approx(QUAD.hover_rpm, rel=1e-6)


def test_huge_errors_never_leave_the_motor_limits() -> None:
    fc = FlightController(QUAD)
    rng = np.random.default_rng(7)
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rpm = fc.compute(
            DT,
            rng.uniform(-50.0, 50.0, 3),
            q,
            rng.uniform(-30.0, 30.0, 3),
            rng.uniform(-50.0, 50.0, 3),
            rng.uniform(-50.0, 50.0, 3),
            rng.uniform(-30.0, 30.0, 3),
            float(rng.uniform(-10.0, 10.0)),
        )
        assert all(0.0 <= r <= QUAD.max_rpm for r in rpm), rpm
        assert all(math.isfinite(r) for r in rpm)


def test_mixer_delivers_the_commanded_thrust_and_torques_when_unsaturated() -> None:
    fc = FlightController(QUAD)
    quat = p.getQuaternionFromEuler((0.05, -0.03, 0.2))
    rpm = fc.compute(
        DT, (0.0, 0.0, 1.0), quat, (0.1, 0.0, 0.0), (0.2, -0.1, 0.0), (0.1, 0.05, 1.02), ZERO, 0.25
    )
    assert all(0.0 < r < QUAD.max_rpm for r in rpm)
    thrust, tx, ty, tz = wrench(rpm)
    assert thrust == pytest.approx(fc.thrust, rel=1e-9)
    assert (tx, ty, tz) == pytest.approx(fc.torque_body, rel=1e-6, abs=1e-12)
    assert fc.torque_body[2] > 0.0  # turning left towards yaw 0.25 rad from 0.2 rad


def test_thrust_has_priority_over_yaw_when_the_motors_saturate() -> None:
    fc = FlightController(QUAD, FlightControllerConfig(att_kp_yaw=1e6))
    pos = (0.0, 0.0, 1.0)
    rpm = fc.compute(DT, pos, LEVEL, ZERO, ZERO, pos, ZERO, 1.0)
    thrust, _, _, tz = wrench(rpm)
    assert any(r in (0.0, QUAD.max_rpm) for r in rpm)  # the yaw demand did saturate
    assert thrust == pytest.approx(QUAD.mass * GRAVITY, rel=1e-6)
    assert tz > 0.0
    assert tz < fc.torque_body[2]


def test_configs_reject_nonsense() -> None:
    with pytest.raises(ValueError):
        QuadrotorConfig(mass=0.0)
    with pytest.raises(ValueError):
        QuadrotorConfig(thrust_to_weight=0.9)
    with pytest.raises(ValueError):
        FlightControllerConfig(max_tilt=2.0)
    with pytest.raises(ValueError):
        FlightControllerConfig(pos_kp_xy=-1.0)
    with pytest.raises(ValueError):
        FlightController(QUAD).compute(0.0, ZERO, LEVEL, ZERO, ZERO, ZERO, ZERO, 0.0)


def test_flight_controller_imports_no_simulator() -> None:
    path = Path(__file__).resolve().parents[1] / "sim" / "physics" / "flight_controller.py"
    tree = ast.parse(path.read_text())
    roots = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    }
    roots |= {
        (node.module or "").split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
    }
    assert roots <= {"__future__", "logging", "math", "collections", "dataclasses", "numpy"}


# --- flown in PyBullet ---


@pytest.fixture
def client() -> Iterator[int]:
    cid = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
    p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
    p.setTimeStep(DT, physicsClientId=cid)
    p.loadURDF("plane.urdf", physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def fly(
    client: int,
    seconds: float,
    setpoint: Callable[[float], Setpoint],
    start: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Fly for ``seconds`` with the setpoint of time t; return times (N,) and [x y z yaw] (N, 4)."""
    quad = Quadrotor(client, start)
    steps = round(seconds / DT)
    times = DT * np.arange(1, steps + 1)
    log = np.empty((steps, 4))
    for k in range(steps):
        quad.set_target(*setpoint(k * DT))
        quad.pre_step(DT)
        p.stepSimulation(physicsClientId=client)
        s = quad.state()
        log[k, :3] = s.pos_w
        log[k, 3] = s.yaw
    return times, log


def test_body_has_the_configured_mass_inertia_and_collision_sphere(client: int) -> None:
    quad = Quadrotor(client, (1.0, 2.0, 1.5), start_yaw=0.7)
    info = p.getDynamicsInfo(quad.body_id, -1, physicsClientId=client)
    assert info[0] == pytest.approx(QUAD.mass)
    assert info[2] == pytest.approx((QUAD.ixx, QUAD.iyy, QUAD.izz))
    shape = p.getCollisionShapeData(quad.body_id, -1, physicsClientId=client)[0]
    assert shape[2] == p.GEOM_SPHERE
    assert shape[3][0] == pytest.approx(QUAD.collision_radius)
    s = quad.state()
    assert s.pos_w == pytest.approx([1.0, 2.0, 1.5])
    assert s.yaw == pytest.approx(0.7)


def test_hover_holds_its_position(client: int) -> None:
    _, log = fly(client, 5.0, lambda t: ((0.0, 0.0, 1.0), ZERO, 0.0))
    assert np.linalg.norm(log[-1, :3] - (0.0, 0.0, 1.0)) < 0.02


def test_one_metre_step_settles_fast_without_overshoot_or_altitude_loss(client: int) -> None:
    times, log = fly(client, 3.0, lambda t: ((1.0, 0.0, 1.0), ZERO, 0.0))
    x = log[:, 0]
    outside = np.flatnonzero(np.abs(x - 1.0) >= 0.05)
    settle = times[outside[-1]] if outside.size else 0.0
    assert settle < 3.0 - DT, "never stayed within 0.05 m of the target"
    assert np.linalg.norm(log[-1, :3] - (1.0, 0.0, 1.0)) < 0.05
    assert x.max() - 1.0 < 0.15
    assert np.abs(log[:, 2] - 1.0).max() < 0.1


def test_tracks_a_target_moving_at_half_a_metre_per_second(client: int) -> None:
    speed = 0.5
    times, log = fly(client, 5.0, lambda t: ((speed * t, 0.0, 1.0), (speed, 0.0, 0.0), 0.0))
    target = np.column_stack([speed * times, np.zeros_like(times), np.ones_like(times)])
    error = np.linalg.norm(log[:, :3] - target, axis=1)
    after = times >= 1.5
    assert error[after].max() < 0.05
    assert log[-1, 0] > 2.0  # it really moved


def test_turns_to_the_target_yaw(client: int) -> None:
    times, log = fly(client, 3.0, lambda t: ((0.0, 0.0, 1.0), ZERO, 0.5))
    assert abs(log[-1, 3] - 0.5) < 0.05
    assert np.abs(log[:, :3] - (0.0, 0.0, 1.0)).max() < 0.05
