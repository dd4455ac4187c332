"""The space-time solvability check: open halls and walls with gaps of known widths, movers
that open and close the only gap, the horizon, and the movers' scripted positions."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from shared.geometry import FloatArray, Footprint
from sim.physics.world_config import Mover
from sim.scenarios.solvable import GOAL_TOLERANCE_M, Solvability, mover_xy, solve
from sim.scenarios.spec import MoverSpec, Scenario, passable

FP = Footprint()
CLEARANCE = 0.05
RESOLUTION = 0.1
ARENA = {"x_min": -5.0, "x_max": 5.0, "y_min": -3.5, "y_max": 3.5}


def _box(
    name: str, x: float, y: float, hx: float, hy: float, short: bool = False
) -> dict[str, Any]:
    return {
        "name": name,
        "kind": "short" if short else "tall",
        "shape": "box",
        "center": [x, y],
        "size": [hx, hy],
        "height": 0.4 if short else 2.0,
    }


def _wall(gap: tuple[float, float] | None, x: float = 0.0) -> list[dict[str, Any]]:
    """Tall boxes 0.2 m thick across the hall at ``x``, leaving the gap (y_lo, y_hi) open."""
    y0, y1 = ARENA["y_min"], ARENA["y_max"]
    if gap is None:
        return [_box("w0", x, 0.0, 0.1, 0.5 * (y1 - y0))]
    lo, hi = gap
    return [
        _box("w0", x, 0.5 * (y0 + lo), 0.1, 0.5 * (lo - y0)),
        _box("w1", x, 0.5 * (hi + y1), 0.1, 0.5 * (y1 - hi)),
    ]


def _scenario(
    obstacles: list[dict[str, Any]] | None = None,
    movers: list[dict[str, Any]] | None = None,
    time_limit_s: float = 90.0,
    start: tuple[float, float] = (-3.5, 0.0),
) -> Scenario:
    return Scenario.model_validate(
        {
            "name": "test",
            "family": "IV",
            "arena": ARENA,
            "start": {"x": start[0], "y": start[1], "yaw": 0.0},
            "goal": {"x": 3.5, "y": 0.0},
            "time_limit_s": time_limit_s,
            "obstacles": obstacles or [],
            "movers": movers or [],
        }
    )


def _clearances(sc: Scenario, xy: FloatArray, t: FloatArray) -> FloatArray:
    """Clearance [m] of the bare footprint's half-width at points (N, 2) and times (N,)."""
    moving = {m.obstacle: m for m in sc.movers}
    d = sc.arena_geom.wall_distance(xy)
    for ob in sc.obstacles2d():
        if ob.name in moving:
            centres = mover_xy(moving[ob.name], t)
            dist = [
                ob.moved_to((c[0], c[1])).distance(p[None])[0]
                for c, p in zip(centres, xy, strict=True)
            ]
            d = np.minimum(d, np.array(dist))
        else:
            d = np.minimum(d, ob.distance(xy))
    out: FloatArray = d - FP.half_width
    return out


def _check_path(sc: Scenario, res: Solvability) -> None:
    """The way through: steps of one cell per dt, the goal at its end, the clearance at every
    row, and between rows (the robot moving straight between cell centres, the movers along
    their scripts) no less than the documented dip between cell centres."""
    assert res.ok and res.path is not None and res.time_s is not None, res.reason
    path = res.path
    dt = RESOLUTION / 0.5
    assert path.shape[1] == 3
    np.testing.assert_allclose(np.diff(path[:, 2]), dt)
    assert np.max(np.abs(np.diff(path[:, :2], axis=0))) <= RESOLUTION + 1e-9
    assert res.time_s == pytest.approx(path[-1, 2])
    goal = np.array([sc.goal.x, sc.goal.y])
    assert np.hypot(*(path[-1, :2] - goal)) <= GOAL_TOLERANCE_M
    assert np.all(_clearances(sc, path[:, :2], path[:, 2]) >= CLEARANCE - 1e-9)
    lam = np.linspace(0.0, 1.0, 11)[1:-1]
    xy = (path[:-1, None, :2] * (1 - lam[:, None]) + path[1:, None, :2] * lam[:, None]).reshape(
        -1, 2
    )
    t = (path[:-1, None, 2] + lam * dt).ravel()
    radius = FP.half_width + CLEARANCE
    dip = radius - math.sqrt(radius**2 - RESOLUTION**2 / 2)
    assert np.all(_clearances(sc, xy, t) >= CLEARANCE - dip - 1e-9)
    # each cell the robot leaves (after the start) is clear all through the step it leaves in
    held = np.repeat(path[1:-1, :2], len(lam), axis=0)
    t_held = (path[1:-1, None, 2] + lam * dt).ravel()
    assert np.all(_clearances(sc, held, t_held) >= CLEARANCE - 1e-9)


def test_an_open_hall_is_crossed_about_straight_with_the_clearance_kept() -> None:
    sc = _scenario()
    res = solve(sc, FP)
    _check_path(sc, res)
    # 7 m less the goal's 0.3 m at 0.5 m/s, quantised to cells
    assert res.time_s == pytest.approx(6.7 / 0.5, abs=0.5)


def test_a_wall_without_a_gap_or_with_a_too_narrow_one_cannot_be_crossed() -> None:
    res = solve(_scenario(_wall(None)), FP)
    assert not res.ok and res.path is None and res.time_s is None
    assert "no corridor" in res.reason
    narrow = FP.width + 2 * CLEARANCE - 0.02
    res = solve(_scenario(_wall((-narrow / 2, narrow / 2))), FP)
    assert not res.ok and "no corridor" in res.reason


@pytest.mark.parametrize("centre", [0.0, 0.03, -1.27])
def test_a_gap_of_1_3_widths_can_be_crossed_wherever_it_lies(centre: float) -> None:
    half = 1.3 * FP.width / 2
    sc = _scenario(_wall((centre - half, centre + half)))
    res = solve(sc, FP)
    _check_path(sc, res)


def _lane_mover() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """A wall with a 1.2 m gap, and a short box 1 m wide shuttling at 1 m/s across the hall
    in front of it, from wall to wall: in front of the gap it closes it. It sets off at 3 s,
    so that it passes the gap just as the robot, going straight, would."""
    obstacles = [*_wall((-0.6, 0.6)), _box("m", -1.0, -3.0, 0.2, 0.5, short=True)]
    mover = {"obstacle": "m", "path": [[-1.0, -3.0], [-1.0, 3.0]], "speed": 1.0, "start_s": 3.0}
    return obstacles, [mover | {"yields": False}]


def test_a_shuttle_across_the_only_gap_is_passed_in_its_window() -> None:
    obstacles, movers = _lane_mover()
    sc = _scenario(obstacles, movers)
    # the static check blocks the mover's whole track, wall to wall
    assert not passable(sc, FP)
    res = solve(sc, FP)
    _check_path(sc, res)
    assert res.path is not None and res.time_s is not None
    # it waits: the open hall takes 13.4 s
    open_time = solve(_scenario(_wall((-0.6, 0.6))), FP).time_s
    assert open_time is not None and res.time_s > open_time + 1.0
    # the robot crosses the lane while the mover is away from it
    lane = np.abs(res.path[:, 0] + 1.0) < 0.2 + FP.half_width + CLEARANCE
    assert lane.any()
    mover_y = mover_xy(sc.movers[0], res.path[lane, 2])[:, 1]
    assert np.all(np.abs(mover_y - res.path[lane, 1]) >= 0.5 + FP.half_width + CLEARANCE - 1e-9)


def _parking(start_s: float) -> Scenario:
    """A box that drives from the far side into the gap's mouth and parks there, closing it."""
    obstacles = [*_wall((-0.6, 0.6)), _box("m", 2.5, 2.5, 0.15, 0.5, short=True)]
    mover = {
        "obstacle": "m",
        "path": [[2.5, 2.5], [0.35, 0.0]],
        "speed": 1.0,
        "mode": "once",
        "start_s": start_s,
        "yields": False,
    }
    return _scenario(obstacles, [mover])


def test_a_mover_that_parks_in_the_gap_before_the_robot_gets_there_closes_it() -> None:
    sc = _parking(start_s=0.0)
    res = solve(sc, FP)
    assert not res.ok and "stand still" in res.reason
    # the same layout without the mover is open
    still = _scenario(_wall((-0.6, 0.6)))
    _check_path(still, solve(still, FP))


def test_a_mover_that_parks_in_the_gap_after_the_robot_has_passed_does_not() -> None:
    sc = _parking(start_s=20.0)
    res = solve(sc, FP)
    _check_path(sc, res)
    assert res.time_s is not None and res.time_s < 20.0


def test_every_way_through_a_race_against_a_parking_mover_is_clear() -> None:
    """Whatever the mover's start, a yes comes with a way that keeps the clearance at every
    moment, the cells it leaves included, and the later the mover sets off, the easier."""
    answers = []
    for start_s in np.arange(0.0, 8.0, 0.25):
        sc = _parking(float(start_s))
        res = solve(sc, FP)
        answers.append(res.ok)
        if res.ok:
            _check_path(sc, res)
    assert not answers[0] and answers[-1]
    assert answers == sorted(answers)


def test_the_horizon_is_named_when_it_is_too_short() -> None:
    sc = _scenario(time_limit_s=5.0)
    res = solve(sc, FP)
    assert not res.ok and "horizon" in res.reason and "5.0 s" in res.reason
    # an explicit horizon overrides the time limit, either way
    assert solve(sc, FP, horizon_s=20.0).ok
    assert not solve(_scenario(), FP, horizon_s=5.0).ok


def test_a_start_with_room_for_the_half_width_but_not_the_clearance_is_allowed() -> None:
    y_max = ARENA["y_max"]
    res = solve(_scenario(start=(-3.5, y_max - 0.37)), FP)
    assert res.ok and res.path is not None
    # it leaves the start cell and keeps the clearance from then on
    moved = np.argmax(np.any(res.path[:, :2] != res.path[0, :2], axis=1))
    assert moved > 0
    sc = _scenario(start=(-3.5, y_max - 0.37))
    assert np.all(_clearances(sc, res.path[moved:, :2], res.path[moved:, 2]) >= CLEARANCE - 1e-9)
    res = solve(_scenario(start=(-3.5, y_max - 0.3)), FP)
    assert not res.ok and "does not fit at its start" in res.reason and "walls" in res.reason


def test_a_mover_on_the_start_at_t0_is_refused_by_name() -> None:
    obstacles = [_box("m", -3.5, 0.0, 0.2, 0.2, short=True)]
    movers = [{"obstacle": "m", "path": [[-3.5, 0.0], [-3.5, 2.0]], "speed": 0.5}]
    res = solve(_scenario(obstacles, movers), FP)
    assert not res.ok and "'m'" in res.reason and "start" in res.reason


def test_a_mover_that_sweeps_the_start_makes_the_robot_leave_in_time() -> None:
    """A box that sets off towards the start at once: the robot must get out of its way
    (and it can, at the same speed); it is never where the box is."""
    obstacles = [_box("m", -1.5, 0.0, 0.2, 0.2, short=True)]
    movers = [{"obstacle": "m", "path": [[-1.5, 0.0], [-4.5, 0.0]], "speed": 0.5}]
    sc = _scenario(obstacles, movers)
    _check_path(sc, solve(sc, FP))


def test_a_yielding_mover_is_treated_as_one_that_does_not_yield() -> None:
    obstacles, movers = _lane_mover()
    yielding = _scenario(obstacles, [movers[0] | {"yields": True}])
    plain = _scenario(obstacles, movers)
    a, b = solve(yielding, FP), solve(plain, FP)
    assert a.ok and b.ok and a.time_s == b.time_s
    np.testing.assert_array_equal(a.path, b.path)


def _spec(**kw: Any) -> MoverSpec:
    base: dict[str, Any] = {"obstacle": "m", "path": [[0, 0], [1, 0], [1, 1]], "speed": 1.0}
    return MoverSpec.model_validate(base | kw)


def test_mover_xy_shuttles_back_and_forth_and_reflects_at_both_ends() -> None:
    mv = _spec()
    expect = {
        0.0: (0, 0),
        0.5: (0.5, 0),
        1.5: (1, 0.5),
        2.0: (1, 1),
        2.5: (1, 0.5),
        3.5: (0.5, 0),
        4.0: (0, 0),
        4.5: (0.5, 0),
    }
    for t, xy in expect.items():
        np.testing.assert_allclose(mover_xy(mv, t), xy, atol=1e-12)


def test_mover_xy_once_stops_at_the_last_waypoint() -> None:
    mv = _spec(mode="once")
    np.testing.assert_allclose(mover_xy(mv, 1.5), (1, 0.5), atol=1e-12)
    for t in (2.0, 2.5, 10.0, 1000.0):
        np.testing.assert_allclose(mover_xy(mv, t), (1, 1), atol=1e-12)


def test_mover_xy_waits_start_s_at_the_first_waypoint() -> None:
    mv = _spec(start_s=2.0)
    for t in (0.0, 1.0, 2.0):
        np.testing.assert_allclose(mover_xy(mv, t), (0, 0), atol=1e-12)
    np.testing.assert_allclose(mover_xy(mv, 2.5), (0.5, 0), atol=1e-12)
    np.testing.assert_allclose(mover_xy(mv, 6.0), (0, 0), atol=1e-12)
    np.testing.assert_allclose(mover_xy(_spec(start_s=2.0, mode="once"), 9.0), (1, 1))


@pytest.mark.parametrize("mode", ["shuttle", "once"])
def test_mover_xy_of_an_array_equals_it_time_by_time(mode: str) -> None:
    mv = _spec(mode=mode, start_s=1.3, speed=0.7)
    times = np.linspace(0.0, 20.0, 157)
    many = mover_xy(mv, times)
    assert many.shape == (157, 2)
    assert mover_xy(mv, 3.0).shape == (2,)
    np.testing.assert_array_equal(many, np.array([mover_xy(mv, float(t)) for t in times]))


def test_mover_xy_shuttle_follows_the_worlds_stepping() -> None:
    """The world advances the arc length by speed * dt and reflects it at both ends."""
    mv = _spec(speed=0.37)
    mover = Mover("m", 0, np.array(mv.path, dtype=float), mv.speed)
    dt = 1.0 / 48.0
    for n in range(1, 800):
        mover.s += mover.direction * mover.speed * dt
        if mover.s >= mover.length:
            mover.s, mover.direction = 2 * mover.length - mover.s, -1.0
        elif mover.s <= 0.0:
            mover.s, mover.direction = -mover.s, 1.0
        np.testing.assert_allclose(mover_xy(mv, n * dt), mover.position(), atol=1e-9)
