"""Which parameters are in use (docs/DESIGN.md, "Parameters"), and what a change of
them does to a moving robot: nothing jumps."""

from __future__ import annotations

import numpy as np
import pytest

from agents.robot.agent import RobotAgent, RobotAgentConfig
from agents.robot.params_policy import ParamsPolicy
from shared.geometry import Arena
from shared.params import TABLE_I, ActiveParams


def test_starts_on_the_fallback_case_with_source_default() -> None:
    policy = ParamsPolicy("III")
    assert (policy.active.case_id, policy.active.source, policy.active.version) == (
        "III",
        "default",
        0,
    )


def test_perception_is_adopted_after_the_same_confident_case_twice_in_a_row() -> None:
    policy = ParamsPolicy("III")
    assert policy.perception("II", True) is None
    changed = policy.perception("II", True)
    assert changed is not None and changed.case_id == "II" and changed.source == "perception"
    assert changed.params == TABLE_I["II"] and changed.version == 1
    assert policy.perception("II", True) is None  # already in use: no new version


def test_an_unconfident_answer_never_replaces_and_breaks_the_run() -> None:
    policy = ParamsPolicy("III")
    policy.perception("II", True)
    policy.perception("II", True)
    assert policy.perception("V", False) is None
    assert policy.perception("V", False) is None
    assert policy.active.case_id == "II"
    policy.perception("I", True)
    policy.perception("I", False)  # breaks the run of I
    assert policy.perception("I", True) is None
    assert policy.active.case_id == "II"


def test_an_operator_pin_wins_until_cleared_then_perception_takes_over() -> None:
    policy = ParamsPolicy("III", pinned="I")
    assert (policy.active.case_id, policy.active.source) == ("I", "operator")
    policy.perception("VI", True)
    assert policy.perception("VI", True) is None  # recorded, the pin stands
    assert policy.active.case_id == "I"
    cleared = policy.operator_clear()
    assert (cleared.case_id, cleared.source) == ("VI", "perception")
    policy.operator_set("v")
    assert (policy.active.case_id, policy.active.source) == ("V", "operator")
    versions = [0]
    for action in (lambda: policy.operator_set("II"), policy.operator_clear):
        versions.append(action().version)
    assert versions[1] < versions[2]


def test_clear_without_perception_returns_to_the_fallback() -> None:
    policy = ParamsPolicy("IV", pinned="I")
    back = policy.operator_clear()
    assert (back.case_id, back.source) == ("IV", "default")


def test_unknown_cases_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown params"):
        ParamsPolicy("VII")
    with pytest.raises(ValueError):
        ParamsPolicy().operator_set("X")
    assert ParamsPolicy().perception("XII", True) is None


def test_changing_parameters_mid_run_does_not_make_the_command_jump() -> None:
    """A robot following a drone that flies at 0.45 m/s; at t = 3 s its parameters go
    from case I to case V. The commanded speed and turn rate change no more across the
    swap than from one control period to the next before it."""
    cfg = RobotAgentConfig()
    dt = cfg.dt
    agent = RobotAgent(cfg, ActiveParams("I", TABLE_I["I"]), np.array([5.0, 0.0]), Arena(), [])
    pos, yaw, v_robot = np.array([-2.0, 0.0]), 0.0, 0.0
    drone = np.array([-2.0, 0.0])
    cmds = []
    for i in range(int(6.0 / dt)):
        if i == int(3.0 / dt):
            agent.set_params(ActiveParams("V", TABLE_I["V"], "operator", 1))
            swap = len(cmds)
        drone = drone + np.array([0.45 * dt, 0.0])
        c = agent.tick(
            i * dt,
            pos,
            yaw,
            np.array([v_robot * np.cos(yaw), v_robot * np.sin(yaw)]),
            drone,
            np.array([0.45, 0.0]),
        )
        v_robot = c.v
        yaw += c.omega * dt
        pos = pos + c.v * dt * np.array([np.cos(yaw), np.sin(yaw)])
        cmds.append((c.v, c.omega, *c.x_ref))
    arr = np.array(cmds)
    steps = np.abs(np.diff(arr, axis=0))
    before = steps[swap - 24 : swap - 1].max(axis=0)
    across = steps[swap - 1]
    assert np.all(across <= 2.0 * before + 1e-4), (across, before)
