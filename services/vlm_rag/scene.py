"""The perceived scene and the one template that turns it into the text that gets embedded.

    scene = Scene.from_obstacles([SceneObstacle(kind="tall", moving=None, px=(320, 200),
                                                floor_m=(0.1, 1.2))])
    describe(scene)   # 'warehouse floor seen from above. tall obstacles: one. ...'

Every backend (the detector, a VLM, a remote VLM server) first builds a :class:`Scene`, the
structure ``docs/DESIGN.md`` names (``tall``, ``short``, ``moving``, ``obstacles``), and
only then is it rendered into words by :func:`describe`. The stored case descriptions use the same
template, so the embedding search compares like with like: free-form sentences of different
cases sit close together in MiniLM's space, template sentences that differ in one count do not.

The template (the only one; ``DESCRIPTION_VERSION`` names it in the case database)::

    warehouse floor seen from above. tall obstacles: <n>. short obstacles: <n>.
    moving obstacles: <n>.

with each count a word ("none", "one", ... "ten", then digits). ``moving: null`` (one frame,
motion unknown) is rendered as none moving, as ``docs/DESIGN.md`` says.

This module is pure (pydantic and the standard library): the service, the bridge and the
evaluation all import it.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

ObstacleKind = Literal["tall", "short"]

# names the template below; stored descriptions carry it, so a change of template is caught
DESCRIPTION_VERSION = 1
_WORDS = ("none", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")


class SceneObstacle(BaseModel):
    """One obstacle as seen in the image."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: ObstacleKind
    # whether it moved between the frames; None when one frame cannot tell
    moving: bool | None = None
    # where it shows in the image (u, v) [px; origin top-left, v downward]
    px: tuple[float, float]
    # the centre of its footprint on the floor (x, y) [m; world frame]
    floor_m: tuple[float, float]
    # how far it moved from the first frame to the last (dx, dy) [m]; None when unknown
    # (one frame, or no match in the first frame)
    shift_m: tuple[float, float] | None = None


class Scene(BaseModel):
    """What a backend saw: counts by kind, how many move, and each obstacle."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tall: int = Field(ge=0)
    short: int = Field(ge=0)
    # how many obstacles move; None when motion is unknown (a single frame)
    moving: int | None = Field(default=None, ge=0)
    obstacles: list[SceneObstacle] = Field(default_factory=list)

    @model_validator(mode="after")
    def _counts_match(self) -> Scene:
        if self.obstacles:
            tall = sum(o.kind == "tall" for o in self.obstacles)
            if (tall, len(self.obstacles) - tall) != (self.tall, self.short):
                raise ValueError(
                    f"counts tall={self.tall}, short={self.short} disagree with the "
                    f"{len(self.obstacles)} obstacles listed"
                )
        if self.moving is not None and self.moving > self.tall + self.short:
            raise ValueError(f"moving={self.moving} exceeds the {self.tall + self.short} obstacles")
        return self

    @classmethod
    def from_obstacles(cls, obstacles: Iterable[SceneObstacle], frames: int = 1) -> Scene:
        """The scene of these obstacles; ``moving`` is None unless more than one frame was seen."""
        obs = list(obstacles)
        tall = sum(o.kind == "tall" for o in obs)
        moving = None if frames < 2 else sum(bool(o.moving) for o in obs)
        return cls(tall=tall, short=len(obs) - tall, moving=moving, obstacles=obs)


def count_word(n: int) -> str:
    """A count as a word: "none", "one" ... "ten", then digits."""
    if n < 0:
        raise ValueError(f"a count cannot be negative, got {n}")
    return _WORDS[n] if n < len(_WORDS) else str(n)


def describe_counts(tall: int, short: int, moving: int | None) -> str:
    """The canonical description of these counts (the template in the module docstring)."""
    return (
        "warehouse floor seen from above. "
        f"tall obstacles: {count_word(tall)}. "
        f"short obstacles: {count_word(short)}. "
        f"moving obstacles: {count_word(moving or 0)}."
    )


def describe(scene: Scene) -> str:
    """The canonical description of ``scene``: what is embedded and searched."""
    return describe_counts(scene.tall, scene.short, scene.moving)
