"""Randomised appearance of the warehouse: colours, textures and light, one look per seed.

The perception model must not learn "blue means tall". :func:`sample_appearance` draws a
plausible warehouse look from a seed (floor, walls, each obstacle's colour and an occasional
texture, the light's direction and colour, shadows on or off); :func:`apply_appearance` paints it
onto the PyBullet bodies. Tall and short palettes overlap in part (orange racking beams and orange
boxes, blue racking and blue crates), so a classifier has to use size, shading and parallax too.

Example::

    look = sample_appearance(seed=7, tall_names=["tall_0"], short_names=["short_0"])
    apply_appearance(client, BodyIds(floor, walls, {"tall_0": t}, {"short_0": s}, drone, robot),
                     look)

Determinism: the look depends only on the seed, the names and their kinds (never on the order of
the name lists, the machine or the process). Each obstacle draws from its own generator seeded by
``(seed, crc32(name), kind)``; the global choices draw from ``default_rng(seed)``.

Textures are greyscale patterns (values in [0, 1]) that the renderer multiplies by the body's
RGBA, so the RGBA stays the colour the body shows. They are generated with numpy, written once as
PNG files to a cache folder (``$SWARMVLM_TEXTURE_DIR``, else ``<tmp>/swarmvlm-textures``) and
loaded with ``pybullet.loadTexture``. PyBullet's primitive boxes (``GEOM_BOX``) carry no usable
texture coordinates (the renderer samples one arbitrary texel), so :func:`apply_appearance` gives
them their colour only; a box built with :func:`box_visual_shape` (a mesh with per-face UVs) shows
its pattern once per face, and ``plane.urdf``'s mesh repeats a floor pattern, which therefore
tiles seamlessly.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from shared.files import atomic_write
from sim.physics.quiet import import_pybullet

p = import_pybullet()

logger = logging.getLogger(__name__)

RGB = tuple[float, float, float]
RGBA = tuple[float, float, float, float]
TextureKind = Literal["concrete", "tiles", "cardboard", "pallet", "checker", "stripes"]
ObstacleKind = Literal["tall", "short"]

TEXTURE_KINDS: tuple[TextureKind, ...] = (
    "concrete",
    "tiles",
    "cardboard",
    "pallet",
    "checker",
    "stripes",
)
# bump when a pattern generator changes, so stale cached PNGs are not reused
_TEXTURE_VERSION = 1

# -- palettes (linear RGB in [0, 1]) ----------------------------------------------------------

# shelving, racking, pillars
TALL_PALETTE: tuple[RGB, ...] = (
    (0.55, 0.57, 0.60),  # galvanised steel
    (0.35, 0.37, 0.40),  # dark steel
    (0.16, 0.30, 0.60),  # blue racking upright
    (0.25, 0.42, 0.70),  # light blue racking
    (0.80, 0.42, 0.12),  # orange racking beam (overlaps the boxes)
    (0.68, 0.68, 0.65),  # concrete pillar
    (0.22, 0.45, 0.30),  # green shelving
)
# boxes, pallets, crates, totes
SHORT_PALETTE: tuple[RGB, ...] = (
    (0.60, 0.42, 0.24),  # cardboard
    (0.72, 0.55, 0.35),  # kraft, light
    (0.85, 0.48, 0.15),  # orange box
    (0.70, 0.58, 0.40),  # pallet wood
    (0.20, 0.35, 0.62),  # blue plastic crate (overlaps the racking)
    (0.70, 0.18, 0.15),  # red tote
    (0.45, 0.45, 0.47),  # grey tote
)
FLOOR_PALETTE: tuple[RGB, ...] = (
    (0.72, 0.72, 0.70),  # light concrete
    (0.60, 0.60, 0.58),  # concrete
    (0.50, 0.52, 0.52),  # dark concrete
    (0.45, 0.55, 0.50),  # green-grey epoxy
    (0.62, 0.62, 0.68),  # blue-grey epoxy
)
WALL_PALETTE: tuple[RGB, ...] = (
    (0.90, 0.90, 0.88),  # off-white
    (0.75, 0.76, 0.78),  # light grey
    (0.88, 0.84, 0.68),  # pale yellow
    (0.60, 0.66, 0.75),  # blue-grey cladding
)

# the fixed look (randomize=False)
DEFAULT_TALL_RGBA: RGBA = (0.20, 0.32, 0.58, 1.0)
DEFAULT_SHORT_RGBA: RGBA = (0.66, 0.40, 0.16, 1.0)
DEFAULT_FLOOR_RGBA: RGBA = (0.72, 0.72, 0.70, 1.0)
DEFAULT_WALL_RGBA: RGBA = (0.85, 0.85, 0.83, 1.0)
DEFAULT_DRONE_RGBA: RGBA = (0.10, 0.10, 0.11, 1.0)
# unit vector towards the light [world]: azimuth ~31 deg, elevation ~58 deg
DEFAULT_LIGHT_DIRECTION: tuple[float, float, float] = (0.4495, 0.2697, 0.8513)
DEFAULT_LIGHT_COLOR: RGB = (1.0, 1.0, 1.0)

# probability that an obstacle gets a texture pattern
_OBSTACLE_TEXTURE_P = 0.4
_TALL_TEXTURES: tuple[TextureKind, ...] = ("stripes", "checker")
_SHORT_TEXTURES: tuple[TextureKind, ...] = ("cardboard", "pallet", "checker")
_FLOOR_TEXTURES: tuple[TextureKind | None, ...] = (None, "concrete", "tiles")


@dataclass(frozen=True)
class TextureSpec:
    """A generated greyscale texture: a pattern kind, its repeat count and its noise seed."""

    # pattern, one of TEXTURE_KINDS
    kind: TextureKind
    # repeats of the pattern across the image (tiles, slats, squares, bands) [count]
    cells: int
    # seed of the pattern's noise
    seed: int
    # side of the square image [px]
    size: int = 128

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise ValueError(f"texture kind must be one of {TEXTURE_KINDS}, got {self.kind!r}")
        if self.cells < 1:
            raise ValueError(f"texture cells must be at least 1, got {self.cells}")
        if self.seed < 0:
            raise ValueError(f"texture seed must be non-negative, got {self.seed}")
        if not (8 <= self.size <= 2048):
            raise ValueError(f"texture size must lie in [8, 2048] px, got {self.size}")

    @property
    def filename(self) -> str:
        return f"{self.kind}-c{self.cells}-s{self.seed}-{self.size}px-v{_TEXTURE_VERSION}.png"


@dataclass(frozen=True)
class Appearance:
    """One look of the scene. Colours are linear RGBA in [0, 1].

    Frozen but holding dicts: compare with ``==``, do not hash.
    """

    # floor colour (multiplies the floor texture, if any)
    floor_rgba: RGBA
    # floor pattern; None paints the floor a plain colour (and removes plane.urdf's checker)
    floor_texture: TextureSpec | None
    # colour of every wall
    wall_rgba: RGBA
    # colour of each tall obstacle, by obstacle name
    tall_rgba: dict[str, RGBA]
    # colour of each short obstacle, by obstacle name
    short_rgba: dict[str, RGBA]
    # pattern of the obstacles that have one, by obstacle name (a subset of the names)
    obstacle_textures: dict[str, TextureSpec]
    # colour of the drone (every link)
    drone_rgba: RGBA
    # colour of the robot's base link; None keeps the model's own look
    robot_rgba: RGBA | None
    # unit vector from the scene towards the light [world frame], (3,)
    light_direction: tuple[float, float, float]
    # light colour, per channel in [0, 1]
    light_color: RGB
    # whether the renderer casts shadows
    shadow: bool
    # the seed it was drawn from; None for the fixed default look
    seed: int | None = None
    # names the look was drawn for, by kind (for error messages and records)
    kinds: dict[str, ObstacleKind] = field(default_factory=dict)

    def obstacle_rgba(self, name: str) -> RGBA:
        """Colour of an obstacle by name, whatever its kind."""
        if name in self.tall_rgba:
            return self.tall_rgba[name]
        if name in self.short_rgba:
            return self.short_rgba[name]
        raise KeyError(f"no colour for obstacle {name!r}; known: {sorted(self.kinds)}")


@dataclass
class BodyIds:
    """PyBullet body ids of what the camera sees."""

    # the floor body (a box or plane.urdf)
    floor: int
    # the wall bodies
    walls: list[int]
    # tall obstacle bodies, by obstacle name
    tall: dict[str, int]
    # short obstacle bodies, by obstacle name
    short: dict[str, int]
    # the drone, if spawned
    drone: int | None = None
    # the ground robot, if spawned
    robot: int | None = None


# -- sampling ---------------------------------------------------------------------------------


def _jitter(rng: np.random.Generator, base: RGB, brightness: float, spread: float) -> RGBA:
    """A palette colour with random brightness (x U(1-b, 1+b)) and per-channel noise."""
    scale = rng.uniform(1.0 - brightness, 1.0 + brightness)
    noise = rng.normal(0.0, spread, size=3)
    rgb = np.clip(np.asarray(base) * scale + noise, 0.03, 0.97)
    return (round(float(rgb[0]), 4), round(float(rgb[1]), 4), round(float(rgb[2]), 4), 1.0)


def _obstacle_rng(seed: int, name: str, kind: ObstacleKind) -> np.random.Generator:
    kind_code = 1 if kind == "tall" else 2
    return np.random.default_rng([seed, zlib.crc32(name.encode("utf-8")), kind_code])


def _check_names(tall_names: Iterable[str], short_names: Iterable[str]) -> dict[str, ObstacleKind]:
    kinds: dict[str, ObstacleKind] = {}
    groups: tuple[tuple[ObstacleKind, Iterable[str]], ...] = (
        ("tall", tall_names),
        ("short", short_names),
    )
    for kind, names in groups:
        for name in names:
            if name in kinds:
                raise ValueError(f"obstacle name {name!r} appears more than once")
            kinds[name] = kind
    return kinds


def default_appearance(tall_names: Iterable[str], short_names: Iterable[str]) -> Appearance:
    """The fixed look: blue-grey shelving, brown-orange boxes, plain concrete floor."""
    kinds = _check_names(tall_names, short_names)
    return Appearance(
        floor_rgba=DEFAULT_FLOOR_RGBA,
        floor_texture=None,
        wall_rgba=DEFAULT_WALL_RGBA,
        tall_rgba={n: DEFAULT_TALL_RGBA for n, k in kinds.items() if k == "tall"},
        short_rgba={n: DEFAULT_SHORT_RGBA for n, k in kinds.items() if k == "short"},
        obstacle_textures={},
        drone_rgba=DEFAULT_DRONE_RGBA,
        robot_rgba=None,
        light_direction=DEFAULT_LIGHT_DIRECTION,
        light_color=DEFAULT_LIGHT_COLOR,
        # the fixed look renders without shadows: they cost the CPU renderer about half
        # as much again (bench/camera_cost.py)
        shadow=False,
        seed=None,
        kinds=kinds,
    )


def sample_appearance(
    seed: int, tall_names: list[str], short_names: list[str], randomize: bool = True
) -> Appearance:
    """Draw the look of a scene from ``seed``; ``randomize=False`` gives the fixed default look.

    Same seed, same names -> the same look on any machine. Light: azimuth uniform, elevation
    uniform in [50, 75] deg (shadows stay inside the renderer's shadow map), colour between warm
    and cool white. Shadows on with probability 0.7. About 40 % of the obstacles get a pattern.
    """
    if not randomize:
        return default_appearance(tall_names, short_names)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"appearance seed must be a non-negative integer, got {seed!r}")
    kinds = _check_names(tall_names, short_names)
    rng = np.random.default_rng(seed)

    floor_base = FLOOR_PALETTE[int(rng.integers(len(FLOOR_PALETTE)))]
    floor_rgba = _jitter(rng, floor_base, 0.08, 0.015)
    floor_kind = _FLOOR_TEXTURES[int(rng.integers(len(_FLOOR_TEXTURES)))]
    floor_texture = (
        None
        if floor_kind is None
        else TextureSpec(floor_kind, cells=int(rng.integers(4, 9)), seed=int(rng.integers(2**31)))
    )
    wall_rgba = _jitter(rng, WALL_PALETTE[int(rng.integers(len(WALL_PALETTE)))], 0.05, 0.015)
    drone_grey = float(rng.uniform(0.06, 0.2))
    drone_rgba: RGBA = (
        round(drone_grey, 4),
        round(drone_grey, 4),
        round(drone_grey * 1.05, 4),
        1.0,
    )

    azimuth = float(rng.uniform(0.0, 2.0 * math.pi))
    elevation = math.radians(float(rng.uniform(50.0, 75.0)))
    light_direction = (
        round(math.cos(elevation) * math.cos(azimuth), 6),
        round(math.cos(elevation) * math.sin(azimuth), 6),
        round(math.sin(elevation), 6),
    )
    warmth = float(rng.uniform(-1.0, 1.0))  # -1 cool, +1 warm
    light = np.array([1.0 + 0.06 * warmth, 1.0, 1.0 - 0.12 * warmth])
    light /= light.max()
    light_color: RGB = (round(light[0], 4), round(light[1], 4), round(light[2], 4))
    shadow = bool(rng.random() < 0.7)

    tall_rgba: dict[str, RGBA] = {}
    short_rgba: dict[str, RGBA] = {}
    textures: dict[str, TextureSpec] = {}
    for name, kind in kinds.items():
        orng = _obstacle_rng(seed, name, kind)
        palette = TALL_PALETTE if kind == "tall" else SHORT_PALETTE
        rgba = _jitter(orng, palette[int(orng.integers(len(palette)))], 0.12, 0.03)
        (tall_rgba if kind == "tall" else short_rgba)[name] = rgba
        if orng.random() < _OBSTACLE_TEXTURE_P:
            choices = _TALL_TEXTURES if kind == "tall" else _SHORT_TEXTURES
            tex_kind = choices[int(orng.integers(len(choices)))]
            textures[name] = TextureSpec(
                tex_kind, cells=int(orng.integers(2, 7)), seed=int(orng.integers(2**31))
            )

    return Appearance(
        floor_rgba=floor_rgba,
        floor_texture=floor_texture,
        wall_rgba=wall_rgba,
        tall_rgba=tall_rgba,
        short_rgba=short_rgba,
        obstacle_textures=textures,
        drone_rgba=drone_rgba,
        robot_rgba=None,
        light_direction=light_direction,
        light_color=light_color,
        shadow=shadow,
        seed=seed,
        kinds=kinds,
    )


# -- textures ---------------------------------------------------------------------------------


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> NDArray[np.float64]:
    """Seamlessly tiling value noise in [0, 1], shape (size, size), ``cells`` blobs per side."""
    grid = rng.random((cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int)
    frac = t - i0
    w = frac * frac * (3.0 - 2.0 * frac)  # smoothstep
    i1 = (i0 + 1) % cells
    rows0 = grid[i0] * (1.0 - w)[:, None] + grid[i1] * w[:, None]  # (size, cells)
    out: NDArray[np.float64] = rows0[:, i0] * (1.0 - w)[None, :] + rows0[:, i1] * w[None, :]
    return out


def texture_image(spec: TextureSpec) -> NDArray[np.uint8]:
    """The texture's pixels (size, size, 3) uint8, a greyscale pattern (pure numpy)."""
    rng = np.random.default_rng(spec.seed)
    n, c = spec.size, spec.cells
    yy, xx = np.mgrid[0:n, 0:n] / n  # [0, 1) across the image
    fine = rng.random((n, n))
    if spec.kind == "concrete":
        g = 0.86 + 0.10 * _smooth_noise(rng, n, 4) + 0.04 * (fine - 0.5)
    elif spec.kind == "tiles":
        tile_shade = 0.9 + 0.08 * rng.random((c, c))
        g = tile_shade[(yy * c).astype(int), (xx * c).astype(int)]
        gx, gy = (xx * c) % 1.0, (yy * c) % 1.0
        grout = (np.minimum(gx, 1 - gx) < 0.03) | (np.minimum(gy, 1 - gy) < 0.03)
        g = np.where(grout, 0.7, g) + 0.03 * (fine - 0.5)
    elif spec.kind == "cardboard":
        streaks = 0.03 * np.sin(2 * math.pi * (xx * 40 + 0.5 * _smooth_noise(rng, n, 4)))
        g = 0.86 + streaks + 0.04 * (fine - 0.5)
        tape = np.abs(yy - 0.5) < 0.08
        g = np.where(tape, 0.97, g)
        edge = np.minimum(np.minimum(xx, 1 - xx), np.minimum(yy, 1 - yy))
        g = g * (0.9 + 0.1 * np.clip(edge / 0.05, 0.0, 1.0))
    elif spec.kind == "pallet":
        phase = (yy * c) % 1.0
        gap = phase > 0.82
        grain = 0.05 * np.sin(2 * math.pi * (xx * 12 + 3 * _smooth_noise(rng, n, 3)))
        g = np.where(gap, 0.35, 0.9 + grain + 0.05 * (fine - 0.5))
    elif spec.kind == "checker":
        g = np.where(((xx * c).astype(int) + (yy * c).astype(int)) % 2 == 0, 1.0, 0.72)
        g = g + 0.02 * (fine - 0.5)
    else:  # stripes: horizontal bands, like shelf beams
        g = np.where((yy * c) % 1.0 < 0.3, 0.6, 0.97) + 0.02 * (fine - 0.5)
    grey = np.clip(np.rint(np.clip(g, 0.0, 1.0) * 255.0), 0, 255).astype(np.uint8)
    rgb: NDArray[np.uint8] = np.repeat(grey[:, :, None], 3, axis=2)
    return rgb


def texture_cache_dir() -> Path:
    env = os.environ.get("SWARMVLM_TEXTURE_DIR")
    return Path(env) if env else Path(tempfile.gettempdir()) / "swarmvlm-textures"


def texture_path(spec: TextureSpec, cache_dir: Path | None = None) -> Path:
    """The texture's PNG file, generated on first use (atomic write, safe across processes)."""
    folder = cache_dir if cache_dir is not None else texture_cache_dir()
    path = folder / spec.filename
    if path.exists():
        return path
    image = Image.fromarray(texture_image(spec))
    atomic_write(path, lambda fh: image.save(fh, format="PNG"))
    logger.debug("wrote texture %s", path)
    return path


# -- applying ---------------------------------------------------------------------------------


def box_visual_shape(
    client: int, half_extents: tuple[float, float, float], rgba: RGBA = (1.0, 1.0, 1.0, 1.0)
) -> int:
    """A box visual shape [m half extents] as a mesh with per-face UVs, so textures show.

    Drop-in for ``createVisualShape(GEOM_BOX, halfExtents=...)``: 24 vertices (4 per face, with
    the face's outward normal), 12 triangles wound counter-clockwise seen from outside, each face
    mapping the whole texture once.
    """
    if len(half_extents) != 3 or min(half_extents) <= 0.0:
        raise ValueError(f"half_extents must be 3 positive lengths [m], got {half_extents}")
    h = np.asarray(half_extents, dtype=float)
    vertices: list[list[float]] = []
    normals: list[list[float]] = []
    uvs: list[list[float]] = []
    indices: list[int] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            # the face's two in-plane axes, ordered so that a1 x a2 points outward
            a1, a2 = ((1, 2), (2, 0), (0, 1))[axis]
            if sign < 0.0:
                a1, a2 = a2, a1
            normal = np.zeros(3)
            normal[axis] = sign
            base = len(vertices)
            for s1, s2 in ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)):
                corner = np.zeros(3)
                corner[axis], corner[a1], corner[a2] = sign, s1, s2
                vertices.append([float(c) for c in corner * h])
                normals.append([float(c) for c in normal])
                uvs.append([0.5 * (s1 + 1.0), 0.5 * (s2 + 1.0)])
            indices += [base, base + 1, base + 2, base, base + 2, base + 3]
    shape = p.createVisualShape(
        p.GEOM_MESH,
        vertices=vertices,
        indices=indices,
        uvs=uvs,
        normals=normals,
        rgbaColor=list(rgba),
        physicsClientId=client,
    )
    if shape < 0:
        raise RuntimeError("pybullet could not create the box mesh visual shape")
    return int(shape)


def _takes_texture(client: int, body: int) -> bool:
    """Whether a body's base visual is a mesh (has texture coordinates), not a primitive."""
    data = p.getVisualShapeData(body, physicsClientId=client)
    base = [d for d in data if d[1] == -1] or list(data)
    return bool(base) and all(d[2] == p.GEOM_MESH for d in base)


def _paint(
    client: int, body: int, rgba: RGBA, texture_id: int | None, links: Iterable[int] = (-1,)
) -> None:
    for link in links:
        if texture_id is None:
            p.changeVisualShape(body, link, rgbaColor=list(rgba), physicsClientId=client)
        else:
            p.changeVisualShape(
                body,
                link,
                rgbaColor=list(rgba),
                textureUniqueId=texture_id,
                physicsClientId=client,
            )


def _all_links(client: int, body: int) -> range:
    return range(-1, p.getNumJoints(body, physicsClientId=client))


def apply_appearance(client: int, bodies: BodyIds, appearance: Appearance) -> None:
    """Paint ``appearance`` onto the bodies of the PyBullet client ``client``.

    Every tall and short body must have a colour in the appearance (a ValueError names the ones
    that do not). Patterns go only onto mesh bodies (see the module docstring). A floor without a
    pattern gets texture id -1, which removes a texture it came with. Textures are loaded into
    this client once per call.
    """
    missing = sorted(set(bodies.tall) - set(appearance.tall_rgba)) + sorted(
        set(bodies.short) - set(appearance.short_rgba)
    )
    if missing:
        raise ValueError(f"the appearance has no colour for obstacles {missing}")
    loaded: dict[str, int] = {}

    def load(spec: TextureSpec) -> int:
        path = str(texture_path(spec))
        if path not in loaded:
            tex = p.loadTexture(path, physicsClientId=client)
            if tex < 0:
                raise RuntimeError(f"pybullet could not load texture {path}")
            loaded[path] = tex
        return loaded[path]

    untextured: list[str] = []

    def texture_for(body: int, spec: TextureSpec | None, label: str) -> int | None:
        if spec is None:
            return None
        if not _takes_texture(client, body):
            untextured.append(label)
            return None
        return load(spec)

    floor_tex = texture_for(bodies.floor, appearance.floor_texture, "floor")
    # -1 removes a texture the floor came with (plane.urdf's checker)
    _paint(client, bodies.floor, appearance.floor_rgba, -1 if floor_tex is None else floor_tex)
    for wall in bodies.walls:
        _paint(client, wall, appearance.wall_rgba, None, _all_links(client, wall))
    groups: tuple[tuple[Mapping[str, int], Mapping[str, RGBA]], ...] = (
        (bodies.tall, appearance.tall_rgba),
        (bodies.short, appearance.short_rgba),
    )
    for body_map, colours in groups:
        for name, body in body_map.items():
            tex = texture_for(body, appearance.obstacle_textures.get(name), name)
            _paint(client, body, colours[name], tex, _all_links(client, body))
    if bodies.drone is not None:
        _paint(client, bodies.drone, appearance.drone_rgba, None, _all_links(client, bodies.drone))
    if bodies.robot is not None and appearance.robot_rgba is not None:
        _paint(client, bodies.robot, appearance.robot_rgba, None)
    if untextured:
        logger.debug("primitive shapes take colour only, no pattern: %s", untextured)
    logger.debug(
        "applied appearance seed=%s (%d obstacles, %d textures)",
        appearance.seed,
        len(bodies.tall) + len(bodies.short),
        len(loaded),
    )
