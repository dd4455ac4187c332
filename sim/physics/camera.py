"""The top-down camera: PyBullet's CPU renderer, then a lighting preset's sensor model.

Example::

    cam = TopDownCamera(CameraCalibration(), seed=0)
    frame = cam.render(client, lighting="poor", appearance=look)  # (480, 640, 3) uint8 RGB
    save_png(frame, "runs/frame_0000.png")

Rendering is ``pybullet.getCameraImage`` with ``ER_TINY_RENDERER`` (CPU, works in DIRECT mode,
no GPU), the view and projection matrices of :class:`shared.camera_model.CameraCalibration`, the
appearance's light direction, colour and shadow switch, and the preset's ambient, diffuse and
specular coefficients; the segmentation mask is skipped (``ER_NO_SEGMENTATION_MASK``). Then, in
numpy, per channel, with ``x`` the rendered value in [0, 1]::

    y = clip(gain * cast_c * (contrast * x + (1 - contrast) * pivot) + noise_std * N(0, 1), 0, 1)

``contrast < 1`` pulls every value towards ``pivot`` (veiling glare: blacks lift, whites dim),
``gain`` is the exposure, ``cast`` a per-channel colour cast and the Gaussian noise is sensor
noise drawn from the caller's generator (or the camera's own, seeded at construction), so a
frame is deterministic for a given seed.

TinyRenderer's shadow map is rendered from ``light_direction * LIGHT_DISTANCE_M`` towards the
world origin with the camera's own projection; with a light 50-75 deg above the horizon and
15 m away it covers the arena. A light straight overhead breaks it (its look-at is degenerate),
so such a frame is rendered without shadows.

What a frame costs, piece by piece (drawing with and without shadows, each preset's
sensor model, PNG against JPEG), ``bench/camera_cost.py`` measures; docs/BENCHMARKS.md
has the figures. Rendering takes tens of milliseconds a frame on the CPU, so in
``realtime`` it runs off the physics thread (its own process, ``sim.nodes.camera_node``).
"""

from __future__ import annotations

import io
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from shared.camera_model import CameraCalibration
from shared.files import atomic_write
from sim.physics.appearance import DEFAULT_LIGHT_COLOR, DEFAULT_LIGHT_DIRECTION, Appearance
from sim.physics.quiet import import_pybullet

p = import_pybullet()

logger = logging.getLogger(__name__)

Lighting = Literal["good", "poor"]
ImageU8 = NDArray[np.uint8]

# distance of the shadow map's light from the world origin [m]
LIGHT_DISTANCE_M = 15.0


@dataclass(frozen=True)
class LightingPreset:
    """Renderer coefficients and sensor model of one lighting condition."""

    # renderer ambient coefficient [0-1]
    ambient: float
    # renderer diffuse coefficient [0-1]
    diffuse: float
    # renderer specular coefficient [0-1]
    specular: float
    # exposure gain after rendering [dimensionless]
    gain: float
    # contrast about the pivot: 1 keeps the render, 0 makes it flat [dimensionless]
    contrast: float
    # grey level the contrast compresses towards [0-1 of full scale]
    pivot: float
    # per-channel gain, a colour cast (R, G, B) [dimensionless]
    cast_rgb: tuple[float, float, float]
    # standard deviation of the Gaussian sensor noise [fraction of full scale]
    noise_std: float

    def __post_init__(self) -> None:
        for name in ("ambient", "diffuse", "specular", "contrast", "pivot"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"lighting preset {name} must lie in [0, 1], got {value}")
        if self.gain <= 0.0:
            raise ValueError(f"lighting preset gain must be positive, got {self.gain}")
        if len(self.cast_rgb) != 3 or min(self.cast_rgb) < 0.0:
            raise ValueError(f"cast_rgb must be 3 non-negative gains, got {self.cast_rgb}")
        if self.noise_std < 0.0:
            raise ValueError(f"noise_std must be non-negative, got {self.noise_std}")


LIGHTING_PRESETS: dict[str, LightingPreset] = {
    # a well-lit hall: bright, full contrast, no visible sensor noise (a frame's JPEG
    # encoding on the bus adds more than the ~1 DN a sensor would); the sensor model is
    # then the identity and costs nothing
    "good": LightingPreset(
        ambient=0.55,
        diffuse=0.45,
        specular=0.05,
        gain=1.0,
        contrast=1.0,
        pivot=0.5,
        cast_rgb=(1.0, 1.0, 1.0),
        noise_std=0.0,
    ),
    # a dim hall under sodium-ish lamps: darker, hazy (low contrast), yellow cast, noisy (~6 DN)
    "poor": LightingPreset(
        ambient=0.40,
        diffuse=0.30,
        specular=0.0,
        gain=0.8,
        contrast=0.6,
        pivot=0.3,
        cast_rgb=(1.0, 0.92, 0.72),
        noise_std=0.025,
    ),
}


def _unit(v: tuple[float, float, float]) -> list[float]:
    n = math.sqrt(sum(c * c for c in v))
    if n == 0.0:
        raise ValueError("light direction must be non-zero")
    return [c / n for c in v]


def post_process(
    image: ImageU8, preset: LightingPreset, rng: np.random.Generator | None
) -> ImageU8:
    """Apply a preset's sensor model (module docstring) to an RGB uint8 image (H, W, 3).

    With ``rng=None`` no noise is added.
    """
    identity = (
        preset.contrast == 1.0 and preset.gain == 1.0 and tuple(preset.cast_rgb) == (1.0, 1.0, 1.0)
    )
    if identity and (rng is None or preset.noise_std <= 0.0):
        return image.copy()
    x = image.astype(np.float32) * np.float32(1.0 / 255.0)
    c = np.float32(preset.contrast)
    y = c * x + np.float32((1.0 - preset.contrast) * preset.pivot)
    y *= np.asarray(preset.cast_rgb, dtype=np.float32) * np.float32(preset.gain)
    if rng is not None and preset.noise_std > 0.0:
        noise = rng.standard_normal(size=y.shape, dtype=np.float32)
        noise *= np.float32(preset.noise_std)
        y += noise
    np.clip(y, 0.0, 1.0, out=y)
    y *= np.float32(255.0)
    out: ImageU8 = np.rint(y).astype(np.uint8)
    return out


class TopDownCamera:
    """Renders the calibrated downward camera's view of a PyBullet client."""

    def __init__(
        self,
        calibration: CameraCalibration | None = None,
        seed: int = 0,
        presets: Mapping[str, LightingPreset] | None = None,
    ) -> None:
        self.calibration = calibration if calibration is not None else CameraCalibration()
        self.presets: Mapping[str, LightingPreset] = (
            presets if presets is not None else LIGHTING_PRESETS
        )
        self._view = self.calibration.view_matrix()
        self._projection = self.calibration.projection_matrix()
        # noise source when render() is given no generator
        self._rng = np.random.default_rng(seed)

    def render_raw(
        self, client: int, lighting: Lighting = "good", appearance: Appearance | None = None
    ) -> ImageU8:
        """The renderer's RGB frame (H, W, 3) uint8 before the preset's sensor model."""
        preset = self._preset(lighting)
        cal = self.calibration
        light_dir = appearance.light_direction if appearance else DEFAULT_LIGHT_DIRECTION
        light_color = appearance.light_color if appearance else DEFAULT_LIGHT_COLOR
        shadow = appearance.shadow if appearance else True
        direction = _unit(light_dir)
        if shadow and math.hypot(direction[0], direction[1]) < 0.05:
            # the shadow map's look-at (up = +z) degenerates for a light straight overhead
            logger.debug("light nearly overhead %s: rendering without shadows", light_dir)
            shadow = False
        result = p.getCameraImage(
            cal.width,
            cal.height,
            viewMatrix=self._view,
            projectionMatrix=self._projection,
            lightDirection=direction,
            lightColor=list(light_color),
            lightDistance=LIGHT_DISTANCE_M,
            shadow=int(shadow),
            lightAmbientCoeff=preset.ambient,
            lightDiffuseCoeff=preset.diffuse,
            lightSpecularCoeff=preset.specular,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=client,
        )
        width, height, rgba = int(result[0]), int(result[1]), result[2]
        frame = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        rgb: ImageU8 = np.ascontiguousarray(frame[:, :, :3])
        return rgb

    def render(
        self,
        client: int,
        lighting: Lighting = "good",
        appearance: Appearance | None = None,
        rng: np.random.Generator | None = None,
    ) -> ImageU8:
        """An RGB frame (H, W, 3) uint8 under ``lighting``; noise from ``rng`` or the camera's."""
        raw = self.render_raw(client, lighting, appearance)
        return post_process(raw, self._preset(lighting), rng if rng is not None else self._rng)

    def _preset(self, lighting: str) -> LightingPreset:
        try:
            return self.presets[lighting]
        except KeyError:
            raise ValueError(
                f"unknown lighting {lighting!r}; presets: {sorted(self.presets)}"
            ) from None


# -- PNG --------------------------------------------------------------------------------------


def _check_image(image: NDArray[np.generic]) -> None:
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB image (H, W, 3) uint8, got {image.shape} {image.dtype}")


def encode_png(image: ImageU8) -> bytes:
    """Lossless PNG bytes of an RGB uint8 image (H, W, 3)."""
    _check_image(image)
    buf = io.BytesIO()
    # compress_level 1: a quarter of the default's time for a slightly larger file
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def encode_jpeg(image: ImageU8, quality: int = 90) -> bytes:
    """JPEG bytes of an RGB uint8 image (H, W, 3): a fifth of the PNG's size, for frames
    that travel over the bus."""
    _check_image(image)
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be 1 to 100, got {quality}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def decode_png(data: bytes) -> ImageU8:
    """RGB uint8 array (H, W, 3) of PNG bytes (any PNG mode is converted to RGB)."""
    with Image.open(io.BytesIO(data)) as im:
        arr: ImageU8 = np.asarray(im.convert("RGB"), dtype=np.uint8)
    return arr


def save_png(image: ImageU8, path: str | os.PathLike[str]) -> Path:
    """Write ``image`` as PNG to ``path`` atomically (temp file in the folder, then os.replace).

    A reader never sees a half-written file. Returns the path written.
    """
    data = encode_png(image)
    return atomic_write(path, lambda fh: fh.write(data))
