"""Planar geometry, run metrics and the analytic lidar against hand-computed values.

What these tests prove:

* ``Obstacle2D.distance`` and the scalar ``distance_normal`` agree (value and outward
  normal) for cylinders and rotated boxes; ``segment_distance`` is the exact minimum of
  the distance along the segment (checked against dense sampling) and 0 when they meet;
  ``Arena.wall_distance`` and ``Arena.contains`` are the distance to the nearest wall;
* ``path_length``, ``point_to_polyline`` and ``max_deviation`` give the hand-computed
  values of docs/DESIGN.md's definitions (horizontal only);
* ``wilson_interval`` gives the known 95% Wilson intervals, including 0/n and n/n;
* ``sim.physics.lidar.cast`` returns the exact range to a box face, a rotated box's corner, a
  cylinder and the walls, the nearest hit first, clipped at ``max_range``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from evaluation.stats import wilson_interval
from shared.geometry import Arena, Obstacle2D, row_norms
from sim.metrics import max_deviation, path_length, point_to_polyline
from sim.physics.lidar import cast

Z95 = 1.959964


def cylinder(x: float, y: float, r: float) -> Obstacle2D:
    return Obstacle2D("c", "short", "cylinder", (x, y), (r, r), 0.3)


def box(x: float, y: float, hx: float, hy: float, yaw: float = 0.0) -> Obstacle2D:
    return Obstacle2D("b", "short", "box", (x, y), (hx, hy), 0.3, yaw)


SHAPES = [
    cylinder(0.3, -0.2, 0.4),
    box(0.0, 0.0, 0.5, 0.2),
    box(-0.4, 0.6, 0.3, 0.45, 0.7),
    box(1.0, -1.0, 0.25, 0.25, -2.3),
]
coord = st.floats(-2.5, 2.5, allow_nan=False)


# --- Obstacle2D ------------------------------------------------------------------------


def near_a_crease(ob: Obstacle2D, x: float, y: float, margin: float = 1e-3) -> bool:
    """Whether (x, y) lies within ``margin`` of a line where a box's distance field bends
    (the extension of a side, outside a corner): there a central difference across the
    bend is no gradient."""
    if ob.shape == "cylinder":
        return False
    c, s = math.cos(ob.yaw), math.sin(ob.yaw)
    dx, dy = x - ob.center[0], y - ob.center[1]
    lx, ly = dx * c + dy * s, -dx * s + dy * c
    return abs(abs(lx) - ob.size[0]) < margin or abs(abs(ly) - ob.size[1]) < margin


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(range(len(SHAPES))), coord, coord)
@example(1, 0.5, 1.0)  # straight above a corner, on a side's extension: once found by chance
def test_distance_and_distance_normal_agree(index: int, x: float, y: float) -> None:
    ob = SHAPES[index]
    d_vec = float(ob.distance(np.array([x, y]))[0])
    d, nx, ny = ob.distance_normal(x, y)
    assert d == pytest.approx(d_vec, abs=1e-12)
    assert math.hypot(nx, ny) == pytest.approx(1.0)
    if d > 1e-3:
        # outside, the normal is the distance field's gradient (where it has one)
        if not near_a_crease(ob, x, y):
            np.testing.assert_allclose([nx, ny], ob.normal(np.array([x, y])), atol=1e-5)
        # and stepping along it increases the distance by the step
        step = 1e-3
        assert float(ob.distance(np.array([x + step * nx, y + step * ny]))[0]) == pytest.approx(
            d + step, abs=1e-9
        )


def test_box_distance_known_values() -> None:
    b = box(1.0, 2.0, 0.5, 0.25, math.pi / 2)  # long axis along world y
    assert float(b.distance(np.array([1.0, 3.0]))[0]) == pytest.approx(0.5)  # off the end
    assert float(b.distance(np.array([1.5, 2.0]))[0]) == pytest.approx(0.25)  # off the side
    assert float(b.distance(np.array([1.0, 2.0]))[0]) == pytest.approx(-0.25)  # centre
    corner = np.array([1.25, 2.5])
    assert float(b.distance(corner + [0.3, 0.4])[0]) == pytest.approx(0.5)
    d, nx, ny = b.distance_normal(1.25 + 0.3, 2.5 + 0.4)
    assert (nx, ny) == pytest.approx((0.6, 0.8))


def _sampled_segment_distance(ob: Obstacle2D, a: np.ndarray, b: np.ndarray, n: int = 4001) -> float:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(max(np.min(ob.distance(a + t * (b - a))), 0.0))


@pytest.mark.parametrize("seed", range(6))
def test_segment_distance_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for ob in SHAPES:
        for _ in range(10):
            a, b = rng.uniform(-3.0, 3.0, 2), rng.uniform(-3.0, 3.0, 2)
            exact = ob.segment_distance(float(a[0]), float(a[1]), float(b[0]), float(b[1]))
            sampled = _sampled_segment_distance(ob, a, b)
            seg = float(np.linalg.norm(b - a))
            assert exact <= sampled + 1e-12  # the exact minimum is never above a sample
            assert sampled - exact <= seg / 4000.0 + 1e-9  # distance is 1-Lipschitz


def test_segment_distance_is_zero_when_the_segment_crosses_or_ends_inside() -> None:
    b = box(0.0, 0.0, 0.5, 0.2, 0.4)
    assert b.segment_distance(-2.0, 0.0, 2.0, 0.0) == 0.0  # through
    assert b.segment_distance(0.1, 0.0, 3.0, 3.0) == 0.0  # starts inside
    c = cylinder(0.0, 0.0, 0.3)
    assert c.segment_distance(-1.0, 0.1, 1.0, 0.1) == 0.0
    # parallel to a face, 0.1 m off it, and a degenerate (point) segment
    assert box(0.0, 0.0, 0.5, 0.2).segment_distance(-1.0, 0.3, 1.0, 0.3) == pytest.approx(0.1)
    assert c.segment_distance(1.0, 0.0, 1.0, 0.0) == pytest.approx(0.7)


def test_radius_is_that_of_the_enclosing_circle() -> None:
    assert cylinder(0.0, 0.0, 0.4).radius == 0.4
    assert box(0.0, 0.0, 0.3, 0.4, 1.0).radius == pytest.approx(0.5)


def test_arena_wall_distance_and_contains() -> None:
    arena = Arena(-4.5, 4.5, -3.25, 3.25)
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [-1.0, -3.0], [4.4, 3.2]])
    np.testing.assert_allclose(arena.wall_distance(pts), [3.25, 0.5, 0.25, 0.05])
    assert arena.contains(np.array([4.0, 0.0]), 0.5)
    assert not arena.contains(np.array([4.0, 0.0]), 0.51)
    assert not arena.contains(np.array([5.0, 0.0]))
    with pytest.raises(ValueError):
        Arena(1.0, 1.0, 0.0, 1.0)


# --- metrics -----------------------------------------------------------------------------


def test_path_length_sums_horizontal_segments() -> None:
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 0.0]])) == pytest.approx(9.0)
    # altitude changes do not count
    xyz = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 1.0], [3.0, 4.0, 2.0]])
    assert path_length(xyz) == pytest.approx(5.0)
    assert path_length(np.array([[1.0, 2.0]])) == 0.0
    assert path_length(np.zeros((0, 2))) == 0.0


def test_point_to_polyline_hand_computed() -> None:
    line = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    pts = np.array([[1.0, 1.0], [3.0, -1.0], [1.0, -0.5], [2.5, 1.0], [-3.0, 4.0], [2.0, 2.0]])
    np.testing.assert_allclose(
        point_to_polyline(pts, line), [1.0, math.sqrt(2.0), 0.5, 0.5, 5.0, 0.0], atol=1e-12
    )
    # a one-vertex polyline is a point; z is ignored
    np.testing.assert_allclose(
        point_to_polyline(np.array([[3.0, 4.0, 9.0]]), np.array([[0.0, 0.0, 1.0]])), [5.0]
    )


def test_point_to_polyline_handles_more_points_than_one_chunk() -> None:
    xs = np.linspace(-1.0, 3.0, 1500)
    pts = np.stack([xs, np.full_like(xs, 0.7)], axis=1)
    line = np.array([[0.0, 0.0], [2.0, 0.0]])
    expected = np.where(xs < 0, np.hypot(xs, 0.7), np.where(xs > 2, np.hypot(xs - 2, 0.7), 0.7))
    np.testing.assert_allclose(point_to_polyline(pts, line), expected, atol=1e-12)


def test_max_deviation_is_the_largest_robot_distance_from_the_drone_track() -> None:
    drone = np.array([[0.0, 0.0], [4.0, 0.0]])
    robot = np.array([[0.0, 0.1], [1.0, -0.3], [2.0, 0.45], [4.0, 0.0]])
    assert max_deviation(robot, drone) == pytest.approx(0.45)
    assert max_deviation(np.zeros((0, 2)), drone) == 0.0
    assert max_deviation(robot, np.zeros((0, 2))) == 0.0


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (11, 12, 0.646, 0.985),
        (5, 10, 0.2366, 0.7634),
        (30, 30, 0.8865, 1.0),
        (0, 30, 0.0, 0.1135),
    ],
)
def test_wilson_interval_known_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-4)


@pytest.mark.parametrize("n", [1, 5, 12, 100])
def test_wilson_interval_edge_cases_in_closed_form(n: int) -> None:
    z2 = Z95**2
    lo0, hi0 = wilson_interval(0, n)
    assert lo0 == 0.0
    assert hi0 == pytest.approx(z2 / (n + z2))
    lon, hin = wilson_interval(n, n)
    assert hin == 1.0
    assert lon == pytest.approx(n / (n + z2))
    # symmetric in successes and failures
    k = n // 3
    lo, hi = wilson_interval(k, n)
    lo_f, hi_f = wilson_interval(n - k, n)
    assert (lo, hi) == pytest.approx((1.0 - hi_f, 1.0 - lo_f))
    assert lo <= k / n <= hi


def test_wilson_interval_of_no_trials_is_everything() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)


# --- lidar -------------------------------------------------------------------------------

ARENA = Arena()


def one_beam(
    origin: tuple[float, float], angle: float, obstacles: list[Obstacle2D], max_range: float = 20.0
) -> float:
    return float(cast(np.array(origin), np.array([angle]), max_range, obstacles, ARENA)[0])


def test_cast_hits_a_box_face() -> None:
    b = box(2.0, 0.0, 0.3, 0.5)
    assert one_beam((0.0, 0.0), 0.0, [b]) == pytest.approx(1.7)
    assert one_beam((0.0, 0.2), 0.0, [b]) == pytest.approx(1.7)  # off-centre, same face
    assert one_beam((2.0, -2.0), math.pi / 2, [b]) == pytest.approx(1.5)  # the side face


def test_cast_hits_a_rotated_box_corner_first() -> None:
    b = box(2.0, 0.0, 0.3, 0.3, math.pi / 4)  # a diamond: a corner points at the origin
    assert one_beam((0.0, 0.0), 0.0, [b]) == pytest.approx(2.0 - 0.3 * math.sqrt(2.0))


def test_cast_hits_a_cylinder() -> None:
    c = cylinder(3.0, 0.2, 0.5)
    assert one_beam((0.0, 0.0), 0.0, [c]) == pytest.approx(3.0 - math.sqrt(0.25 - 0.04))
    assert one_beam((0.0, 0.0), math.atan2(0.2, 3.0), [c]) == pytest.approx(
        math.hypot(3.0, 0.2) - 0.5
    )
    # a beam that passes beside it reaches the wall
    assert one_beam((0.0, 0.0), math.pi / 2, [c]) == pytest.approx(ARENA.y_max)


@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (0.0, 3.5),
        (math.pi / 2, 2.25),
        (math.pi, 5.5),
        (-math.pi / 2, 4.25),
        (math.pi / 4, 2.25 * math.sqrt(2.0)),
    ],
)
def test_cast_hits_the_walls(angle: float, expected: float) -> None:
    assert one_beam((1.0, 1.0), angle, []) == pytest.approx(expected)


def test_cast_returns_the_nearest_hit_and_clips_at_max_range() -> None:
    near, far = cylinder(1.5, 0.0, 0.2), box(3.0, 0.0, 0.2, 0.2)
    assert one_beam((0.0, 0.0), 0.0, [far, near]) == pytest.approx(1.3)
    assert one_beam((0.0, 0.0), math.pi, [far, near]) == pytest.approx(4.5)  # behind: wall
    assert one_beam((0.0, 0.0), 0.0, [far], max_range=2.0) == 2.0
    assert one_beam((0.0, 0.0), math.pi, [], max_range=2.0) == 2.0


@pytest.mark.parametrize("cols", [2, 3])
def test_row_norms_are_numpys_norms_to_the_last_bit(cols: int) -> None:
    v = np.random.default_rng(cols).normal(0.0, 3.0, (2000, cols))
    assert row_norms(v).tolist() == np.linalg.norm(v, axis=1).tolist()
