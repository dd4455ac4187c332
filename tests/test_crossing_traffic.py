"""Crossing traffic: the registration of an obstacle's returns, the motion test it gives, the
space-time speed plan along the route, and the still returns the safety layer is left with
(docs/DESIGN.md, "Moving obstacles").

What these tests prove:

* a face's returns shifted by ``s`` register to ``s`` (exactly without noise, within the
  stated deviation with it); a face sliding along itself is constrained across it only, and
  says so in its covariance; returns beyond the old ends (surface the robot had not seen) do
  not read as a shift; too few returns give no answer;
* a box driven across its face is called moving within ``baseline + persist`` scans, several
  times sooner than the centre's test alone, and a still box whose visible face grows and
  shrinks as the robot drives by is never called moving;
* ``travel`` is the closed form of a speed ramp; with no mover in the way the plan keeps the
  tracker's speed; a mover crossing ahead makes it take the fastest clear speed below it;
  a mover coming at a stopped robot from behind makes it go ahead; one coming at its nose
  makes it back off, unless something stands behind it;
* the robot agent checks a moving track's returns only where they will be, not also as
  still ones: following a cart that drives away ahead does not trip the safety layer.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.obstacle_links import ObstacleLinkConfig
from agents.robot.obstacle_tracks import Cluster, ObstacleTracker, Track, TrackFilterConfig
from agents.robot.scan_registration import register
from agents.robot.speed_plan import SpeedPlanConfig, SpeedPlanner, travel
from shared.geometry import Footprint

FP = Footprint()
DT = 1.0 / 12.0
ROUTE = np.array([[-5.0, 0.0], [10.0, 0.0]])


def face(x0: float, y0: float, x1: float, y1: float, n: int) -> np.ndarray:
    """``n`` returns along a straight face, in beam order."""
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


def corner(cx: float, cy: float, half: float, n: int = 6) -> np.ndarray:
    """The returns of a square box's two faces seen from its lower left (south-west)."""
    west = face(cx - half, cy + half, cx - half, cy - half, n)
    south = face(cx - half, cy - half, cx + half, cy - half, n)[1:]
    return np.vstack([west, south])


# --- registration ---------------------------------------------------------------------------


def test_a_shifted_corner_registers_to_its_shift() -> None:
    old = corner(2.0, 1.0, 0.25)
    s = np.array([0.04, -0.03])
    reg = register(old, old + s, gate_m=0.3, sigma_m=0.015)
    assert reg is not None
    np.testing.assert_allclose(reg.shift, s, atol=1e-6)
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(200):
        noisy = old + s + rng.normal(0.0, 0.01, old.shape)
        got = register(old + rng.normal(0.0, 0.01, old.shape), noisy, 0.3, 0.015)
        assert got is not None
        errs.append(np.linalg.norm(got.shift - s) / math.sqrt(np.trace(got.cov)))
    # the stated deviation is honest: the error is within about it, rarely 3 times it
    assert np.median(errs) < 1.5 and np.mean(np.array(errs) > 3.0) < 0.05


def test_a_face_sliding_along_itself_is_only_constrained_across_it() -> None:
    old = face(2.0, -0.3, 2.0, 0.3, 9)  # a face across the x axis, seen from the origin
    reg = register(old, old + np.array([0.05, 0.0]), gate_m=0.3, sigma_m=0.015)
    assert reg is not None
    assert reg.shift[0] == pytest.approx(0.05, abs=1e-6)
    sd_across, sd_along = math.sqrt(reg.cov[0, 0]), math.sqrt(reg.cov[1, 1])
    assert sd_along > 20 * sd_across


def test_surface_newly_seen_is_no_shift_and_too_few_returns_no_answer() -> None:
    old = face(2.0, -0.2, 2.0, 0.2, 5)
    grown = face(2.0, -0.3, 2.0, 0.3, 9)  # the same face, more of it in view
    reg = register(old, grown, gate_m=0.3, sigma_m=0.015)
    assert reg is not None
    assert np.linalg.norm(reg.shift) < 1e-6
    assert register(old, grown[:2], gate_m=0.3, sigma_m=0.015) is None
    assert register(old[:1], grown, gate_m=0.3, sigma_m=0.015) is None


# --- the motion test ----------------------------------------------------------------------------


def _first_moving(cfg: TrackFilterConfig, clusters: list[Cluster]) -> int | None:
    tracker = ObstacleTracker(ObstacleLinkConfig(), cfg)
    for i, c in enumerate(clusters):
        (tr,) = tracker.update(i * DT, [c])
        if tr.moving:
            return i
    return None


def test_a_box_driven_across_its_face_is_moving_within_baseline_and_persist_scans() -> None:
    v = np.array([0.0, -0.4])  # toward the robot, which sees its south face
    clusters = []
    for i in range(60):
        c = np.array([2.0, 1.5]) + v * i * DT
        pts = face(c[0] - 0.25, c[1] - 0.25, c[0] + 0.25, c[1] - 0.25, 8)
        clusters.append(Cluster(c, 0.3, pts))
    cfg = TrackFilterConfig()
    first = _first_moving(cfg, clusters)
    assert first is not None and first <= cfg.baseline_scans + cfg.persist
    centre_only = _first_moving(TrackFilterConfig(registration=False), clusters)
    assert centre_only is None or centre_only >= 2 * first
    tracker = ObstacleTracker(ObstacleLinkConfig(), cfg)
    for i, c in enumerate(clusters):
        (tr,) = tracker.update(i * DT, [c])
    np.testing.assert_allclose(tr.velocity, v, atol=0.05)


@pytest.mark.parametrize("seed", range(3))
def test_a_still_box_seen_from_a_passing_robot_is_never_moving(seed: int) -> None:
    # the robot drives by: the visible part of the box's faces grows and shrinks and the
    # returns are noisy, but the surface stays where it is
    rng = np.random.default_rng(seed)
    tracker = ObstacleTracker(ObstacleLinkConfig(), TrackFilterConfig())
    ever = False
    for i in range(120):
        n = 4 + int(3 + 3 * math.sin(i / 9.0))
        pts = corner(2.0, 1.0, 0.25, n) + rng.normal(0.0, 0.01, (2 * n - 1, 2))
        (tr,) = tracker.update(i * DT, [Cluster(pts.mean(axis=0), 0.3, pts)])
        ever = ever or tr.moving
    assert not ever


# --- the speed plan ---------------------------------------------------------------------------


def test_travel_is_the_closed_form_of_a_speed_ramp() -> None:
    taus = np.array([0.0, 0.25, 0.5, 1.0, 2.0])
    (got,) = travel(0.2, np.array([1.0]), taus, 1.6)
    # 0.2 -> 1.0 at 1.6 m/s^2 takes 0.5 s, then 1.0 m/s
    want = [0.0, 0.2 * 0.25 + 0.8 * 0.25**2, 0.2 * 0.5 + 0.8 * 0.25, 0.3 + 0.5, 0.3 + 1.5]
    np.testing.assert_allclose(got, want, atol=1e-12)


def _mover(x: float, y: float, vx: float, vy: float, r: float, planner: SpeedPlanner):
    tr = Track(0, np.array([x, y]), r, np.array([vx, vy]), 0.0)
    return r, tr.center[None, :] + planner.taus[:, None] * tr.velocity[None, :]


def test_the_plan_keeps_the_trackers_speed_when_nothing_is_in_the_way() -> None:
    planner = SpeedPlanner(SpeedPlanConfig(), FP)
    pos = np.array([0.0, 0.0])
    assert planner.choose(ROUTE, pos, 0.5, 0.5, []) is None
    far = _mover(3.0, 4.0, 0.5, 0.0, 0.3, planner)  # beside the route, going along it
    assert planner.choose(ROUTE, pos, 0.5, 0.5, [far]) is None


def test_a_mover_crossing_ahead_makes_the_robot_take_the_fastest_clear_speed_below() -> None:
    cfg = SpeedPlanConfig()
    planner = SpeedPlanner(cfg, FP)
    pos = np.array([0.0, 0.0])
    # a cart 1.5 m to the right of the route, 2 m ahead, crossing at 0.5 m/s
    cart = _mover(2.0, -1.5, 0.0, 0.5, 0.3, planner)
    choice = planner.choose(ROUTE, pos, 0.5, 0.5, [cart])
    assert choice is not None and choice.kind == "yield" and choice.speed < 0.5
    speeds = np.array(cfg.speeds)
    margins = planner.margins(ROUTE, pos, 0.5, speeds, [cart])
    assert margins[list(speeds).index(choice.speed)] >= 0.0
    faster_slower = [m for s, m in zip(speeds, margins, strict=True) if choice.speed < s < 0.5]
    assert all(m < 0.0 for m in faster_slower)


def test_a_mover_at_a_stopped_robots_tail_sends_it_ahead_one_at_its_nose_back() -> None:
    planner = SpeedPlanner(SpeedPlanConfig(), FP)
    pos = np.array([0.0, 0.0])
    behind = _mover(-0.2, -1.3, 0.0, 0.6, 0.25, planner)  # will cross the robot's rear
    choice = planner.choose(ROUTE, pos, 0.0, 0.0, [behind])
    assert choice is not None and choice.speed > 0.0
    head_on = _mover(2.2, 0.0, -0.6, 0.0, 0.25, planner)  # driving along the route at it
    choice = planner.choose(ROUTE, pos, 0.0, 0.0, [head_on])
    assert choice is not None and choice.speed < 0.0
    # with a wall of still returns just behind the robot, backing off is no option
    wall = face(-FP.half_length - 0.15, -1.0, -FP.half_length - 0.15, 1.0, 21)
    choice = planner.choose(ROUTE, pos, 0.0, 0.0, [head_on], yaw=0.0, still=wall)
    assert choice is None or choice.speed >= 0.0


# --- the robot agent ---------------------------------------------------------------------------


def test_following_a_cart_that_drives_away_does_not_trip_the_safety_layer() -> None:
    from agents.robot.agent import RobotAgent, RobotAgentConfig
    from shared.geometry import Arena
    from shared.params import TABLE_I, ActiveParams

    agent = RobotAgent(
        RobotAgentConfig(),
        ActiveParams("I", TABLE_I["I"], "default", 1),
        np.array([8.0, 0.0]),
        Arena(-10.0, 10.0, -10.0, 10.0),
        [],
    )
    # its rear face 0.1 m beyond the robot's nose
    nose = FP.half_length + 0.1
    cart = Track(0, np.array([nose + 0.3, 0.0]), 0.3, np.array([0.6, 0.0]), 0.0)
    cart.moving = True
    cart.points = face(nose, -0.25, nose, 0.25, 6)
    agent._points = cart.points.copy()
    agent._moving = agent._moving_points([cart])
    agent._movers = [cart]
    agent._still = agent._still_points([cart])
    assert len(agent._still) == 0  # the cart's returns are all its own
    # the robot at 0.5 m/s behind a cart driving away at 0.6 m/s: nothing to do
    still = agent._points if agent._moving is None else agent._still
    _, _, intervened = agent.safety.filter(np.zeros(2), 0.0, 0.5, 0.0, still, agent._moving)
    assert not intervened
    # the same returns taken as still as well would have been refused
    _, _, intervened = agent.safety.filter(np.zeros(2), 0.0, 0.5, 0.0, agent._points, agent._moving)
    assert intervened
