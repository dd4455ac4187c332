"""Which obstacles moved: detections of the first and the last frame, matched on the floor.

    obstacles = mark_motion(per_frame, min_shift_m=0.04)

Each backend finds obstacles frame by frame (floor positions [m; world frame]); this module pairs
the obstacles of the last frame with those of the first (greedy nearest pairs of the same kind,
within ``max_match_m``) and calls one moving when its pair lies more than ``min_shift_m`` apart,
or when it has no pair at all (it came into view, or it moved too far to pair). The counts
reported are those of the last frame: the scene as it is now.

Movers in this project's warehouse go 0.1 m/s or faster, so frames 0.5 s apart see at least
0.05 m of motion; ``min_shift_m`` sits below that and above a detector's jitter on a still box.

Pure numpy and pydantic.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.vlm_rag.scene import SceneObstacle

# a shift larger than this between the first and the last frame is motion [m]
DEFAULT_MIN_SHIFT_M = 0.04
# obstacles farther apart than this are never the same obstacle [m]
DEFAULT_MAX_MATCH_M = 1.0


def match(
    a_xy: np.ndarray, b_xy: np.ndarray, max_match_m: float = DEFAULT_MAX_MATCH_M
) -> list[tuple[int, int, float]]:
    """Greedy nearest pairs ``(i, j, distance)`` between points ``a_xy`` (N, 2) and ``b_xy``
    (M, 2) [m]: the closest pair first, each point used once, none farther than ``max_match_m``."""
    a = np.asarray(a_xy, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b_xy, dtype=np.float64).reshape(-1, 2)
    if len(a) == 0 or len(b) == 0:
        return []
    dist = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    order = np.argsort(dist, axis=None)
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs: list[tuple[int, int, float]] = []
    for flat in order:
        i, j = divmod(int(flat), len(b))
        d = float(dist[i, j])
        if d > max_match_m:
            break
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j, d))
    return pairs


def mark_motion(
    frames: Sequence[Sequence[SceneObstacle]],
    min_shift_m: float = DEFAULT_MIN_SHIFT_M,
    max_match_m: float = DEFAULT_MAX_MATCH_M,
) -> list[SceneObstacle]:
    """The last frame's obstacles, each with ``moving`` set.

    With one frame, ``moving`` is None for all (motion unknown). With several, an obstacle of the
    last frame is moving if its match in the first frame (same kind) lies more than
    ``min_shift_m`` away, or if it has none; ``shift_m`` is the displacement from its match
    (None without one).
    """
    if not frames:
        raise ValueError("at least one frame of detections is needed")
    last = list(frames[-1])
    if len(frames) < 2:
        return [o.model_copy(update={"moving": None}) for o in last]
    first = list(frames[0])
    moving = [True] * len(last)
    shifts: list[tuple[float, float] | None] = [None] * len(last)
    for kind in ("tall", "short"):
        idx_last = [i for i, o in enumerate(last) if o.kind == kind]
        idx_first = [i for i, o in enumerate(first) if o.kind == kind]
        pairs = match(
            np.array([last[i].floor_m for i in idx_last]),
            np.array([first[i].floor_m for i in idx_first]),
            max_match_m,
        )
        for i, j, d in pairs:
            moving[idx_last[i]] = d > min_shift_m
            a, b = last[idx_last[i]].floor_m, first[idx_first[j]].floor_m
            shifts[idx_last[i]] = (round(a[0] - b[0], 3), round(a[1] - b[1], 3))
    return [
        o.model_copy(update={"moving": m, "shift_m": sh})
        for o, m, sh in zip(last, moving, shifts, strict=True)
    ]
