"""The PyBullet world (headless, DIRECT): rates, bodies, lidar, contacts, movers, camera."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from shared.camera_model import CameraCalibration
from sim.physics.world import LidarConfig, World, WorldConfig
from sim.scenarios import load_scenario, parse_scenario

pytestmark = pytest.mark.sim


def _open_scene(**extra: object) -> dict[str, object]:
    data: dict[str, object] = {
        "name": "test",
        "family": "I",
        "start": {"x": -2.0, "y": 0.0},
        "goal": {"x": 2.0, "y": 0.0},
        "obstacles": [
            {
                "name": "pillar",
                "kind": "tall",
                "shape": "cylinder",
                "center": [0.0, 1.5],
                "size": [0.3],
                "height": 2.0,
            },
            {
                "name": "crate",
                "kind": "short",
                "shape": "box",
                "center": [0.0, 0.0],
                "size": [0.2, 0.2],
                "height": 0.3,
                "yaw": 0.3,
            },
        ],
    }
    data.update(extra)
    return data


@pytest.mark.parametrize(
    "bad", [dict(control_hz=50), dict(camera_hz=5), dict(lidar=LidarConfig(rate_hz=10))]
)
def test_rates_must_divide_into_whole_control_periods(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="divide"):
        WorldConfig(**bad)  # type: ignore[arg-type]


def test_drone_hovers_at_cruise_above_the_robot_start() -> None:
    with World(parse_scenario(_open_scene())) as w:
        rs, ds = w.robot_state(), w.drone_state()
        assert np.allclose(rs.pos_w, [-2.0, 0.0], atol=0.02)
        assert abs(ds.pos_w[2] - 1.0) < 0.02 and np.allclose(ds.pos_w[:2], rs.pos_w, atol=0.03)
        for _ in range(96):  # two seconds holding the start as setpoint
            w.step_control()
        assert abs(w.drone_state().pos_w[2] - 1.0) < 0.02
        assert w.collisions == 0


def test_analytic_lidar_matches_pybullet_ray_casting() -> None:
    sc = parse_scenario(_open_scene())
    noiseless = replace(LidarConfig(), noise_std=0.0)
    with (
        World(sc, WorldConfig(lidar=noiseless)) as a,
        World(sc, WorldConfig(lidar=replace(noiseless, backend="bullet"))) as b,
    ):
        ra, rb = a.scan().ranges, b.scan().ranges
    err = np.abs(ra - rb)
    assert np.mean(err < 1e-3) >= 0.99  # a beam grazing the cylinder may differ by < 1 cm
    assert np.max(err) < 1e-2
    # the crate's near face is 2 m - 0.2 m (rotated 0.3 rad) ahead of the robot
    ahead = int(np.argmin(np.abs(a._lidar_angles)))
    assert 1.7 < ra[ahead] < 1.82


def test_driving_into_a_box_counts_one_collision_and_negative_clearance() -> None:
    with World(parse_scenario(_open_scene())) as w:
        w.set_robot_wheels(4.0, 4.0)
        for _ in range(48 * 6):
            w.step_control()
        assert w.collisions == 1
        assert w.collision_log[0][1:] == ("robot", "crate")
        assert w.min_clearance <= 0.0


def test_movers_move_on_their_path_and_pause_near_an_agent() -> None:
    data = _open_scene(
        movers=[{"obstacle": "crate", "path": [[0.0, 0.0], [-1.2, 0.0]], "speed": 0.25}]
    )
    with World(parse_scenario(data)) as w:
        start = w.mover_positions()[0][1].copy()
        for _ in range(48):
            w.step_control()
        moved = w.mover_positions()[0][1]
        assert 0.2 < float(np.linalg.norm(moved - start)) < 0.3
        for _ in range(48 * 4):
            w.step_control()
        # it came within 0.3 m of the robot at (-2, 0) and stopped there
        assert w.movers[0].paused
        gap = float(np.linalg.norm(w.mover_positions()[0][1] - w.robot_state().pos_w))
        assert gap > 0.5 + 0.2  # robot half-length plus the crate: no contact
        assert w.collisions == 0


def test_camera_frame_shows_obstacles_and_both_agents() -> None:
    sc = load_scenario("case1")
    cal = CameraCalibration()
    with World(sc) as w:
        w.set_appearance(None)
        frame = w.render("good", np.random.default_rng(0))
        assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
        floor = frame[20:40, 200:220].reshape(-1, 3).mean(axis=0)

        def colour_at(xyz: tuple[float, float, float]) -> np.ndarray:
            u, v = cal.world_to_pixel(np.array([xyz]))[0]
            return frame[int(v), int(u)].astype(float)

        shelf = next(o for o in sc.obstacles if o.name == "shelf_a")
        for xyz in [
            (shelf.center[0], shelf.center[1], shelf.height),
            (-2.0, 0.0, 0.4),
            (-2.0, 0.0, 1.0),
        ]:
            assert float(np.linalg.norm(colour_at(xyz) - floor)) > 40.0, xyz
        poor = w.render("poor", np.random.default_rng(0))
        assert poor.mean() < 0.8 * frame.mean()


def test_randomised_appearance_differs_by_seed_and_repeats() -> None:
    sc = load_scenario("case2")
    frames = []
    for seed in (1, 1, 2):
        with World(sc) as w:
            w.set_appearance(seed)
            frames.append(w.render("good", np.random.default_rng(seed)))
    assert np.array_equal(frames[0], frames[1])
    assert not np.array_equal(frames[0], frames[2])


def test_lidar_angles_cover_the_full_circle() -> None:
    angles = LidarConfig().angles()
    assert len(angles) == 180 and math.isclose(angles[1] - angles[0], 2 * math.pi / 180)
