"""What one 640x480 camera frame costs on the CPU, piece by piece.

    .venv/bin/python bench/camera_cost.py [--repeats 5]

On the case4 replica: PyBullet's CPU renderer with and without shadows; the same with a
collision plane that has no visual of its own (PyBullet then draws the infinite plane,
a cheaper floor than the world's own); the sensor models of both lighting
presets; and PNG against JPEG encoding (time and size). Means over ``--repeats``.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.physics.camera import (  # noqa: E402
    LIGHTING_PRESETS,
    TopDownCamera,
    encode_jpeg,
    encode_png,
    post_process,
)
from sim.physics.world import World, p  # noqa: E402
from sim.scenarios import load_scenario  # noqa: E402


def ms(fn: Callable[[], object], n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    n = ap.parse_args().repeats
    rows: list[tuple[str, str]] = []
    with World(load_scenario("case4")) as w:
        look = w.set_appearance(None)
        cam = TopDownCamera(w.cfg.camera)
        shadowed = dataclasses.replace(look, shadow=True)
        rows.append(
            (
                "draw, shadows on",
                f"{ms(lambda: cam.render_raw(w.client, 'good', shadowed), n):.0f} ms",
            )
        )
        rows.append(
            (
                "draw, shadows off (the default look)",
                f"{ms(lambda: cam.render_raw(w.client, 'good', look), n):.0f} ms",
            )
        )
        raw = cam.render_raw(w.client, "good", look)
        rng = np.random.default_rng(0)
        for name in ("good", "poor"):
            preset = LIGHTING_PRESETS[name]
            rows.append(
                (
                    f"sensor model, {name}",
                    f"{ms(lambda pr=preset: post_process(raw, pr, rng), n):.1f} ms",
                )
            )
        poor = post_process(raw, LIGHTING_PRESETS["poor"], rng)
        for label, img in (("good frame", raw), ("poor frame", poor)):
            png, jpg = encode_png(img), encode_jpeg(img)
            rows.append(
                (
                    f"PNG encode, {label}",
                    f"{ms(lambda im=img: encode_png(im), n):.1f} ms, {len(png) / 1e3:.0f} kB",
                )
            )
            rows.append(
                (
                    f"JPEG encode (quality 90), {label}",
                    f"{ms(lambda im=img: encode_jpeg(im), n):.1f} ms, {len(jpg) / 1e3:.0f} kB",
                )
            )
        # an extra collision plane without a visual: PyBullet draws the plane itself
        plane = p.createMultiBody(
            0,
            p.createCollisionShape(p.GEOM_PLANE, physicsClientId=w.client),
            -1,
            basePosition=[0, 0, -0.01],
            physicsClientId=w.client,
        )
        rows.append(
            (
                "draw, plus a bare collision plane",
                f"{ms(lambda: cam.render_raw(w.client, 'good', look), n):.0f} ms",
            )
        )
        p.removeBody(plane, physicsClientId=w.client)
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print("| step (case4, 640x480) | cost |")
    print("|---|---|")
    for name, value in rows:
        print(f"| {name} | {value} |")


if __name__ == "__main__":
    main()
