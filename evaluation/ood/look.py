"""The look of an out-of-distribution request: colours, floor texture, light and the sensor
model of its lighting, all of this package's own.

    look = draw_look(seed, request)      # from SeedSequence([seed, request.index, 1])
    frame = sensor(raw_frame, look, rng)  # the lighting's sensor model

``good``: bright, shadows mostly on, a slight gamma and gain change and faint noise. ``poor``:
dark, low contrast about the frame's mean, a colour cast, vignetting, sometimes a slight blur,
and strong Gaussian and shot noise. Floor textures are generated with numpy (speckle, checker,
planks, a tile grid, stains, or none) to cover the whole arena floor once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from evaluation.ood.layout import Request

RGB = tuple[float, float, float]
FrameU8 = NDArray[np.uint8]
FLOOR_TEXTURES: tuple[str, ...] = ("plain", "speckle", "checker", "planks", "grid", "stains")
TEXTURE_PX = 512


@dataclass(frozen=True)
class Look:
    """Colours, texture, light and sensor model of one request."""

    floor: RGB
    floor_texture: str
    surround: RGB
    wall: RGB
    obstacles: tuple[RGB, ...]
    flats: tuple[RGB, ...]
    drone: RGB
    light_direction: tuple[float, float, float]
    light_color: RGB
    shadow: bool
    ambient: float
    diffuse: float
    specular: float
    gain: float
    gamma: float
    contrast: float
    cast: RGB
    vignette: float
    noise_std: float
    shot_std: float
    blur: bool


def _rgb(rng: np.random.Generator, lo: float = 0.05, hi: float = 0.95, sat: float = 1.0) -> RGB:
    """A colour of grey level in [lo, hi] pulled towards a random hue by up to ``sat``."""
    grey = float(rng.uniform(lo, hi))
    hue = rng.uniform(0.0, 1.0, size=3)
    s = float(rng.uniform(0.0, sat))
    c = np.clip(grey + s * (hue - hue.mean()), 0.0, 1.0)
    return float(c[0]), float(c[1]), float(c[2])


def _away_from(
    rng: np.random.Generator, avoid: RGB, min_dist: float = 0.3, sat: float = 1.0
) -> RGB:
    while True:
        c = _rgb(rng, sat=sat)
        if math.dist(c, avoid) >= min_dist:
            return c


def draw_look(seed: int, req: Request) -> Look:
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, req.index, 1])))
    floor = _rgb(rng, 0.15, 0.85, sat=0.5)
    poor = req.lighting == "poor"
    elevation = math.radians(float(rng.uniform(35.0, 80.0)))
    azimuth = float(rng.uniform(-math.pi, math.pi))
    direction = (
        math.cos(elevation) * math.cos(azimuth),
        math.cos(elevation) * math.sin(azimuth),
        math.sin(elevation),
    )
    warm = float(rng.uniform(-0.15, 0.15))
    light_color = (1.0, 1.0 - abs(warm) / 2, 1.0 - warm) if warm > 0 else (1.0 + warm, 1.0, 1.0)
    cast = (1.0, 1.0, 1.0)
    if poor:
        tint = rng.uniform(0.65, 1.0, size=3)
        tint /= tint.max()
        cast = (float(tint[0]), float(tint[1]), float(tint[2]))
    return Look(
        floor=floor,
        floor_texture=str(rng.choice(FLOOR_TEXTURES)),
        surround=_away_from(rng, floor, 0.2, sat=0.4),
        wall=_rgb(rng, sat=0.5),
        obstacles=tuple(_away_from(rng, floor) for _ in req.obstacles),
        flats=tuple(_rgb(rng) for _ in req.flats),
        drone=_rgb(rng, 0.05, 0.6),
        light_direction=direction,
        light_color=light_color,
        shadow=bool(rng.uniform() < (0.9 if poor else 0.8)),
        ambient=float(rng.uniform(0.3, 0.45) if poor else rng.uniform(0.5, 0.7)),
        diffuse=float(rng.uniform(0.2, 0.35) if poor else rng.uniform(0.3, 0.5)),
        specular=float(rng.uniform(0.0, 0.05) if poor else rng.uniform(0.0, 0.15)),
        gain=float(rng.uniform(0.6, 0.85) if poor else rng.uniform(0.95, 1.1)),
        gamma=float(rng.uniform(0.9, 1.2) if poor else rng.uniform(0.9, 1.1)),
        contrast=float(rng.uniform(0.45, 0.7) if poor else 1.0),
        cast=cast,
        vignette=float(rng.uniform(0.2, 0.5) if poor else rng.uniform(0.0, 0.1)),
        noise_std=float(rng.uniform(0.02, 0.045) if poor else 0.003),
        shot_std=float(rng.uniform(0.02, 0.05) if poor else 0.0),
        blur=bool(poor and rng.uniform() < 0.5),
    )


# -- the sensor model -------------------------------------------------------------------------


def sensor(raw: FrameU8, look: Look, rng: np.random.Generator) -> FrameU8:
    """The lighting's sensor model of this module (gain, gamma, contrast about the frame's
    mean, colour cast, vignette, optional 3x3 blur, Gaussian and shot noise)."""
    x = raw.astype(np.float32) / np.float32(255.0)
    if look.blur:
        pad = np.pad(x, ((1, 1), (1, 1), (0, 0)), mode="edge")
        h, w = x.shape[:2]
        acc = np.zeros_like(x)
        for i in range(3):
            for j in range(3):
                acc += pad[i : i + h, j : j + w]
        x = acc / np.float32(9.0)
    x = np.power(x, np.float32(look.gamma))
    mean = x.mean(axis=(0, 1), keepdims=True)
    x = look.contrast * (x - mean) + mean
    x = x * np.float32(look.gain) * np.asarray(look.cast, dtype=np.float32)
    if look.vignette > 0:
        h, w = x.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        x = x * (1.0 - np.float32(look.vignette) * r2 / 2.0)[:, :, None]
    noise = rng.standard_normal(size=x.shape, dtype=np.float32)
    sigma = np.float32(look.noise_std) + np.float32(look.shot_std) * np.sqrt(np.clip(x, 0, 1))
    x = x + noise * sigma
    out: FrameU8 = np.rint(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


# -- textures and meshes ----------------------------------------------------------------------


def floor_texture(kind: str, base: RGB, size_m: tuple[float, float], seed: int) -> FrameU8:
    """A ``TEXTURE_PX`` square RGB texture covering a floor of ``size_m`` metres."""
    rng = np.random.default_rng(seed)
    n = TEXTURE_PX
    xs = (np.arange(n) + 0.5) / n * size_m[0]
    ys = (np.arange(n) + 0.5) / n * size_m[1]
    xx, yy = np.meshgrid(xs, ys)
    shade = np.ones((n, n), dtype=np.float64)
    if kind == "speckle":
        shade += 0.12 * rng.standard_normal((n, n))
    elif kind == "checker":
        t = float(rng.uniform(0.4, 1.2))
        shade -= 0.25 * ((np.floor(xx / t) + np.floor(yy / t)) % 2)
    elif kind == "planks":
        wdt = float(rng.uniform(0.15, 0.35))
        idx = np.floor(yy / wdt).astype(int)
        jitter = rng.uniform(-0.12, 0.12, size=idx.max() + 2)
        shade += jitter[idx]
        shade -= 0.35 * ((yy % wdt) < 0.02)
    elif kind == "grid":
        t = float(rng.uniform(0.5, 1.5))
        lines = ((xx % t) < 0.03) | ((yy % t) < 0.03)
        shade -= 0.3 * lines
    elif kind == "stains":
        coarse = rng.standard_normal((8, 8))
        img = Image.fromarray(((coarse - coarse.min()) / np.ptp(coarse) * 255).astype(np.uint8))
        smooth = np.asarray(img.resize((n, n), Image.Resampling.BICUBIC), dtype=np.float64)
        shade += 0.4 * (smooth / 255.0 - 0.5)
    rgb = np.clip(shade[:, :, None] * np.asarray(base)[None, None, :], 0.0, 1.0)
    out: FrameU8 = (rgb * 255).astype(np.uint8)
    return out
