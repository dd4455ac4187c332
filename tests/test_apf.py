"""The drone's APF planner (paper eq. 1) and the guarantees added around it.

What these tests prove:

* ``attraction`` is ``k_att * d_g`` toward the goal and ``repulsion`` is
  ``k_rep * (1/d_o - 1/d_safe)`` away from the obstacle's surface inside ``d_safe`` and
  zero outside; with the escape switched off the planner's field is exactly their sum;
* plain APF stalls in front of a single tall cylinder and at a symmetric gap narrower
  than twice the berth, and the default planner (visibility guide) reaches the goal;
* on random layouts the planned target keeps the berth (robot half-diagonal + 0.1 m)
  from every tall obstacle and ``wall_berth`` from the walls; the geofence also holds
  with the goal outside the arena's berth margin;
* the speed limit, the acceleration limit (away from the barriers), the cruise
  altitude, the ceiling and the leash hold; ``preview`` starts at the target, ends at
  the goal and leaves the planner untouched; the drone agent keeps its target within
  ``max_lead`` of the measured position.

Four defects found in review are pinned by regression tests at the end (see their docstrings).
The planner configuration mirrors ``sim/runner.py``: berth and wall berth derived from
the default (Husky) footprint.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agents.drone.agent import DroneAgent, DroneAgentConfig, berth_for
from agents.drone.apf import ApfConfig, ApfPlanner, attraction, repulsion
from shared.geometry import Arena, Footprint, Obstacle2D

DT = 1.0 / 48.0
ARENA = Arena()
BERTH = berth_for(Footprint())
TOL = 1e-9


def husky_cfg(**overrides: object) -> ApfConfig:
    """The planner configuration the runner builds for the default footprint."""
    base = ApfConfig()
    cfg = replace(base, berth=BERTH, wall_berth=BERTH, d_safe=max(base.d_safe, BERTH + 0.3))
    return replace(cfg, **overrides)


def tall_cylinder(name: str, x: float, y: float, r: float) -> Obstacle2D:
    return Obstacle2D(name, "tall", "cylinder", (x, y), (r, r), 2.0)


def tall_box(name: str, x: float, y: float, hx: float, hy: float, yaw: float = 0.0) -> Obstacle2D:
    return Obstacle2D(name, "tall", "box", (x, y), (hx, hy), 2.0, yaw)


def fly(
    planner: ApfPlanner,
    seconds: float,
    robot_w: np.ndarray | None = None,
    obstacles: list[Obstacle2D] | None = None,
) -> dict[str, float]:
    """Step the planner; returns the worst margins and limits seen along the way."""
    obstacles = planner.tall if obstacles is None else obstacles
    worst = {"berth": math.inf, "wall": math.inf, "speed": 0.0, "alt_err": 0.0}
    for _ in range(int(round(seconds / DT))):
        step = planner.step(DT, robot_w)
        xy = step.target_w[:2]
        for ob in obstacles:
            worst["berth"] = min(worst["berth"], float(ob.distance(xy)[0]) - planner.cfg.berth)
        worst["wall"] = min(
            worst["wall"], float(ARENA.wall_distance(xy)[0]) - planner.cfg.wall_berth
        )
        worst["speed"] = max(worst["speed"], float(np.linalg.norm(step.velocity_w)))
        worst["alt_err"] = max(
            worst["alt_err"], abs(float(step.target_w[2]) - planner.cfg.cruise_alt)
        )
        if step.at_goal:
            break
    return worst


def dist_to_goal(planner: ApfPlanner) -> float:
    return float(np.linalg.norm(planner.target[:2] - planner.goal))


# --- eq. 1: attraction and repulsion ---------------------------------------------------


def test_berth_is_the_robot_half_diagonal_plus_a_tenth() -> None:
    fp = Footprint()
    assert BERTH == pytest.approx(0.5 * math.hypot(fp.length, fp.width) + 0.1)
    assert berth_for(Footprint(length=0.6, width=0.8), extra=0.2) == pytest.approx(0.7)


@pytest.mark.parametrize("seed", range(5))
def test_attraction_is_k_att_times_distance_toward_the_goal(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pos, goal = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
    k_att = float(rng.uniform(0.2, 2.0))
    f = attraction(pos, goal, k_att)
    d_g = float(np.linalg.norm(goal - pos))
    assert float(np.linalg.norm(f)) == pytest.approx(k_att * d_g)
    np.testing.assert_allclose(f / np.linalg.norm(f), (goal - pos) / d_g, atol=1e-12)


@pytest.mark.parametrize("d_o", [0.05, 0.3, 0.8, 1.19])
def test_repulsion_magnitude_inside_d_safe_and_direction_away_from_a_cylinder(d_o: float) -> None:
    k_rep, d_safe, r = 0.12, 1.2, 0.4
    ob = tall_cylinder("c", 1.0, -0.5, r)
    u = np.array([math.cos(2.0), math.sin(2.0)])
    pos = ob.center_w + (r + d_o) * u
    f = repulsion(pos, ob, k_rep, d_safe)
    assert float(np.linalg.norm(f)) == pytest.approx(k_rep * (1.0 / d_o - 1.0 / d_safe))
    np.testing.assert_allclose(f / np.linalg.norm(f), u, atol=1e-12)


def test_repulsion_is_zero_at_and_beyond_d_safe() -> None:
    ob = tall_cylinder("c", 0.0, 0.0, 0.4)
    for d_o in (1.2, 1.2001, 2.0, 5.0):
        np.testing.assert_array_equal(
            repulsion(np.array([0.4 + d_o, 0.0]), ob, 0.12, 1.2), np.zeros(2)
        )
    assert float(np.linalg.norm(repulsion(np.array([0.4 + 1.19, 0.0]), ob, 0.12, 1.2))) > 0


def test_repulsion_from_a_rotated_box_points_along_the_face_normal_or_from_the_corner() -> None:
    yaw = 0.6
    ob = tall_box("b", 0.5, 0.2, 0.3, 0.2, yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    ex, ey = np.array([c, s]), np.array([-s, c])
    # In front of the +x face, 0.4 m from it.
    pos = ob.center_w + (0.3 + 0.4) * ex + 0.05 * ey
    f = repulsion(pos, ob, 0.12, 1.2)
    assert float(np.linalg.norm(f)) == pytest.approx(0.12 * (1 / 0.4 - 1 / 1.2))
    np.testing.assert_allclose(f / np.linalg.norm(f), ex, atol=1e-12)
    # Diagonally off the (+x, +y) corner: away from the corner.
    corner = ob.center_w + 0.3 * ex + 0.2 * ey
    off = np.array([0.3, 0.5]) @ np.array([ex, ey])
    f = repulsion(corner + off, ob, 0.12, 1.2)
    d_o = float(np.linalg.norm(off))
    assert float(np.linalg.norm(f)) == pytest.approx(0.12 * (1 / d_o - 1 / 1.2))
    np.testing.assert_allclose(f / np.linalg.norm(f), off / d_o, atol=1e-12)


def test_plain_field_is_the_sum_of_attraction_and_repulsions() -> None:
    cfg = husky_cfg(escape_minima=False)
    obs = [tall_cylinder("a", 0.0, 0.5, 0.3), tall_box("b", 0.2, -1.0, 0.3, 0.2, 0.4)]
    goal = np.array([2.5, 0.3])
    planner = ApfPlanner(cfg, ARENA, obs, goal, np.array([-2.0, 0.0]))
    pos = np.array([-0.9, -0.2])
    v, route = planner.desired_velocity(pos)
    expected = attraction(pos, goal, cfg.k_att) + sum(
        repulsion(pos, ob, cfg.k_rep, cfg.d_safe) for ob in obs
    )
    np.testing.assert_allclose(v, expected, atol=1e-12)
    np.testing.assert_allclose(route[-1], goal)


# --- local minima ----------------------------------------------------------------------


def test_plain_apf_stalls_behind_a_cylinder_and_the_default_planner_reaches_the_goal() -> None:
    obs = [tall_cylinder("c", 0.0, 0.0, 0.4)]
    start, goal = np.array([-2.0, 0.0]), np.array([2.0, 0.0])
    plain = ApfPlanner(husky_cfg(escape_minima=False), ARENA, obs, goal, start)
    fly(plain, 40.0)
    assert dist_to_goal(plain) > 1.0
    assert plain.target[0] < 0.0  # stuck in front of the cylinder
    guided = ApfPlanner(husky_cfg(), ARENA, obs, goal, start)
    worst = fly(guided, 40.0)
    assert dist_to_goal(guided) <= 0.02
    assert worst["berth"] >= -TOL


def test_plain_apf_stalls_at_a_gap_narrower_than_twice_the_berth() -> None:
    gap, hy = 1.2, 0.5
    assert gap < 2.0 * BERTH
    obs = [tall_box("l", 0.0, gap / 2 + hy, 0.3, hy), tall_box("r", 0.0, -gap / 2 - hy, 0.3, hy)]
    start, goal = np.array([-2.0, 0.0]), np.array([2.0, 0.0])
    plain = ApfPlanner(husky_cfg(escape_minima=False), ARENA, obs, goal, start)
    fly(plain, 40.0)
    assert dist_to_goal(plain) > 1.0
    guided = ApfPlanner(husky_cfg(), ARENA, obs, goal, start)
    worst = fly(guided, 40.0)
    assert dist_to_goal(guided) <= 0.02
    assert worst["berth"] >= -TOL  # it went round, not through the gap


# --- berth and geofence on random layouts ----------------------------------------------


def random_layout(seed: int, goal_outside: bool) -> tuple[list[Obstacle2D], np.ndarray, np.ndarray]:
    """Three tall obstacles (cylinders and rotated boxes), a start and a goal."""
    rng = np.random.default_rng(seed)
    obs: list[Obstacle2D] = []
    for k in range(3):
        x, y = float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-1.8, 1.8))
        if rng.random() < 0.5:
            obs.append(tall_cylinder(f"t{k}", x, y, float(rng.uniform(0.15, 0.4))))
        else:
            obs.append(
                tall_box(
                    f"t{k}",
                    x,
                    y,
                    float(rng.uniform(0.1, 0.4)),
                    float(rng.uniform(0.1, 0.4)),
                    float(rng.uniform(0, math.pi)),
                )
            )
    start = np.array([-3.6, float(rng.uniform(-2.0, 2.0))])
    if goal_outside:
        goal = np.array([4.4, float(rng.uniform(-3.2, 3.2))])  # beyond x_max - wall_berth
    else:
        goal = np.array([3.5, float(rng.uniform(-2.0, 2.0))])
    return obs, start, goal


@pytest.mark.parametrize("seed", [0, 2, 4, 6, 8, 10])
def test_target_keeps_berth_and_geofence_on_random_layouts(seed: int) -> None:
    obs, start, goal = random_layout(seed, goal_outside=False)
    assert all(float(ob.distance(start)[0]) > BERTH for ob in obs)
    planner = ApfPlanner(husky_cfg(), ARENA, obs, goal, start)
    worst = fly(planner, 40.0)
    assert worst["berth"] >= -TOL
    assert worst["wall"] >= -TOL
    assert worst["speed"] <= planner.cfg.v_max + TOL
    assert worst["alt_err"] == 0.0
    assert dist_to_goal(planner) <= planner.cfg.hold_radius


@pytest.mark.parametrize("seed", [1, 3, 5, 7, 9, 11])
def test_geofence_holds_with_the_goal_outside_the_berth_margin(seed: int) -> None:
    obs, start, goal = random_layout(seed, goal_outside=True)
    assert not ARENA.contains(goal, BERTH)
    planner = ApfPlanner(husky_cfg(), ARENA, obs, goal, start)
    worst = fly(planner, 40.0)
    assert worst["wall"] >= -TOL
    assert worst["speed"] <= planner.cfg.v_max + TOL


def test_geofence_holds_flying_straight_at_a_corner_goal() -> None:
    planner = ApfPlanner(husky_cfg(), ARENA, [], np.array([6.0, 5.0]), np.array([0.0, 0.0]))
    worst = fly(planner, 40.0)
    assert worst["wall"] >= -TOL
    # it ends in the corner of the fence, as close to the goal as the fence allows
    np.testing.assert_allclose(
        planner.target[:2], [ARENA.x_max - BERTH, ARENA.y_max - BERTH], atol=1e-3
    )


# --- limits ------------------------------------------------------------------------------


def test_speed_and_acceleration_limits_hold_through_a_goal_reversal() -> None:
    # Open floor, far from the walls: no barrier acts, so every step obeys both limits,
    # including the sharp turn when the goal jumps behind the drone.
    cfg = husky_cfg()
    planner = ApfPlanner(cfg, ARENA, [], np.array([2.0, 0.0]), np.array([-2.0, 0.0]))
    prev_v = np.zeros(2)
    prev_xy = planner.target[:2].copy()
    n_steps = 0
    for i in range(int(20.0 / DT)):
        if i == int(3.0 / DT):
            planner.set_goal(np.array([-2.0, 1.0]))
        step = planner.step(DT)
        if step.at_goal:
            break
        v = step.velocity_w[:2]
        assert float(np.linalg.norm(v)) <= cfg.v_max + TOL
        assert float(np.linalg.norm(v - prev_v)) <= cfg.a_max * DT + TOL
        np.testing.assert_allclose(step.target_w[:2] - prev_xy, v * DT, atol=1e-12)
        prev_v, prev_xy = v.copy(), step.target_w[:2].copy()
        n_steps += 1
    assert n_steps > 5 * 48  # the reversal and the approach were both exercised
    assert max(abs(prev_v)) < 0.05  # it was settling onto the second goal


def test_target_altitude_is_cruise_and_the_ceiling_is_validated() -> None:
    with pytest.raises(ValueError, match="ceiling"):
        ApfConfig(cruise_alt=3.0, ceiling=2.5)
    cfg = husky_cfg(cruise_alt=2.5, ceiling=2.5)
    planner = ApfPlanner(
        cfg, ARENA, [tall_cylinder("c", 0.0, 0.0, 0.3)], np.array([1.5, 0.5]), np.array([-1.5, 0.0])
    )
    assert planner.target[2] == 2.5
    for _ in range(int(30.0 / DT)):
        step = planner.step(DT)
        assert step.target_w[2] == cfg.cruise_alt <= cfg.ceiling
        assert step.velocity_w[2] == 0.0
    assert step.at_goal  # the hold keeps the altitude too


def test_config_rejects_d_safe_inside_the_berth_and_non_positive_limits() -> None:
    with pytest.raises(ValueError, match="d_safe"):
        ApfConfig(berth=0.7, d_safe=0.7)
    with pytest.raises(ValueError):
        ApfConfig(v_max=0.0)
    with pytest.raises(ValueError):
        ApfConfig(a_max=-1.0)


def test_leash_holds_the_drone_near_a_robot_that_does_not_move() -> None:
    cfg = husky_cfg()
    robot = np.array([-2.0, 0.0])
    planner = ApfPlanner(cfg, ARENA, [], np.array([2.0, 0.0]), robot)
    far = 0.0
    for _ in range(int(40.0 / DT)):
        step = planner.step(DT, robot)
        far = max(far, float(np.linalg.norm(step.target_w[:2] - robot)))
    assert far <= cfg.leash + 0.05
    assert float(np.linalg.norm(step.target_w[:2] - robot)) >= cfg.leash - 0.05  # it waits
    assert step.leashed
    assert float(np.linalg.norm(step.velocity_w)) < 1e-3


def test_preview_starts_at_the_target_ends_at_the_goal_and_leaves_the_planner_alone() -> None:
    goal = np.array([1.0, 0.5])
    planner = ApfPlanner(husky_cfg(), ARENA, [], goal, np.array([-2.0, 0.0]))
    for _ in range(30):
        planner.step(DT)
    target, velocity = planner.target.copy(), planner.velocity.copy()
    path = planner.preview(horizon_s=15.0)
    np.testing.assert_array_equal(path[0], target[:2])
    assert float(np.linalg.norm(path[-1] - goal)) <= planner.cfg.hold_radius
    np.testing.assert_array_equal(planner.target, target)
    np.testing.assert_array_equal(planner.velocity, velocity)
    # the preview is what the planner then flies (no leash): its next target is on it
    nxt = planner.step(0.1).target_w[:2]
    np.testing.assert_allclose(nxt, path[1], atol=1e-12)


def test_drone_agent_keeps_its_target_within_max_lead_of_a_held_drone() -> None:
    cfg = DroneAgentConfig(apf=husky_cfg())
    held = np.array([-2.0, 0.0, 1.0])
    agent = DroneAgent(cfg, ARENA, [], np.array([2.0, 0.0]), held)
    for i in range(int(10.0 / DT)):
        step = agent.tick(i * DT, held, held[:2])
        lead = float(np.linalg.norm(step.target_w[:2] - held[:2]))
        assert lead <= cfg.max_lead + cfg.apf.v_max * cfg.dt + TOL
        np.testing.assert_array_equal(step.path_w[0], step.target_w[:2])
    assert lead > cfg.max_lead  # the lead limit, not the leash, held it (leash is 1.5 m)


def test_a_plan_path_by_reference_comes_back_exactly() -> None:
    """The drone sends its path by reference to a preview, the preview itself once; through
    the wire (encode, decode) the robot's side rebuilds every tick's path bit for bit, the
    holds written out included, and a plan whose preview never came has no path."""
    from agents.drone.node import plan_path_fields
    from agents.robot.node import Previews
    from shared.messages import Decoder, DronePlan, encode

    cfg = DroneAgentConfig(apf=husky_cfg())
    obs = [tall_cylinder("c", 0.0, 0.3, 0.4)]
    start = np.array([-3.0, 0.0, 1.0])
    agent = DroneAgent(cfg, ARENA, obs, np.array([3.0, 0.0]), start)
    decode = Decoder(DronePlan, "test/plan")
    previews, late = Previews(), Previews()
    sent, pos, with_preview = -1, start.copy(), 0
    for i in range(int(6.0 / DT)):
        holding = 100 <= i < 110
        step = agent.hold(pos) if holding else agent.tick(i * DT, pos, pos[:2])
        fields, sent = plan_path_fields(agent, step.path_w, holding, sent)
        with_preview += "preview" in fields
        plan = DronePlan(
            t=i * DT,
            tick=i,
            target=tuple(float(v) for v in step.target_w),
            velocity=(0.0, 0.0, 0.0),
            robot_position=None,
            at_goal=False,
            leashed=False,
            holding=holding,
            **fields,
        )
        got = decode(encode(plan))
        assert got is not None
        previews.take(got)
        route = previews.route(got)
        assert route is not None
        np.testing.assert_array_equal(route, step.path_w)
        if i >= 60:  # joined after the first preview: no path until the next one
            late.take(got)
            if i < 96:
                assert late.route(got) is None or holding
        pos = step.target_w.copy()
    # about one preview a second, sent once each
    assert with_preview == 6
    assert len(encode(plan)) < 400


# --- regressions of defects found in review (fixed) ---------------------------------------


def test_goal_outside_the_geofence_is_approached_round_an_obstacle() -> None:
    """The goal (4.4, 0) lies beyond ``x_max - wall_berth`` = 3.79. ``_segment_clear``
    rejects every segment ending at it, so every guide node has infinite cost, ``route``
    returns ``[p, goal]`` and the drone stalls at (-1.11, 0) in front of the cylinder,
    exactly as plain APF does; with the goal at (3.7, 0) the same layout is solved."""
    obs = [tall_cylinder("c", 0.0, 0.0, 0.4)]
    planner = ApfPlanner(husky_cfg(), ARENA, obs, np.array([4.4, 0.0]), np.array([-2.0, 0.0]))
    fly(planner, 40.0)
    np.testing.assert_allclose(planner.target[:2], [ARENA.x_max - BERTH, 0.0], atol=0.05)


def test_berth_holds_when_squeezed_between_two_obstacles() -> None:
    """Layout ``random_layout(7, goal_outside=True)``: with the guide disabled (see
    above) the drone is pulled into the 1.05 m gap between boxes t1 and t2 (narrower
    than 2 * berth = 1.42 m) and settles at about (-2.08, 0.30), 27 mm inside t1's
    berth: t2's barrier correction, applied after t1's, undoes part of it."""
    obs, start, goal = random_layout(7, goal_outside=True)
    planner = ApfPlanner(husky_cfg(), ARENA, obs, goal, start)
    worst = fly(planner, 40.0)
    assert worst["berth"] >= -1e-3


def test_target_never_moves_faster_than_v_max_including_the_goal_capture() -> None:
    """Open floor, start (-2, 0), goal (2, 0): the target approaches at ~k_att * d, and on
    the step where d <= hold_radius (0.02 m) it jumps onto the goal, ~0.02 m in 1/48 s
    (~0.96 m/s > v_max = 0.45 m/s), the reported velocity dropping to 0 at the same time
    (~0.96 m/s^2 > a_max = 0.8 m/s^2)."""
    cfg = husky_cfg()
    planner = ApfPlanner(cfg, ARENA, [], np.array([2.0, 0.0]), np.array([-2.0, 0.0]))
    prev_xy = planner.target[:2].copy()
    for _ in range(int(30.0 / DT)):
        step = planner.step(DT)
        assert float(np.linalg.norm(step.target_w[:2] - prev_xy)) <= cfg.v_max * DT + TOL
        prev_xy = step.target_w[:2].copy()
        if step.at_goal:
            break
    assert step.at_goal


def test_a_new_goal_is_pulled_toward_on_the_very_next_step() -> None:
    """Open floor, goal (2, 0) from (-2, 0): one step caches the route; after
    ``set_goal((-2, 1))`` the next three steps still report carrot (2, 0) and accelerate
    toward it, since ``_route``/``_route_age`` survive ``set_goal`` (and ``set_map``)."""
    planner = ApfPlanner(husky_cfg(), ARENA, [], np.array([2.0, 0.0]), np.array([-2.0, 0.0]))
    planner.step(DT)
    new_goal = np.array([-2.0, 1.0])
    planner.set_goal(new_goal)
    step = planner.step(DT)
    np.testing.assert_allclose(step.carrot_w, new_goal)
    np.testing.assert_allclose(step.path_w[-1], new_goal)
