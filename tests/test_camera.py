"""The top-down camera: its pinhole model against PyBullet, and real renders of a tiny scene.

The scene (DIRECT mode, CPU renderer): a box floor whose top is z = 0, a tall box
0.4 x 0.4 x 1.8 m at (2, 1), a short box 0.5 x 0.4 x 0.3 m at (-2, -1) and a small dark box
standing in for the drone at (0, 0, 1).
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
from numpy.typing import NDArray
from PIL import Image

from shared.camera_model import CameraCalibration
from sim.physics.appearance import (
    Appearance,
    BodyIds,
    TextureSpec,
    apply_appearance,
    box_visual_shape,
    sample_appearance,
    texture_image,
)
from sim.physics.camera import LIGHTING_PRESETS, TopDownCamera, decode_png, encode_png, save_png

pytestmark = pytest.mark.sim

TALL_XY = (2.0, 1.0)
TALL_HALF = (0.2, 0.2, 0.9)
SHORT_XY = (-2.0, -1.0)
SHORT_HALF = (0.25, 0.2, 0.15)
DRONE_POS = (0.0, 0.0, 1.0)
DRONE_HALF = (0.15, 0.15, 0.04)


@dataclass
class Scene:
    client: int
    bodies: BodyIds
    appearance: Appearance


def _box(
    client: int,
    half: tuple[float, float, float],
    pos: tuple[float, float, float],
    visual: int | None = None,
) -> int:
    if visual is None:
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    return int(p.createMultiBody(0.0, collision, visual, basePosition=pos, physicsClientId=client))


@pytest.fixture(scope="module")
def scene() -> Iterator[Scene]:
    client = p.connect(p.DIRECT)
    try:
        floor = _box(client, (6.0, 5.0, 0.01), (0.0, 0.0, -0.01))
        tall = _box(client, TALL_HALF, (*TALL_XY, TALL_HALF[2]))
        short = _box(client, SHORT_HALF, (*SHORT_XY, SHORT_HALF[2]))
        drone = _box(client, DRONE_HALF, DRONE_POS)
        bodies = BodyIds(floor, [], {"tall_0": tall}, {"short_0": short}, drone, None)
        look = sample_appearance(0, ["tall_0"], ["short_0"], randomize=False)
        apply_appearance(client, bodies, look)
        yield Scene(client, bodies, look)
    finally:
        p.disconnect(physicsClientId=client)


@pytest.fixture(scope="module")
def camera() -> TopDownCamera:
    return TopDownCamera(CameraCalibration())


def _luminance(img: NDArray[np.uint8]) -> NDArray[np.float64]:
    rgb = img.astype(np.float64)
    y: NDArray[np.float64] = 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]
    return y


def _patch(img: NDArray[np.uint8], uv: NDArray[np.float64], r: int = 1) -> NDArray[np.float64]:
    """Median RGB of the (2r+1)^2 pixels around the pixel that holds uv."""
    u, v = int(math.floor(uv[0])), int(math.floor(uv[1]))
    block = img[v - r : v + r + 1, u - r : u + r + 1].reshape(-1, 3).astype(np.float64)
    out: NDArray[np.float64] = np.median(block, axis=0)
    return out


def _cosine(a: NDArray[np.float64], b: tuple[float, ...]) -> float:
    bb = np.asarray(b[:3], dtype=np.float64)
    return float(a @ bb / (np.linalg.norm(a) * np.linalg.norm(bb)))


# -- the pinhole model ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cal",
    [CameraCalibration(), CameraCalibration(position=(0.4, -0.3, 6.0), yaw=0.6, fov_v_deg=45.0)],
)
def test_matrices_equal_pybullets(cal: CameraCalibration) -> None:
    eye = np.array(cal.position)
    up = [-math.sin(cal.yaw), math.cos(cal.yaw), 0.0]
    view = p.computeViewMatrix(eye.tolist(), (eye - [0.0, 0.0, 1.0]).tolist(), up)
    proj = p.computeProjectionMatrixFOV(cal.fov_v_deg, cal.width / cal.height, cal.near, cal.far)
    # pybullet computes in float32
    np.testing.assert_allclose(cal.view_matrix(), view, atol=1e-6)
    np.testing.assert_allclose(cal.projection_matrix(), proj, atol=1e-6)
    assert len(cal.view_matrix()) == 16 and len(cal.projection_matrix()) == 16

    # pybullet's own pipeline (clip -> NDC -> viewport) lands where world_to_pixel says
    pts = np.array([[0.0, 0.0, 0.0], [1.5, -2.0, 0.0], [-3.0, 2.5, 1.2]])
    m = np.array(proj).reshape(4, 4).T @ np.array(view).reshape(4, 4).T
    clip = np.c_[pts, np.ones(3)] @ m.T
    ndc = clip[:, :2] / clip[:, 3:]
    uv_gl = np.c_[(ndc[:, 0] + 1) / 2 * cal.width, (1 - ndc[:, 1]) / 2 * cal.height]
    np.testing.assert_allclose(cal.world_to_pixel(pts), uv_gl, atol=1e-3)


def test_world_to_pixel_axes() -> None:
    cal = CameraCalibration()
    uv = cal.world_to_pixel([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(uv[0], [320.0, 240.0], atol=1e-9)
    assert uv[1, 0] > 320.0 and uv[1, 1] == pytest.approx(240.0)  # +x is image right
    assert uv[2, 1] < 240.0 and uv[2, 0] == pytest.approx(320.0)  # +y is image up
    # a point above the floor shows farther from the centre (parallax r*h/(H-h))
    high = cal.world_to_pixel([[1.0, 0.0, 1.0]])[0]
    assert high[0] - 320.0 == pytest.approx((uv[1, 0] - 320.0) * 7.0 / 6.0)
    fx, fy, cx, cy = cal.intrinsics()
    assert fx == fy == pytest.approx(240.0 / math.tan(math.radians(30.0)))
    assert (cx, cy) == (320.0, 240.0)
    assert np.isnan(cal.world_to_pixel([[0.0, 0.0, 8.0]])).all()  # behind the camera


@pytest.mark.parametrize("z", [0.0, 0.3])
def test_pixel_to_floor_inverts_world_to_pixel(z: float) -> None:
    rng = np.random.default_rng(3)
    for cal in (CameraCalibration(), CameraCalibration(position=(1.0, 0.5, 7.5), yaw=-0.4)):
        xy = rng.uniform([-5.0, -3.8], [5.0, 3.8], size=(200, 2))
        uv = cal.world_to_pixel(np.c_[xy, np.full(200, z)])
        np.testing.assert_allclose(cal.pixel_to_floor(uv, z=z), xy, atol=1e-6)


def test_visible_floor_extent() -> None:
    cal = CameraCalibration()
    width_m, height_m = cal.floor_extent()
    assert width_m == pytest.approx(10.8, abs=0.1)
    assert height_m == pytest.approx(8.1, abs=0.1)
    corners = cal.pixel_to_floor([[0.0, 0.0], [640.0, 480.0]])
    np.testing.assert_allclose(
        corners, [[-width_m / 2, height_m / 2], [width_m / 2, -height_m / 2]]
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"width": 0}, "positive"),
        ({"height": -4}, "positive"),
        ({"fov_v_deg": 180.0}, "field of view"),
        ({"fov_v_deg": 0.0}, "field of view"),
        ({"near": 5.0, "far": 1.0}, "near < far"),
        ({"near": 0.0}, "near < far"),
    ],
)
def test_calibration_rejects_bad_values(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CameraCalibration(**kwargs)  # type: ignore[arg-type]


# -- renders ----------------------------------------------------------------------------------


def test_box_tops_show_the_boxes_colours(scene: Scene, camera: TopDownCamera) -> None:
    img = camera.render(scene.client, "good", scene.appearance, np.random.default_rng(0))
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    cal = camera.calibration
    floor = _patch(img, cal.world_to_pixel([[0.0, -3.0, 0.0]])[0])
    assert _cosine(floor, scene.appearance.floor_rgba) > 0.995
    for xy, top, rgba in (
        (SHORT_XY, 2 * SHORT_HALF[2], scene.appearance.short_rgba["short_0"]),
        (TALL_XY, 2 * TALL_HALF[2], scene.appearance.tall_rgba["tall_0"]),
    ):
        px = _patch(img, cal.world_to_pixel([[*xy, top]])[0])
        assert _cosine(px, rgba) > 0.99, (xy, px, rgba)
        assert _cosine(px, scene.appearance.floor_rgba) < 0.95
        assert np.abs(px - floor).max() > 40.0
    drone = _patch(img, cal.world_to_pixel([[*DRONE_POS[:2], DRONE_POS[2] + DRONE_HALF[2]]])[0])
    assert drone.max() < 60.0  # the drone shows, dark


def test_poor_is_darker_flatter_and_noisier(scene: Scene, camera: TopDownCamera) -> None:
    good = camera.render(scene.client, "good", scene.appearance, np.random.default_rng(1))
    poor = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(1))
    y_good, y_poor = _luminance(good), _luminance(poor)
    assert y_poor.mean() <= 0.7 * y_good.mean()
    assert y_poor.std() < y_good.std()

    # lower contrast even with the noise averaged out (8x8 blocks)
    def blocks(y: NDArray[np.float64]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = y.reshape(60, 8, 80, 8).mean(axis=(1, 3))
        return out

    assert blocks(y_poor).std() < 0.8 * blocks(y_good).std()
    # colour cast: poor is warmer (less blue relative to red)
    assert poor[..., 2].mean() / poor[..., 0].mean() < good[..., 2].mean() / good[..., 0].mean()
    # noisier: the difference of two frames with different noise seeds
    poor2 = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(2))
    good2 = camera.render(scene.client, "good", scene.appearance, np.random.default_rng(2))
    d_poor = (poor.astype(float) - poor2).std()
    d_good = (good.astype(float) - good2).std()
    assert d_poor > 3.0 * d_good
    assert LIGHTING_PRESETS["poor"].noise_std > LIGHTING_PRESETS["good"].noise_std


def test_same_rng_seed_same_frame(scene: Scene, camera: TopDownCamera) -> None:
    a = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(7))
    b = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(7))
    c = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # without a generator, the camera's own seeded one: reproducible across cameras
    first = TopDownCamera(seed=4).render(scene.client, "poor", scene.appearance)
    again = TopDownCamera(seed=4).render(scene.client, "poor", scene.appearance)
    np.testing.assert_array_equal(first, again)


def test_unknown_lighting_is_rejected(scene: Scene, camera: TopDownCamera) -> None:
    with pytest.raises(ValueError, match="unknown lighting"):
        camera.render(scene.client, "dusk", scene.appearance)  # type: ignore[arg-type]


# -- appearance -------------------------------------------------------------------------------


def test_sample_appearance_is_deterministic_per_seed() -> None:
    tall, short = ["tall_0", "tall_1"], ["short_0", "short_1", "short_2"]
    a = sample_appearance(11, tall, short)
    assert a == sample_appearance(11, tall, short)
    assert a == sample_appearance(11, tall[::-1], short[::-1])  # independent of list order
    others = [sample_appearance(s, tall, short) for s in (12, 13, 14)]
    assert all(o != a for o in others)
    assert len({o.tall_rgba["tall_0"] for o in [a, *others]}) == 4
    for look in [a, *others]:
        assert set(look.tall_rgba) == set(tall) and set(look.short_rgba) == set(short)
        colours = [*look.tall_rgba.values(), *look.short_rgba.values(), look.floor_rgba]
        assert all(0.0 <= c <= 1.0 for rgba in colours for c in rgba)
        assert math.isclose(float(np.linalg.norm(look.light_direction)), 1.0, rel_tol=1e-5)
        assert look.light_direction[2] > 0.7  # 50-75 deg above the horizon
    with pytest.raises(ValueError, match="more than once"):
        sample_appearance(1, ["a"], ["a"])


def test_default_look_is_fixed() -> None:
    a = sample_appearance(1, ["t"], ["s"], randomize=False)
    assert a == sample_appearance(99, ["t"], ["s"], randomize=False)
    r, g, b, _ = a.tall_rgba["t"]
    assert b > r and b > g  # blue shelving
    r, g, b, _ = a.short_rgba["s"]
    assert r > g > b  # brown-orange box
    assert a.obstacle_textures == {} and a.floor_texture is None


def test_textures_show_on_mesh_boxes_only() -> None:
    spec = TextureSpec("pallet", cells=4, seed=5)
    pattern = texture_image(spec)
    assert pattern.shape == (128, 128, 3) and pattern.dtype == np.uint8
    np.testing.assert_array_equal(pattern, texture_image(spec))

    client = p.connect(p.DIRECT)
    try:
        half = (0.8, 0.8, 0.15)
        mesh = _box(client, half, (-2.0, 0.0, 0.15), box_visual_shape(client, half))
        prim = _box(client, half, (2.0, 0.0, 0.15))
        floor = _box(client, (6.0, 5.0, 0.01), (0.0, 0.0, -0.01))
        base = sample_appearance(0, [], ["mesh", "prim"], randomize=False)
        look = replace(base, obstacle_textures={"mesh": spec, "prim": spec}, shadow=False)
        apply_appearance(client, BodyIds(floor, [], {}, {"mesh": mesh, "prim": prim}), look)
        img = TopDownCamera().render(client, "good", look, np.random.default_rng(0))
        cal = CameraCalibration()

        def top_std(x: float) -> float:
            corners = cal.world_to_pixel([[x - 0.6, 0.6, 0.3], [x + 0.6, -0.6, 0.3]])
            (u0, v0), (u1, v1) = corners.astype(int)
            return float(_luminance(img[v0:v1, u0:u1]).std())

        assert top_std(-2.0) > 10.0  # slats and gaps
        assert top_std(2.0) < 3.0  # a primitive box takes the colour only
    finally:
        p.disconnect(physicsClientId=client)


def test_missing_obstacle_colour_is_an_error(scene: Scene) -> None:
    look = sample_appearance(3, ["tall_0"], [])
    with pytest.raises(ValueError, match="short_0"):
        apply_appearance(scene.client, scene.bodies, look)


# -- PNG --------------------------------------------------------------------------------------


def test_png_round_trip(scene: Scene, camera: TopDownCamera, tmp_path: Path) -> None:
    frame = camera.render(scene.client, "poor", scene.appearance, np.random.default_rng(0))
    data = encode_png(frame)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(io.BytesIO(data)) as im:
        np.testing.assert_array_equal(np.asarray(im), frame)
    np.testing.assert_array_equal(decode_png(data), frame)

    path = save_png(frame, tmp_path / "frames" / "f0.png")
    assert [f.name for f in path.parent.iterdir()] == ["f0.png"]  # no temp file left behind
    np.testing.assert_array_equal(decode_png(path.read_bytes()), frame)
    with pytest.raises(ValueError, match="RGB image"):
        encode_png(frame[..., 0])
