"""Training and evaluation frames for the detector, rendered by ``sim/`` with their labels.

    from evaluation.detector.data import DataConfig, build_dataset
    ds = build_dataset(DataConfig(frames=1500, seed_start=1_000_000), workers=2)
    ds.images.shape   # (1500, 240, 320, 3) uint8, half-resolution frames
    ds.labels[0]      # (MAX_OBJECTS, 8) float32 rows of LABEL_FIELDS, padded with kind = -1

Each *world* is a seeded random layout of one of the six families (``sim.scenarios.generate``)
in a headless :class:`sim.physics.world.World`. Every world gives ``frames_per_world`` frames,
each with its own look (``set_appearance`` with a seed of its own), its own lighting (good and
poor alternate), the drone and the robot put somewhere at random (so the net learns they are not
obstacles, wherever they are) and each mover somewhere along its path. Labels come from the
world itself (``World.current_obstacles``) through the camera model: for each obstacle, the
pixel of the centre of its bounding volume ``(x, y, h/2)``, the pixel of its footprint centre
``(x, y, 0)``, its floor position and height.

Seeds: training draws layout seeds from 1_000_000 up, evaluation below it, so the two never
meet. Datasets are cached as ``.npz`` under ``$SWARMVLM_CACHE`` (default ``~/.cache/swarmvlm``)
``/detector/``, keyed by their configuration.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import multiprocessing as mp
import os
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.vlm_rag.detector.model import downsample
from shared.files import atomic_write

logger = logging.getLogger(__name__)

FAMILIES: tuple[str, ...] = ("case1", "case2", "case3", "case4", "case5", "case6")
# first layout seed that training may use; evaluation seeds stay below it
TRAIN_SEED_MIN = 1_000_000
# most obstacles one frame can hold (family V: 4 tall + 1 short)
MAX_OBJECTS = 8
# columns of a label row
LABEL_FIELDS: tuple[str, ...] = ("kind", "u_mid", "v_mid", "u_floor", "v_floor", "x", "y", "h")
KIND_TALL, KIND_SHORT = 0, 1


@dataclass(frozen=True)
class DataConfig:
    """What to render."""

    # frames in the dataset [count]
    frames: int = 1500
    # first layout seed; world i uses seed_start + i [-]
    seed_start: int = TRAIN_SEED_MIN
    # frames rendered per world (each with its own look, lighting and agent placement) [count]
    frames_per_world: int = 4
    # share of frames rendered in poor light [0-1]
    poor_share: float = 0.5


@dataclass
class Dataset:
    """Half-resolution frames and their labels."""

    # frames (N, 240, 320, 3) uint8 RGB, 2x2-averaged from 640x480
    images: NDArray[np.uint8]
    # labels (N, MAX_OBJECTS, len(LABEL_FIELDS)) float32; padding rows have kind = -1
    labels: NDArray[np.float32]
    # lighting of each frame: 0 good, 1 poor (N,)
    poor: NDArray[np.uint8]
    # family index (0..5 for case1..case6) of each frame (N,)
    family: NDArray[np.uint8]
    # layout seed of each frame (N,)
    seed: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.images)


def cache_dir() -> Path:
    """Where datasets are cached: ``$SWARMVLM_CACHE/detector`` or ``~/.cache/swarmvlm/detector``."""
    root = os.environ.get("SWARMVLM_CACHE") or str(Path.home() / ".cache" / "swarmvlm")
    return Path(root) / "detector"


def label_rows(obstacles: list[Any], camera: object) -> NDArray[np.float32]:
    """Label rows (MAX_OBJECTS, 8) of ``obstacles`` (``Obstacle2D``) seen by ``camera``
    (a ``CameraCalibration``): kind, bounding-volume centre pixel, footprint-centre pixel
    [px; full resolution], floor centre [m; world] and height [m]."""
    rows = np.full((MAX_OBJECTS, len(LABEL_FIELDS)), -1.0, dtype=np.float32)
    for i, ob in enumerate(obstacles[:MAX_OBJECTS]):
        x, y = float(ob.center[0]), float(ob.center[1])
        h = float(ob.height)
        uv = camera.world_to_pixel(np.array([[x, y, h / 2], [x, y, 0.0]]))  # type: ignore[attr-defined]
        kind = KIND_TALL if ob.kind == "tall" else KIND_SHORT
        rows[i] = (kind, uv[0, 0], uv[0, 1], uv[1, 0], uv[1, 1], x, y, h)
    return rows


def place_agents(world: object, rng: np.random.Generator) -> None:
    """Put the robot, the drone and every mover of ``world`` (a ``sim.physics.world.World``)
    somewhere at random: the robot on the floor clear of obstacles, the drone in the air (often
    near the robot, as in a run), each mover anywhere along its path."""
    from sim.physics.world import World, p

    assert isinstance(world, World)
    c = world.client
    for m in world.movers:
        m.s = float(rng.uniform(0.0, m.length))
        ob = world.obstacles[m.name]
        xy = m.position()
        p.resetBasePositionAndOrientation(
            m.body,
            [float(xy[0]), float(xy[1]), ob.height / 2],
            p.getQuaternionFromEuler([0, 0, ob.yaw]),
            physicsClientId=c,
        )
    obstacles = world.current_obstacles()
    a = world.scenario.arena_geom

    def clear(xy: NDArray[np.float64], margin: float, tall_only: bool) -> bool:
        for ob in obstacles:
            if tall_only and ob.kind != "tall":
                continue
            if float(np.hypot(*(xy - ob.center_w))) < ob.radius + margin:
                return False
        return True

    robot_xy = np.array([world.scenario.start.x, world.scenario.start.y])
    for _ in range(50):
        cand = np.array(
            [rng.uniform(a.x_min + 0.6, a.x_max - 0.6), rng.uniform(a.y_min + 0.6, a.y_max - 0.6)]
        )
        if clear(cand, 0.65, tall_only=False):
            robot_xy = cand
            break
    pos, _ = p.getBasePositionAndOrientation(world.robot, physicsClientId=c)
    p.resetBasePositionAndOrientation(
        world.robot,
        [float(robot_xy[0]), float(robot_xy[1]), float(pos[2])],
        p.getQuaternionFromEuler([0, 0, float(rng.uniform(-math.pi, math.pi))]),
        physicsClientId=c,
    )
    drone_xyz = np.array([robot_xy[0], robot_xy[1], 1.0])
    for _ in range(50):
        if rng.random() < 0.4:
            cand = robot_xy + rng.normal(0.0, 0.4, 2)
        else:
            cand = np.array(
                [
                    rng.uniform(a.x_min + 0.3, a.x_max - 0.3),
                    rng.uniform(a.y_min + 0.3, a.y_max - 0.3),
                ]
            )
        z = float(np.clip(rng.normal(1.0, 0.15), 0.6, 1.5))
        if clear(cand, 0.35, tall_only=True):
            drone_xyz = np.array([cand[0], cand[1], z])
            break
    tilt = rng.normal(0.0, 0.08, 2)
    p.resetBasePositionAndOrientation(
        world.drone.body_id,
        [float(v) for v in drone_xyz],
        p.getQuaternionFromEuler(
            [float(tilt[0]), float(tilt[1]), float(rng.uniform(-math.pi, math.pi))]
        ),
        physicsClientId=c,
    )
    world.set_drone_target(drone_xyz, np.zeros(3), 0.0)


def render_world(
    task: tuple[int, int, int, float],
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8], int]:
    """Render the frames of one world: ``(world_index, seed, n_frames, poor_share)`` ->
    (images (n, 240, 320, 3), labels (n, MAX_OBJECTS, 8), poor flags (n,), family index)."""
    from sim.physics.world import World
    from sim.scenarios.generate import generate

    index, seed, n, poor_share = task
    fam = index % len(FAMILIES)
    rng = np.random.default_rng([seed, 7])
    scenario = generate(FAMILIES[fam], seed)
    images = np.zeros((n, 240, 320, 3), dtype=np.uint8)
    labels = np.zeros((n, MAX_OBJECTS, len(LABEL_FIELDS)), dtype=np.float32)
    poor = np.zeros(n, dtype=np.uint8)
    with World(scenario) as world:
        for k in range(n):
            world.set_appearance(int(rng.integers(0, 2**31 - 1)))
            place_agents(world, rng)
            lighting = "poor" if rng.random() < poor_share else "good"
            frame = world.render(lighting, rng)
            images[k] = downsample(frame)
            labels[k] = label_rows(world.current_obstacles(), world.cfg.camera)
            poor[k] = lighting == "poor"
    return images, labels, poor, fam


def _tasks(cfg: DataConfig) -> Iterator[tuple[int, int, int, float]]:
    n_worlds = math.ceil(cfg.frames / cfg.frames_per_world)
    for i in range(n_worlds):
        n = min(cfg.frames_per_world, cfg.frames - i * cfg.frames_per_world)
        yield i, cfg.seed_start + i, n, cfg.poor_share


def _cache_path(cfg: DataConfig) -> Path:
    key = hashlib.sha1(json.dumps(asdict(cfg), sort_keys=True).encode()).hexdigest()[:10]
    return cache_dir() / f"frames-{cfg.frames}-s{cfg.seed_start}-{key}.npz"


def build_dataset(
    cfg: DataConfig, workers: int = 2, use_cache: bool = True, progress: bool = True
) -> Dataset:
    """Render (or load from the cache) the dataset ``cfg`` describes, with ``workers`` processes."""
    from tqdm import tqdm

    path = _cache_path(cfg)
    if use_cache and path.exists():
        logger.info("loading cached dataset %s", path)
        with np.load(path) as z:
            return Dataset(z["images"], z["labels"], z["poor"], z["family"], z["seed"])
    tasks = list(_tasks(cfg))
    parts: list[tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8], int]] = []
    bar = tqdm(total=cfg.frames, desc="rendering", unit="frame", disable=not progress)
    if workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers) as pool:
            for part in pool.imap(render_world, tasks, chunksize=4):
                parts.append(part)
                bar.update(len(part[0]))
    else:
        for t in tasks:
            parts.append(render_world(t))
            bar.update(len(parts[-1][0]))
    bar.close()
    ds = Dataset(
        images=np.concatenate([q[0] for q in parts]),
        labels=np.concatenate([q[1] for q in parts]),
        poor=np.concatenate([q[2] for q in parts]),
        family=np.concatenate([np.full(len(q[0]), q[3], dtype=np.uint8) for q in parts]),
        seed=np.concatenate(
            [np.full(len(q[0]), t[1], dtype=np.int64) for q, t in zip(parts, tasks, strict=True)]
        ),
    )
    if use_cache:
        arrays = asdict_ds(ds)
        atomic_write(path, lambda fh: np.savez(fh, **arrays))  # type: ignore[arg-type]
        logger.info("cached %d frames in %s", len(ds), path)
    return ds


def asdict_ds(ds: Dataset) -> dict[str, NDArray[np.generic]]:
    return {
        "images": ds.images,
        "labels": ds.labels,
        "poor": ds.poor,
        "family": ds.family,
        "seed": ds.seed,
    }
