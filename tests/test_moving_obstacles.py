"""Moving obstacles: the track filter, the prediction, yielding, escaping, and the safety
layer's time-aligned check (docs/DESIGN.md, "Moving obstacles").

What these tests prove:

* the constant-velocity Kalman filter converges to a mover's velocity, calls it moving only
  after ``persist`` agreeing scans, and calls a still obstacle whose measured centre jitters
  by the measurement noise moving on at most 2% of scans; ``predict`` extrapolates a mover
  and holds a still one;
* a mover that will cross the route ahead is a conflict with the stretch and the times its
  prediction occupies; the speed cap is the closed form ``d_stop / (tau_out + margin)``,
  bounded by the braking distance; a robot that is through before the mover arrives, or a
  mover gone before the robot gets there, sets no cap;
* a mover predicted onto a slow robot makes it back off or go ahead, whichever keeps it
  farther; nothing near, no escape;
* the safety layer checks a moving point where it will be at each rollout time: a mover
  that will cross in front is refused, one driving away is not, and the same points taken
  as still would be refused;
* the robot agent, on a straight route with a cart crossing ahead, waits for it and then
  goes on, and never touches it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.obstacle_links import ObstacleLinkConfig
from agents.robot.obstacle_tracks import (
    Cluster,
    ObstacleTracker,
    Track,
    TrackFilterConfig,
)
from agents.robot.safety import SafetyConfig, SafetyLayer
from agents.robot.yielding import Conflict, YieldConfig, Yielder
from shared.geometry import Footprint

FP = Footprint()
LINKS = ObstacleLinkConfig()
ROUTE = np.array([[-5.0, 0.0], [10.0, 0.0]])
DT = 1.0 / 12.0


def moving_track(x: float, y: float, vx: float, vy: float, r: float = 0.25) -> Track:
    tr = Track(0, np.array([x, y]), r, np.array([vx, vy]), 0.0)
    tr.moving = True
    tr.points = np.array([[x, y]])
    return tr


# --- the filter ---------------------------------------------------------------------------


def test_the_filter_finds_a_movers_velocity_and_calls_it_moving_after_persist_scans() -> None:
    cfg = TrackFilterConfig()
    tracker = ObstacleTracker(LINKS, cfg)
    v = np.array([0.4, -0.2])
    flags = []
    for i in range(30):
        c = np.array([1.0, 1.0]) + v * i * DT
        (tr,) = tracker.update(i * DT, [Cluster(c, 0.2, c[None, :])])
        flags.append(tr.moving)
    np.testing.assert_allclose(tr.velocity, v, atol=0.02)
    first = flags.index(True)
    assert first >= cfg.min_updates - 1 + cfg.persist - 1
    assert all(flags[first:])
    np.testing.assert_allclose(tr.predict(tr.last_seen + 2.0), tr.center + 2.0 * tr.velocity)


@pytest.mark.parametrize("seed", range(5))
def test_a_still_obstacle_with_measurement_jitter_is_rarely_called_moving(seed: int) -> None:
    # white noise of the filter's own sigma_meas: after the first second, at most 2% of the
    # scans of a still obstacle read as moving (the chi-square tail of the speed test)
    cfg = TrackFilterConfig()
    tracker = ObstacleTracker(LINKS, cfg)
    rng = np.random.default_rng(seed)
    flagged = 0
    for i in range(1200):
        c = np.array([2.0, -1.0]) + rng.normal(0.0, cfg.sigma_meas, 2)
        (tr,) = tracker.update(i * DT, [Cluster(c, 0.2, c[None, :])])
        flagged += i >= 12 and tr.moving
    assert flagged <= 0.02 * (1200 - 12)
    tr.moving = False
    np.testing.assert_allclose(tr.predict(tr.last_seen + 3.0), tr.center)
    np.testing.assert_array_equal(tr.motion(), [0.0, 0.0])


def test_a_mover_that_stops_is_still_again_after_persist_still_scans() -> None:
    cfg = TrackFilterConfig()
    tracker = ObstacleTracker(LINKS, cfg)
    c = np.array([0.0, 0.0])
    for i in range(30):
        c = c + np.array([0.5, 0.0]) * DT
        (tr,) = tracker.update(i * DT, [Cluster(c.copy(), 0.2, c[None, :])])
    assert tr.moving
    for i in range(30, 90):
        (tr,) = tracker.update(i * DT, [Cluster(c.copy(), 0.2, c[None, :])])
    assert not tr.moving


# --- yielding -------------------------------------------------------------------------------


def test_a_crossing_mover_is_a_conflict_and_the_cap_is_the_closed_form() -> None:
    cfg = YieldConfig()
    y = Yielder(cfg, FP)
    # a cart 2 m to the right of the route, 3 m ahead, crossing leftward at 0.5 m/s
    cart = moving_track(3.0, -2.0, 0.0, 0.5)
    (c,) = y.conflicts_on(0.0, ROUTE, 5.0, [cart])
    half = cart.radius + FP.half_width + cfg.corridor_margin_m
    assert c.s_in == pytest.approx(5.0 + 3.0 - cart.radius, abs=1e-9)
    assert c.s_out == pytest.approx(5.0 + 3.0 + cart.radius, abs=1e-9)
    assert c.tau_in == pytest.approx(math.ceil(((2.0 - half) / 0.5) / cfg.step_s) * cfg.step_s)
    assert c.tau_out == pytest.approx(math.floor(((2.0 + half) / 0.5) / cfg.step_s) * cfg.step_s)
    cap = y.speed_cap(5.0, [c])
    d_stop = c.s_in - 5.0 - FP.half_length - cfg.stop_gap_m
    expected = min(d_stop / (c.tau_out + cfg.time_margin_s), math.sqrt(2 * cfg.brake * d_stop))
    assert cap == pytest.approx(expected)


def test_no_cap_when_the_robot_is_through_first_or_the_mover_is_gone() -> None:
    cfg = YieldConfig()
    y = Yielder(cfg, FP)
    far_late = Conflict(0, 1.0, 1.5, 20.0, 21.0)  # the robot clears it long before
    assert y.speed_cap(0.0, [far_late]) == math.inf
    gone = Conflict(0, 9.0, 9.5, 0.0, 0.5)  # it leaves long before the robot arrives
    assert y.speed_cap(0.0, [gone]) == math.inf


def test_a_mover_beside_the_route_going_along_it_is_no_conflict() -> None:
    y = Yielder(YieldConfig(), FP)
    assert y.conflicts_on(0.0, ROUTE, 0.0, [moving_track(3.0, 2.0, 0.5, 0.0)]) == []


def test_a_slow_robot_escapes_a_mover_the_way_that_keeps_it_farther() -> None:
    y = Yielder(YieldConfig(), FP)
    pos = np.array([0.0, 0.0])
    # a cart coming at the robot's nose head-on: backing off keeps it farther than going on
    head_on = moving_track(2.0, 0.0, -0.6, 0.0)
    assert y.escape(0.0, pos, 0.0, 0.0, [head_on]) == pytest.approx(-y.cfg.escape_speed)
    # one about to cross behind the robot's tail: going ahead clears it
    behind = moving_track(-0.6, -1.2, 0.0, 0.6)
    assert y.escape(0.0, pos, 0.0, 0.0, [behind]) == pytest.approx(y.cfg.fast_speed)
    # nothing on a collision course: no escape
    assert y.escape(0.0, pos, 0.0, 0.0, [moving_track(0.0, 4.0, 0.5, 0.0)]) is None


# --- the safety layer, time-aligned -------------------------------------------------------------


def test_the_safety_layer_checks_a_mover_where_it_will_be() -> None:
    safety = SafetyLayer(FP, SafetyConfig())
    pos = np.array([0.0, 0.0])
    none = np.zeros((0, 2))
    # a point 0.2 m beyond the nose and 1.2 m to the left, crossing right at 2.4 m/s: it is
    # in front of the robot within the horizon
    crosser = (np.array([[FP.half_length + 0.2, 1.2]]), np.array([[0.0, -2.4]]))
    _, _, intervened = safety.filter(pos, 0.0, 0.5, 0.0, none, crosser)
    assert intervened
    # the same point driving away to the left: nothing to do
    leaving = (crosser[0], np.array([[0.0, 1.0]]))
    assert safety.filter(pos, 0.0, 0.5, 0.0, none, leaving) == (0.5, 0.0, False)
    # the crosser taken as still stays 1.2 m aside: a still check would let the command pass
    assert safety.filter(pos, 0.0, 0.5, 0.0, crosser[0]) == (0.5, 0.0, False)


# --- the whole robot, in the simulator ------------------------------------------------------


@pytest.mark.sim
def test_the_robot_waits_for_a_crossing_cart_and_then_goes_on() -> None:
    from dataclasses import replace

    from evaluation.trials import _layout
    from shared.params import TABLE_I, ActiveParams
    from sim.runner import Runner, make_config

    # cross seed 0: one cart sets off across the route just as the robot gets there
    scenario = _layout("cross", 0)
    runner = Runner(
        scenario,
        ActiveParams("III", TABLE_I["III"], "default", 1),
        replace(make_config(), stop_on_collision=True),
    )
    robot = runner.robot
    summary = runner.run()
    assert summary.success and summary.collisions == 0
    assert robot.yielder.yield_ticks > 0  # it waited
