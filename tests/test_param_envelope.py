"""The parameter envelope (shared.params.ENVELOPE): what it admits, what it refuses and why,
its closed form against a numerical step response, and its constants against the defaults of
the modules they come from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.drone.apf import ApfConfig
from agents.robot.agent import RobotAgentConfig
from agents.robot.obstacle_links import ObstacleLinkConfig
from agents.robot.tracker import TrackerConfig
from shared.geometry import Footprint
from shared.messages import ActiveParamsMsg, PerceptionParams
from shared.params import ENVELOPE, PARAM_BOUNDS, TABLE_I, ImpedanceParams, step_peak_speed
from sim.physics.world_config import WorldConfig

# the attacks: a set that passes the box bounds but that no robot could follow
OUTSIDE = [
    {"m": 1e-3, "k": 400.0, "d": 1.0, "f_coeff": 0.45},  # w_n 632 rad/s
    {"m": 1.0, "k": 5.0, "d": 0.45, "f_coeff": 0.45},  # zeta 0.1: rings
    {"m": 1.0, "k": 0.5, "d": 40.0, "f_coeff": 0.45},  # zeta 28: crawls
    {"m": 0.1, "k": 10.0, "d": 0.6, "f_coeff": 0.05},  # w_n 10 rad/s: too fast to follow
    {"m": 1.0, "k": 5.0, "d": 2.5, "f_coeff": 1.5},  # swings faster than the robot drives
    {"m": 1.0, "k": 0.2, "d": 1.0, "f_coeff": 0.45},  # trails the drone by 2.25 m
    {"m": 40.0, "k": 40.0, "d": 20.0, "f_coeff": 0.45},  # settles in 16 s
    {"m": 1e-300, "k": 1e-300, "d": 1.0, "f_coeff": 0.45},  # k m rounds to zero
]


@pytest.mark.parametrize("case_id", sorted(TABLE_I))
def test_every_row_of_table_i_is_inside(case_id: str) -> None:
    p = TABLE_I[case_id]
    assert ENVELOPE.violation(p.m, p.k, p.d, p.f_coeff) is None


@pytest.mark.parametrize("values", OUTSIDE)
def test_sets_outside_are_refused_everywhere_with_the_reason(values: dict[str, float]) -> None:
    why = ENVELOPE.violation(**values)
    assert why is not None
    with pytest.raises(ValueError, match="outside the envelope"):
        ImpedanceParams(**values)
    with pytest.raises(ValueError, match="outside the envelope"):
        PerceptionParams(t=0.0, case_id="I", confident=True, distance=0.1, **values)
    with pytest.raises(ValueError, match="outside the envelope"):
        ActiveParamsMsg(t=0.0, case_id="I", source="perception", version=1, **values)


def test_the_box_bounds_come_first_and_name_the_field() -> None:
    with pytest.raises(ValueError, match=r"params\.k must be in \(0, 500\]"):
        ImpedanceParams(m=1e-9, k=1e9, d=1e-9, f_coeff=0.45)
    assert PARAM_BOUNDS["f_coeff"].holds(0.0) and not PARAM_BOUNDS["m"].holds(0.0)
    assert not PARAM_BOUNDS["m"].holds(float("nan")) and not PARAM_BOUNDS["d"].holds("1")  # type: ignore[arg-type]


@pytest.mark.parametrize("zeta", [0.05, 0.3, 0.56, 0.9, 0.999, 1.0, 1.001, 1.5, 4.0, 10.0])
def test_peak_speed_of_a_step_matches_the_response_itself(zeta: float) -> None:
    """The closed form against the step response's own derivative, sampled finely."""
    t = np.linspace(0.0, 80.0, 800_001)
    if zeta < 1.0:
        wd = math.sqrt(1.0 - zeta * zeta)
        v = np.exp(-zeta * t) * np.sin(wd * t) / wd
    elif zeta == 1.0:
        v = t * np.exp(-t)
    else:
        r = math.sqrt(zeta * zeta - 1.0)
        r1, r2 = zeta - r, zeta + r
        v = (np.exp(-r1 * t) - np.exp(-r2 * t)) / (r2 - r1)
    assert step_peak_speed(zeta) == pytest.approx(float(v.max()), rel=1e-5)


def test_the_envelope_speaks_for_the_default_robot_drone_and_rate() -> None:
    """Its constants are the defaults of the modules they describe, so they cannot drift."""
    robot = RobotAgentConfig()
    fp = Footprint()
    links = ObstacleLinkConfig()
    assert ENVELOPE.control_hz == WorldConfig().control_hz
    assert ENVELOPE.v_robot == TrackerConfig().v_max
    assert ENVELOPE.v_drone == ApfConfig().v_max
    assert ENVELOPE.c_link == robot.c_link
    # r_imp = r_o + half-width + margin, with short obstacles up to 0.4 m in radius
    assert ENVELOPE.r_imp_max == pytest.approx(0.4 + fp.width / 2 + links.margin, abs=0.01)
    assert ENVELOPE.w_max == pytest.approx(2 * math.pi * 48 / 60)
