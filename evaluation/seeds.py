"""The seed ranges every evaluation keeps apart (docs/EVALUATION.md, "Trials and seeds").

A seed draws one layout of a family (``sim.scenarios.generate``). Three ranges, the same for
every family, are fixed once and for all:

- ``DESIGN`` (0-9,999): design and tuning; anything may be tried and tuned on it;
- ``SELECTION`` (10,000-19,999): choosing between candidates (the best fixed row of Table I,
  any threshold), and nothing else;
- ``HELD_OUT`` (20,000-29,999): the figures that are reported, and nothing is chosen on it.

The detector's training frames use layout seeds from ``TRAINING_SEED0`` up, outside all three.
"""

from __future__ import annotations

DESIGN = range(0, 10_000)
SELECTION = range(10_000, 20_000)
HELD_OUT = range(20_000, 30_000)
TRAINING_SEED0 = 1_000_000


def take(seeds: range, n: int, offset: int = 0) -> range:
    """The first ``n`` seeds of a range after ``offset``; ValueError if the range is too short."""
    if n < 0 or offset < 0:
        raise ValueError("seed counts and offsets are non-negative")
    if offset + n > len(seeds):
        raise ValueError(
            f"{n} seeds from offset {offset} do not fit in {seeds.start}..{seeds.stop - 1}"
        )
    return range(seeds.start + offset, seeds.start + offset + n)
