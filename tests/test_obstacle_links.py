"""The robot's obstacle links (paper eq. 3): from a lidar scan to the deflection delta.

What these tests prove:

* ``cluster_scan`` turns a synthetic 360-beam scan (ranges from ``sim.physics.lidar.cast``) into
  one obstacle per object with a faithful centre and radius, joins an object that
  straddles the scan's seam, and finds nothing in an empty scan;
* ``is_mapped`` keeps walls and mapped tall obstacles out of the links;
* ``influence_radius`` and ``deflection_gain`` are the contract's formulas;
* ``ObstacleLinks.update`` on a straight route along +x forms a link exactly inside the
  look-ahead ``r_imp + v*t_s``, with a deflection of ``k_impF*r_imp`` perpendicular to
  the route and away from the obstacle; forms none for obstacles beside the influence
  radius or behind; passes a dead-ahead obstacle on the side with more room (a tie
  goes left); releases a link once the obstacle is behind, never relinks the same
  static obstacle, and sums the active deflections into delta;
* the tracker keeps one identity for a moving obstacle and estimates its velocity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.obstacle_links import (
    ObstacleLinkConfig,
    ObstacleLinks,
    Track,
    cluster_scan,
    deflection_gain,
    influence_radius,
    is_mapped,
    project_on_polyline,
)
from agents.robot.obstacle_tracks import Cluster, ObstacleTracker
from agents.robot.room import Room, room_function
from shared.geometry import Arena, Footprint, Obstacle2D
from shared.params import TABLE_I
from sim.physics.lidar import cast

CFG = ObstacleLinkConfig(room_aware=False)  # the paper's swerve; the room rule: test_swerve_room.py
FP = Footprint()
PARAMS = TABLE_I["I"]  # t_s = 8 m / d = 3.2 s, f_coeff = 0.68
ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)
OPEN = Arena(-50.0, 50.0, -50.0, 50.0)  # walls far beyond the lidar's range
MAX_RANGE = 6.0
ROUTE = np.array([[-5.0, 0.0], [10.0, 0.0]])  # straight along +x through the robot
ORIGIN = np.zeros(2)
V_NOM = CFG.v_nominal


def short_cylinder(x: float, y: float, r: float) -> Obstacle2D:
    return Obstacle2D("s", "short", "cylinder", (x, y), (r, r), 0.3)


def scan(
    origin: np.ndarray, yaw: float, obstacles: list[Obstacle2D], arena: Arena = OPEN
) -> list[Cluster]:
    ranges = cast(origin, ANGLES + yaw, MAX_RANGE, obstacles, arena)
    return cluster_scan(origin, yaw, ANGLES, ranges, MAX_RANGE, CFG)


def track(
    tid: int, x: float, y: float, r: float = 0.2, vel: tuple[float, float] = (0.0, 0.0)
) -> Track:
    return Track(tid, np.array([x, y]), r, np.array(vel), 0.0)


def r_imp(r_o: float = 0.2) -> float:
    return r_o + FP.half_width + CFG.margin


def lookahead(r_o: float = 0.2, speed: float = V_NOM) -> float:
    return r_imp(r_o) + min(speed, V_NOM) * PARAMS.settling_time_s


def update(
    links: ObstacleLinks,
    tracks: list[Track],
    pos: tuple[float, float] = (0.0, 0.0),
    speed: float = V_NOM,
    t: float = 0.0,
    room: Room | None = None,
) -> np.ndarray:
    return links.update(t, np.array(pos), 0.0, speed, ROUTE, tracks, PARAMS, room)


# --- clustering --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("origin", "yaw", "centre"),
    [
        ((0.0, 0.0), 0.0, (2.0, 0.0)),
        ((0.5, -0.3), 0.7, (2.0, 1.0)),
        ((0.0, 0.0), 0.0, (-2.0, 0.0)),  # behind: the object straddles the scan's seam at +-pi
    ],
)
def test_one_cylinder_gives_one_cluster_with_its_centre_and_radius(
    origin: tuple[float, float], yaw: float, centre: tuple[float, float]
) -> None:
    clusters = scan(np.array(origin), yaw, [short_cylinder(*centre, 0.2)])
    assert len(clusters) == 1
    c = clusters[0]
    assert float(np.linalg.norm(c.center - np.array(centre))) <= 0.05
    assert abs(c.radius - 0.2) <= 0.08
    # every return lies on the cylinder's surface
    np.testing.assert_allclose(np.linalg.norm(c.points - np.array(centre), axis=1), 0.2, atol=1e-9)


def test_two_separated_obstacles_give_two_clusters() -> None:
    obs = [
        short_cylinder(2.0, 0.0, 0.2),
        Obstacle2D("b", "short", "box", (-1.0, 1.5), (0.2, 0.3), 0.3, 0.4),
    ]
    clusters = scan(ORIGIN, 0.0, obs)
    assert len(clusters) == 2
    for ob in obs:
        assert sum(float(np.min(np.abs(ob.distance(c.points)))) < 1e-9 for c in clusters) == 1


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_a_scan_with_no_returns_gives_no_clusters() -> None:
    assert scan(ORIGIN, 0.0, []) == []
    inf = np.full(len(ANGLES), np.inf)
    assert cluster_scan(ORIGIN, 0.0, ANGLES, inf, MAX_RANGE, CFG) == []


def test_a_single_stray_return_is_not_an_obstacle() -> None:
    ranges = np.full(len(ANGLES), MAX_RANGE)
    ranges[100] = 1.5
    assert CFG.min_points >= 2
    assert cluster_scan(ORIGIN, 0.0, ANGLES, ranges, MAX_RANGE, CFG) == []


def test_is_mapped_excludes_walls_and_mapped_tall_obstacles_only() -> None:
    arena = Arena()
    tall = Obstacle2D("t", "tall", "box", (-1.0, 1.0), (0.25, 0.25), 2.0, 0.3)
    short = short_cylinder(1.2, -0.8, 0.2)
    origin = np.array([0.0, 0.0])
    ranges = cast(origin, ANGLES, 20.0, [tall, short], arena)  # the walls are in range
    clusters = cluster_scan(origin, 0.0, ANGLES, ranges, 20.0, CFG)

    def on(shape_distance: np.ndarray) -> bool:
        return bool(np.all(np.abs(shape_distance) < 1e-6))

    walls = [c for c in clusters if on(arena.wall_distance(c.points))]
    of_tall = [c for c in clusters if on(tall.distance(c.points))]
    of_short = [c for c in clusters if on(short.distance(c.points))]
    assert walls and len(of_tall) == 1 and len(of_short) == 1
    assert len(walls) + 2 == len(clusters)  # every return belongs to one of them
    assert all(is_mapped(c, [tall], arena, CFG.map_tolerance) for c in walls + of_tall)
    assert not is_mapped(of_short[0], [tall], arena, CFG.map_tolerance)
    # a tall obstacle missing from the map is linked like a short one
    assert not is_mapped(of_tall[0], [], arena, CFG.map_tolerance)
    # a short obstacle standing by a wall is taken for the wall
    by_wall = Cluster(np.array([4.2, 0.0]), 0.2, np.array([[4.35, 0.0], [4.2, 0.15]]))
    assert is_mapped(by_wall, [], arena, CFG.map_tolerance)


# --- formulas ----------------------------------------------------------------------------


def test_influence_radius_is_r_o_plus_half_width_plus_margin() -> None:
    assert influence_radius(0.2, FP, 0.3) == pytest.approx(0.2 + 0.345 + 0.3)
    assert influence_radius(0.5, Footprint(length=1.0, width=0.4), 0.1) == pytest.approx(0.8)


@pytest.mark.parametrize(
    ("speed", "expected"),
    [
        (0.0, 0.0),
        (0.125, 0.25),
        (0.25, 0.5),
        (-0.25, 0.5),
        (0.5, 1.0),
        (0.9, 1.0),
    ],
)
def test_deflection_gain_grows_with_speed_and_saturates(speed: float, expected: float) -> None:
    assert deflection_gain(0.68, speed, 0.5) == pytest.approx(0.68 * expected)


# --- links along a straight route --------------------------------------------------------


def test_an_obstacle_ahead_to_the_left_links_inside_the_look_ahead_and_not_beyond() -> None:
    # The footprint's front is at x = half_length; the obstacle's surface at x - r_o.
    edge = FP.half_length + 0.2 + lookahead()
    inside, outside = ObstacleLinks(CFG, FP), ObstacleLinks(CFG, FP)
    update(inside, [track(1, edge - 0.02, 0.2)])
    update(outside, [track(1, edge + 0.02, 0.2)])
    assert list(inside.links) == [1]
    assert outside.links == {}


def test_look_ahead_shrinks_with_speed() -> None:
    # At half the cruise speed the same obstacle is not yet close enough.
    x = FP.half_length + 0.2 + lookahead() - 0.1
    slow = ObstacleLinks(CFG, FP)
    update(slow, [track(1, x, 0.2)], speed=0.5 * V_NOM)
    assert slow.links == {}
    x_slow = FP.half_length + 0.2 + lookahead(speed=0.5 * V_NOM) - 0.02
    update(slow, [track(1, x_slow, 0.2)], speed=0.5 * V_NOM)
    assert list(slow.links) == [1]


@pytest.mark.parametrize("speed", [0.5 * V_NOM, V_NOM])
def test_deflection_is_k_impf_r_imp_perpendicular_and_away_to_the_right(speed: float) -> None:
    links = ObstacleLinks(CFG, FP)
    delta = update(links, [track(1, 1.5, 0.2)], speed=speed)
    k_impf = PARAMS.f_coeff * min(speed / V_NOM, 1.0)
    np.testing.assert_allclose(delta, [0.0, -k_impf * r_imp()], atol=1e-12)
    link = links.links[1]
    assert link.k_impf == pytest.approx(k_impf)
    assert link.r_imp == pytest.approx(r_imp())
    assert float(np.dot(link.deflection, link.travel_dir)) == pytest.approx(0.0, abs=1e-12)


def test_an_obstacle_to_the_right_deflects_left() -> None:
    links = ObstacleLinks(CFG, FP)
    delta = update(links, [track(1, 1.5, -0.3)])
    np.testing.assert_allclose(delta, [0.0, PARAMS.f_coeff * r_imp()], atol=1e-12)


def test_deflection_is_held_from_formation_whatever_the_speed_later() -> None:
    links = ObstacleLinks(CFG, FP)
    first = update(links, [track(1, 1.5, 0.2)], speed=0.2).copy()
    later = update(links, [track(1, 1.5, 0.2)], pos=(0.5, 0.0), speed=0.5, t=1.0)
    np.testing.assert_array_equal(first, later)
    assert links.formed_count == 1


def test_an_obstacle_farther_aside_than_r_imp_forms_no_link() -> None:
    links = ObstacleLinks(CFG, FP)
    delta = update(links, [track(1, 1.5, r_imp() + 0.05), track(2, 1.5, -(r_imp() + 0.05))])
    assert links.links == {}
    np.testing.assert_array_equal(delta, np.zeros(2))
    nearly = ObstacleLinks(CFG, FP)
    update(nearly, [track(1, 1.5, r_imp() - 0.05)])
    assert list(nearly.links) == [1]


def test_an_obstacle_behind_forms_no_link() -> None:
    links = ObstacleLinks(CFG, FP)
    update(links, [track(1, -0.8, 0.2), track(2, -1.5, 0.0)])
    assert links.links == {}


def test_a_dead_ahead_obstacle_is_passed_on_the_side_with_more_room() -> None:
    mag = PARAMS.f_coeff * r_imp()
    near_right = room_function([], Arena(-5.0, 5.0, -1.2, 3.0))
    near_left = room_function([], Arena(-5.0, 5.0, -3.0, 1.2))
    for room, sign in ((near_right, 1.0), (near_left, -1.0)):
        links = ObstacleLinks(CFG, FP)
        delta = update(links, [track(1, 1.5, 0.0)], room=room)
        np.testing.assert_allclose(delta, [0.0, sign * mag], atol=1e-12)
    # a tall obstacle on the left counts as well as a wall
    tall = [Obstacle2D("t", "tall", "cylinder", (1.5, 1.5), (0.3, 0.3), 2.0)]
    links = ObstacleLinks(CFG, FP)
    delta = update(links, [track(1, 1.5, 0.0)], room=room_function(tall, Arena()))
    np.testing.assert_allclose(delta, [0.0, -mag], atol=1e-12)


def test_a_dead_ahead_tie_goes_left() -> None:
    mag = PARAMS.f_coeff * r_imp()
    for room in (room_function([], Arena()), None):
        links = ObstacleLinks(CFG, FP)
        delta = update(links, [track(1, 1.5, 0.0)], room=room)
        np.testing.assert_allclose(delta, [0.0, mag], atol=1e-12)


def test_link_is_released_behind_the_robot_and_a_static_obstacle_never_relinks() -> None:
    links = ObstacleLinks(CFG, FP)
    obstacle = track(1, 1.5, 0.2)
    update(links, [obstacle])
    assert list(links.links) == [1]
    release_x = 1.5 + FP.half_length + 0.2
    update(links, [obstacle], pos=(release_x - 0.02, 0.0), t=1.0)
    assert list(links.links) == [1]  # still beside the robot
    delta = update(links, [obstacle], pos=(release_x + 0.02, 0.0), t=2.0)
    assert links.links == {}
    np.testing.assert_array_equal(delta, np.zeros(2))
    # Back where it first linked: a fresh set of links would link again, this one does not.
    update(links, [obstacle], pos=(0.0, 0.0), t=3.0)
    assert links.links == {}
    assert links.formed_count == 1
    fresh = ObstacleLinks(CFG, FP)
    update(fresh, [obstacle])
    assert list(fresh.links) == [1]


def test_a_released_obstacle_that_has_moved_on_links_again() -> None:
    links = ObstacleLinks(CFG, FP)
    update(links, [track(1, 1.5, 0.2)])
    update(links, [track(1, 1.5, 0.2)], pos=(2.5, 0.0), t=1.0)
    assert links.links == {}
    update(links, [track(1, 4.0, 0.2)], pos=(2.5, 0.0), t=2.0)  # 2.5 m farther on
    assert list(links.links) == [1]
    assert links.formed_count == 2


def test_delta_is_the_sum_of_the_active_deflections() -> None:
    links = ObstacleLinks(CFG, FP)
    delta = update(links, [track(1, 1.5, 0.2, r=0.2), track(2, 2.0, -0.3, r=0.35)])
    assert sorted(links.links) == [1, 2]
    expected = PARAMS.f_coeff * np.array([0.0, -r_imp(0.2) + r_imp(0.35)])
    np.testing.assert_allclose(delta, expected, atol=1e-12)
    np.testing.assert_allclose(links.delta, sum(lk.deflection for lk in links.links.values()))
    # past the first obstacle only the second one's deflection remains
    delta = update(
        links,
        [track(1, 1.5, 0.2, r=0.2), track(2, 2.0, -0.3, r=0.35)],
        pos=(1.5 + FP.half_length + 0.25, 0.0),
        t=1.0,
    )
    assert list(links.links) == [2]
    np.testing.assert_allclose(delta, [0.0, PARAMS.f_coeff * r_imp(0.35)], atol=1e-12)
    links.reset()
    np.testing.assert_array_equal(links.delta, np.zeros(2))


# --- helpers and tracking ----------------------------------------------------------------


def test_project_on_polyline_gives_arc_length_foot_and_tangent() -> None:
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]])
    s, foot, tangent = project_on_polyline(np.array([2.5, 1.0]), path)
    assert s == pytest.approx(3.0)
    np.testing.assert_allclose(foot, [2.0, 1.0])
    np.testing.assert_allclose(tangent, [0.0, 1.0])
    s, foot, tangent = project_on_polyline(np.array([-1.0, 0.5]), path)
    assert s == 0.0
    np.testing.assert_allclose(foot, [0.0, 0.0])
    np.testing.assert_allclose(tangent, [1.0, 0.0])


def test_room_is_the_distance_to_the_nearest_wall_or_tall_obstacle() -> None:
    arena = Arena(-2.0, 2.0, -1.0, 1.0)
    tall = [Obstacle2D("t", "tall", "cylinder", (1.0, 0.0), (0.2, 0.2), 2.0)]
    room = room_function(tall, arena)
    assert room(np.array([0.0, 0.0])) == pytest.approx(0.8)  # the cylinder
    assert room(np.array([-1.0, 0.7])) == pytest.approx(0.3)  # the north wall


def test_tracker_keeps_one_identity_for_a_moving_obstacle_and_estimates_its_velocity() -> None:
    tracker = ObstacleTracker(CFG)
    v = np.array([0.2, -0.1])
    dt = 1.0 / 12.0
    for i in range(40):
        c = np.array([1.0, 1.0]) + v * i * dt
        tracks = tracker.update(i * dt, [Cluster(c, 0.2, c[None, :])])
    assert [tr.track_id for tr in tracks] == [0]
    np.testing.assert_allclose(tracks[0].velocity, v, atol=0.01)
    # a cluster far from every prediction is a new obstacle; an unseen track is forgotten
    t = 40 * dt
    tracks = tracker.update(t, [Cluster(np.array([-2.0, 0.0]), 0.2, np.zeros((1, 2)))])
    assert sorted(tr.track_id for tr in tracks) == [0, 1]
    tracks = tracker.update(
        t + CFG.forget_s + 0.1, [Cluster(np.array([-2.0, 0.0]), 0.2, np.zeros((1, 2)))]
    )
    assert [tr.track_id for tr in tracks] == [1]
