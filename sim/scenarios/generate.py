"""Seeded random layouts of every family (docs/DESIGN.md, "Scenarios").

``generate("case3", seed=7)`` draws a layout of family III (``sim.scenarios.layout``);
``generate("cross", 20_001)`` one of the stress family ``cross`` (``sim.scenarios.stress``).
The same name and seed give the same layout on any machine (numpy's PCG64 stream from a
SeedSequence of the name and the seed, and only IEEE-754 arithmetic after it). Layouts are
drawn from geometry alone and kept only when the space-time solvability check
(``sim.scenarios.solvable``) finds the robot a way through.
"""

from __future__ import annotations

from shared.geometry import Footprint
from sim.scenarios.layout import (
    FAMILIES,
    GENERATED_ARENA,
    SHORT_OFFSET_M,
    START_ZONE_M,
    TIME_LIMIT_S,
    footprint_gap,
    generate_family,
    oracle_drone_path,
)
from sim.scenarios.spec import STRESS_NAMES, Scenario
from sim.scenarios.stress import generate_stress

__all__ = [
    "FAMILIES",
    "GENERATED_ARENA",
    "SHORT_OFFSET_M",
    "START_ZONE_M",
    "TIME_LIMIT_S",
    "footprint_gap",
    "generate",
    "oracle_drone_path",
]


def generate(name: str, seed: int, footprint: Footprint | None = None) -> Scenario:
    """A random layout of the family that ``name`` stands for, fixed by ``seed``."""
    if name in STRESS_NAMES:
        return generate_stress(name, seed, footprint)
    return generate_family(name, seed, footprint)
