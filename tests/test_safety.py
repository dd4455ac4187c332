"""The safety layer under the method, its geometry, and stuck detection.

What these tests prove:

* ``SafetyLayer.filter`` changes (and counts) a command that would bring the footprint
  within ``min_clearance`` of sensed points over the horizon, choosing a command whose
  predicted clearance keeps ``min_clearance`` (or a stop); it leaves alone, uncounted, a
  command that backs away from points already too close and a command with nothing near;
* ``rollout`` is the unicycle's closed-form motion (checked against a fine numerical
  integration) and ``footprint_clearance`` is the exact point-to-rectangle distance;
* ``StuckDetector`` flags a robot with no progress for longer than ``stuck_time_s`` and
  resets on progress or when done.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.safety import (
    SafetyConfig,
    SafetyLayer,
    StuckDetector,
    footprint_clearance,
    rollout,
)
from shared.geometry import Footprint

FP = Footprint()
CFG = SafetyConfig()
HL, HW = FP.half_length, FP.half_width


def wall_ahead(gap: float, yaw: float = 0.0, pos: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """A line of points ``gap`` metres in front of the footprint, 2 m wide, 2 cm apart."""
    c, s = math.cos(yaw), math.sin(yaw)
    lateral = np.linspace(-1.0, 1.0, 101)
    local = np.stack([np.full_like(lateral, HL + gap), lateral], axis=1)
    return np.array(pos) + local @ np.array([[c, s], [-s, c]])


@pytest.mark.parametrize("yaw", [0.0, 2.2])
def test_driving_at_a_wall_is_changed_to_a_command_that_keeps_the_clearance(yaw: float) -> None:
    layer = SafetyLayer(FP, CFG)
    pos = np.array([0.4, -0.2])
    pts = wall_ahead(0.3, yaw, (0.4, -0.2))
    assert layer.predicted_clearance(pos, yaw, 1.0, 0.0, pts) < 0.0  # it would hit
    v, w, intervened = layer.filter(pos, yaw, 1.0, 0.0, pts)
    assert intervened
    assert layer.interventions == 1
    assert (v, w) != (1.0, 0.0)
    chosen = layer.predicted_clearance(pos, yaw, v, w, pts)
    assert chosen >= CFG.min_clearance or (v, w) == (0.0, 0.0)
    assert layer.last_clearance == pytest.approx(0.3)


def test_each_filtered_command_is_counted() -> None:
    layer = SafetyLayer(FP, CFG)
    pts = wall_ahead(0.3)
    for _ in range(3):
        layer.filter(np.zeros(2), 0.0, 1.0, 0.0, pts)
    assert layer.interventions == 3


def test_when_nothing_is_safe_the_most_clearance_is_kept() -> None:
    # Boxed in on all sides within min_clearance: every candidate fails, the best is taken.
    layer = SafetyLayer(FP, CFG)
    gap = 0.02
    xs = np.linspace(-HL - gap, HL + gap, 60)
    ys = np.linspace(-HW - gap, HW + gap, 40)
    ring = np.vstack(
        [
            np.stack([xs, np.full_like(xs, HW + gap)], 1),
            np.stack([xs, np.full_like(xs, -HW - gap)], 1),
            np.stack([np.full_like(ys, HL + gap), ys], 1),
            np.stack([np.full_like(ys, -HL - gap), ys], 1),
        ]
    )
    v, w, intervened = layer.filter(np.zeros(2), 0.0, 0.8, 0.0, ring)
    assert intervened
    chosen = layer.predicted_clearance(np.zeros(2), 0.0, v, w, ring)
    assert chosen == pytest.approx(gap, abs=1e-9)  # standing still keeps what there is


def test_backing_away_from_points_already_too_close_is_left_alone() -> None:
    layer = SafetyLayer(FP, CFG)
    pts = wall_ahead(0.03)  # already inside min_clearance
    v, w, intervened = layer.filter(np.zeros(2), 0.0, -0.3, 0.0, pts)
    assert (v, w, intervened) == (-0.3, 0.0, False)
    assert layer.interventions == 0
    # and driving forward along a wall that is beside the robot, not ahead, is left alone
    side = np.stack([np.linspace(-2, 2, 201), np.full(201, HW + 0.03)], axis=1)
    assert layer.filter(np.zeros(2), 0.0, 0.5, 0.0, side) == (0.5, 0.0, False)
    assert layer.interventions == 0


@pytest.mark.parametrize("points", [np.zeros((0, 2)), np.array([[5.0, 0.0], [-4.0, 3.0]])])
def test_a_command_with_nothing_near_is_left_alone_and_not_counted(points: np.ndarray) -> None:
    layer = SafetyLayer(FP, CFG)
    assert layer.filter(np.zeros(2), 0.3, 1.0, 1.5, points) == (1.0, 1.5, False)
    assert layer.interventions == 0


def test_a_wall_beyond_the_horizon_does_not_trigger() -> None:
    # At 1 m/s over 0.5 s the front advances 0.5 m: a wall 0.6 m ahead is not touched.
    layer = SafetyLayer(FP, CFG)
    assert layer.filter(np.zeros(2), 0.0, 1.0, 0.0, wall_ahead(0.6)) == (1.0, 0.0, False)


def _integrate(
    pos: np.ndarray, yaw: float, v: float, w: float, t_end: float, n: int = 20000
) -> tuple[np.ndarray, float]:
    """Midpoint-rule integration of the unicycle, the reference for the closed form."""
    h = t_end / n
    x, y, th = float(pos[0]), float(pos[1]), yaw
    for _ in range(n):
        mid = th + 0.5 * w * h
        x += v * math.cos(mid) * h
        y += v * math.sin(mid) * h
        th += w * h
    return np.array([x, y]), th


@pytest.mark.parametrize(("v", "w"), [(0.8, 0.0), (0.8, 1.2), (-0.4, -0.7), (0.5, 1e-8)])
def test_rollout_matches_the_unicycle(v: float, w: float) -> None:
    pos, yaw, horizon, samples = np.array([1.0, -2.0]), 0.9, 0.5, 5
    poses, yaws = rollout(pos, yaw, v, w, horizon, samples)
    assert poses.shape == (samples, 2)
    times = np.linspace(horizon / samples, horizon, samples)
    np.testing.assert_allclose(yaws, yaw + w * times, atol=1e-12)
    for k, t in enumerate(times):
        ref_pos, _ = _integrate(pos, yaw, v, w, float(t), n=2000)
        np.testing.assert_allclose(poses[k], ref_pos, atol=1e-7)


def test_rollout_of_a_turn_on_the_spot_stays_in_place() -> None:
    poses, yaws = rollout(np.array([0.3, 0.4]), 0.0, 0.0, 1.0, 0.5, 4)
    np.testing.assert_allclose(poses, np.tile([0.3, 0.4], (4, 1)), atol=1e-15)
    assert yaws[-1] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("local", "expected"),
    [
        ((HL + 0.2, 0.0), 0.2),  # ahead of the front face
        ((0.1, -HW - 0.35), 0.35),  # beside the right face
        ((HL + 0.3, HW + 0.4), 0.5),  # off a corner: 3-4-5
        ((-HL - 0.05, -HW - 0.12), 0.13),  # off the rear right corner: 5-12-13
        ((HL - 0.1, 0.0), -0.1),  # inside, 0.1 m from the front face
    ],
)
def test_footprint_clearance_is_the_exact_distance_to_the_rectangle(
    local: tuple[float, float], expected: float
) -> None:
    yaw, pos = 0.7, np.array([2.0, -1.0])
    c, s = math.cos(yaw), math.sin(yaw)
    point = pos + np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
    got = footprint_clearance(pos[None, :], np.array([yaw]), point[None, :], FP)
    assert got == pytest.approx(expected, abs=1e-12)


def test_footprint_clearance_is_the_minimum_over_poses_and_points() -> None:
    positions = np.array([[0.0, 0.0], [1.0, 0.0]])
    yaws = np.zeros(2)
    points = np.array([[HL + 1.5, 0.0], [0.0, HW + 0.9]])
    assert footprint_clearance(positions, yaws, points, FP) == pytest.approx(0.5)
    assert footprint_clearance(positions, yaws, np.zeros((0, 2)), FP) == math.inf


def test_stuck_after_no_progress_for_stuck_time_and_reset_by_progress() -> None:
    cfg = SafetyConfig(stuck_time_s=15.0, stuck_progress_m=0.1)
    det = StuckDetector(cfg)
    assert det.update(0.0, 3.0) is False
    # creeping by less than stuck_progress_m is not progress
    assert det.update(10.0, 2.95) is False
    assert det.update(15.0, 2.92) is False
    assert det.update(15.1, 2.92) is True
    assert det.stuck
    # real progress clears it and restarts the clock
    assert det.update(16.0, 2.7) is False
    assert det.update(30.9, 2.7) is False
    assert det.update(31.1, 2.7) is True


def test_stuck_is_cleared_when_done_and_by_reset() -> None:
    det = StuckDetector(SafetyConfig(stuck_time_s=2.0))
    det.update(0.0, 1.0)
    assert det.update(3.0, 1.0) is True
    assert det.update(3.1, 0.2, done=True) is False
    assert not det.stuck
    det.reset(10.0)
    assert det.update(11.0, 5.0) is False
    assert det.update(13.5, 5.0) is True


def test_config_rejects_negative_clearance_and_empty_horizon() -> None:
    with pytest.raises(ValueError):
        SafetyConfig(min_clearance=-0.01)
    with pytest.raises(ValueError):
        SafetyConfig(horizon_s=0.0)
    with pytest.raises(ValueError):
        SafetyConfig(samples=0)


def _reference_filter(
    layer: SafetyLayer, pos: np.ndarray, yaw: float, v: float, w: float, pts: np.ndarray
) -> tuple[float, float, bool, float]:
    """The filter's first decisions in plain vector form (norms, stacked poses), as it read
    before it was made lean: (v, omega, intervened, clearance); v and omega are NaN where it
    intervenes (the candidate search after that is the same code in both)."""
    cfg, hd = layer.cfg, layer._half_diagonal
    reach = hd + abs(v) * cfg.horizon_s + 0.3
    sweep = (abs(v) + abs(w) * hd) * cfg.horizon_s
    d_centre = np.linalg.norm(pts - pos, axis=1)
    lower = float(np.min(d_centre)) - hd
    if lower - sweep > cfg.min_clearance:
        return v, w, False, lower
    near = pts[d_centre < reach]
    if len(near) == 0:
        return v, w, False, math.inf
    poses, yaws = rollout(pos, yaw, v, w, cfg.horizon_s, cfg.samples)
    rel = near[None, :, :] - np.vstack([pos[None, :], poses])[:, None, :]
    all_yaws = np.concatenate([[yaw], yaws])
    c, s = np.cos(all_yaws)[:, None], np.sin(all_yaws)[:, None]
    qx = np.abs(rel[:, :, 0] * c + rel[:, :, 1] * s) - HL
    qy = np.abs(-rel[:, :, 0] * s + rel[:, :, 1] * c) - HW
    d = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
    now, predicted = float(np.min(d[0])), float(np.min(d[1:]))
    if now - sweep > cfg.min_clearance or predicted >= cfg.min_clearance or predicted >= now:
        return v, w, False, now
    return math.nan, math.nan, True, now


@pytest.mark.parametrize("seed", range(4))
def test_filter_gives_the_vector_forms_answers_to_the_last_bit(seed: int) -> None:
    # the lean filter must not change a single trajectory: same decisions, same clearance bits
    rng = np.random.default_rng(seed)
    layer = SafetyLayer(FP, CFG)
    for _ in range(300):
        pos = rng.uniform(-1.0, 1.0, 2)
        yaw = float(rng.uniform(-math.pi, math.pi))
        v = float(rng.uniform(-0.2, 1.0))
        w = float(rng.choice([0.0, rng.uniform(-1.5, 1.5)]))
        pts = rng.uniform(-2.5, 2.5, (int(rng.integers(1, 60)), 2))
        ref_v, ref_w, ref_hit, ref_clear = _reference_filter(layer, pos, yaw, v, w, pts)
        got_v, got_w, got_hit = layer.filter(pos, yaw, v, w, pts)
        assert got_hit == ref_hit
        assert layer.last_clearance == ref_clear
        if not ref_hit:
            assert (got_v, got_w) == (ref_v, ref_w)
