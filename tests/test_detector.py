"""The detector backend: packaged weights, counts on fresh frames, floor positions, motion, and a
tiny training run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from services.vlm_rag.backends.detector import DEFAULT_WEIGHTS, DetectorBackend, build  # noqa: E402
from shared.camera_model import CameraCalibration  # noqa: E402

# fresh evaluation seeds (training uses >= 1_000_000); one layout per family
FRESH = [
    ("case1", 917),
    ("case2", 918),
    ("case3", 919),
    ("case4", 920),
    ("case5", 921),
    ("case6", 922),
]


@pytest.fixture(scope="module")
def backend() -> DetectorBackend:
    be = build(CameraCalibration(), {"threads": 1})
    be.load()
    return be


def _world_frame(family: str, seed: int, lighting: str):  # type: ignore[no-untyped-def]
    from evaluation.detector.data import place_agents
    from sim.physics.world import World
    from sim.scenarios.generate import generate

    world = World(generate(family, seed))
    world.set_appearance(seed)
    place_agents(world, np.random.default_rng(seed))
    return world, world.render(lighting, np.random.default_rng(seed))


def test_packaged_weights_load_and_are_small() -> None:
    assert DEFAULT_WEIGHTS.is_file()
    assert DEFAULT_WEIGHTS.stat().st_size <= 10 * 2**20
    blob = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert "state_dict" in blob


def test_forward_output_shapes() -> None:
    from services.vlm_rag.detector.model import DetectorNet, decode

    net = DetectorNet().eval()
    with torch.inference_mode():
        out = net(torch.rand(2, 3, 240, 320))
    assert out.shape == (2, 5, 60, 80)
    assert all(d.kind in ("tall", "short") for d in decode(out[0], 0.01))


def test_wrong_frame_shape_raises(backend: DetectorBackend) -> None:
    with pytest.raises(ValueError, match="640x480"):
        backend.describe([np.zeros((240, 320, 3), dtype=np.uint8)])
    with pytest.raises(ValueError):
        backend.describe([np.zeros((480, 640), dtype=np.uint8)])
    with pytest.raises(ValueError):
        backend.describe([])


def test_unknown_weights_path_is_a_backend_error(tmp_path: Path) -> None:
    from services.vlm_rag.backends.base import BackendError

    be = build(CameraCalibration(), {"weights": str(tmp_path / "none.pt")})
    with pytest.raises(BackendError):
        be.load()


@pytest.mark.sim
def test_counts_and_floor_on_fresh_frames(backend: DetectorBackend) -> None:
    """Unseen layouts of every family, both lightings (drone and robot in view, never counted):
    the tall/short counts are exactly right on most frames (the held-out rate is about 0.8, see
    MODEL_CARD.md; the misses are tall obstacles that touch), and every detection that lies near
    an obstacle of its kind sits within 0.25 m of its footprint centre."""
    right = 0
    total = 0
    for family, seed in FRESH:
        for lighting in ("good", "poor"):
            world, frame = _world_frame(family, seed, lighting)
            with world:
                truth = world.current_obstacles()
            scene = backend.describe([frame])
            assert scene.moving is None
            total += 1
            right += (scene.tall, scene.short) == (
                sum(o.kind == "tall" for o in truth),
                sum(o.kind == "short" for o in truth),
            )
            for ob in scene.obstacles:
                d = min(
                    (
                        float(np.hypot(ob.floor_m[0] - t.center[0], ob.floor_m[1] - t.center[1]))
                        for t in truth
                        if t.kind == ob.kind
                    ),
                    default=9.0,
                )
                assert d > 0.5 or d < 0.25, (family, seed, lighting, ob, truth)
    assert right >= 0.7 * total, f"counts right on {right} of {total} fresh frames"


@pytest.mark.sim
def test_drone_and_robot_alone_are_not_obstacles(backend: DetectorBackend) -> None:
    """A layout's obstacles removed from view: the agents alone give an empty scene."""
    from sim.physics.world import p

    world, _ = _world_frame("case1", 930, "good")
    with world:
        for body in world.bodies.values():
            p.resetBasePositionAndOrientation(
                body, [0.0, 0.0, -5.0], [0, 0, 0, 1], physicsClientId=world.client
            )
        frame = world.render("good", np.random.default_rng(0))
    scene = backend.describe([frame])
    assert (scene.tall, scene.short) == (0, 0)


@pytest.mark.sim
def test_case4_two_frames_mark_the_mover(backend: DetectorBackend) -> None:
    """Two frames 1 s apart: the mover is moving, the static obstacles are not. The layout is
    one whose three obstacles the detector sees (this tests the motion step; how often it
    sees them is perception-eval's to measure)."""
    world, first = _world_frame("case4", 928, "good")
    with world:
        mover_names = {m.name for m in world.movers}
        for _ in range(48):
            world.step_control()
        second = world.render("good", np.random.default_rng(1))
        now = {o.name: o for o in world.current_obstacles()}
    scene = backend.describe([first, second])
    assert (scene.tall, scene.short) == (1, 2)
    assert scene.moving == len(mover_names) == 1
    for ob in scene.obstacles:
        nearest = min(
            now.values(),
            key=lambda t: float(np.hypot(ob.floor_m[0] - t.center[0], ob.floor_m[1] - t.center[1])),
        )
        assert ob.moving == (nearest.name in mover_names), (ob, nearest)


@pytest.mark.sim
def test_tiny_training_run_writes_loadable_weights(tmp_path: Path) -> None:
    from evaluation.detector.data import Dataset, render_world
    from evaluation.detector.train import TrainConfig, train
    from services.vlm_rag.detector.model import load_net

    images, labels, poor, fam = render_world((0, 1_000_000, 4, 0.5))
    ds = Dataset(images, labels, poor, np.full(4, fam, np.uint8), np.full(4, 1_000_000))
    out = tmp_path / "w" / "detector.pt"
    meta = train(
        TrainConfig(frames=4, epochs=1, batch=4, threads=1, out=out), dataset=ds, progress=False
    )
    assert out.is_file() and meta["frames"] == 4
    net, saved = load_net(out)
    assert saved["frames"] == 4
    be = DetectorBackend(CameraCalibration(), weights=out)
    be.load()
    frame = np.zeros((480, 640, 3), dtype=np.uint8)
    assert be.describe([frame]).moving is None
