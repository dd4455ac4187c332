"""The out-of-distribution set through the perception pipeline, scored strictly.

    report = run_ood_eval(frames_per_lighting=300, backend="detector")
    report["lighting"]["poor"]["accuracy"], report["overall"]["wrong_ci"]

``swarmvlm perception-eval --set ood`` calls it. Each request of :func:`layout.build_set` is
rendered by :class:`render.OodRenderer` (in ``workers`` processes, at most two) and sent to the
same :class:`services.vlm_rag.pipeline.Perceiver` as the in-distribution evaluation; the answer
is scored with :class:`evaluation.scoring.Scorecard` against the request's case (a IV request
is its pair of frames). The figures of the committed set carry the digest of its labels and
whether it matches ``labels.sha256``.

This set is a test set only: no training, tuning or model-selection path imports this package
(``tests/test_ood.py`` checks it).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
from typing import Any

from evaluation.ood.labels import committed_digest, digest, labels_text
from evaluation.ood.layout import (
    DEFAULT_FRAMES_PER_LIGHTING,
    DEFAULT_SEED,
    LIGHTINGS,
    Request,
    build_set,
)

logger = logging.getLogger(__name__)

SCORING_RULE = (
    "strict (docs/DESIGN.md, Perception): right = confident and the true case; "
    "a fallback is a miss whatever it names; confident-but-wrong counted on its own"
)

_renderer: Any = None


def _render_task(task: tuple[int, Request]) -> tuple[Request, list[Any]]:
    """Render one request in this process's own renderer."""
    global _renderer
    from evaluation.ood.render import OodRenderer

    seed, req = task
    if _renderer is None:
        _renderer = OodRenderer()
    return req, _renderer.render(req, seed)


def _jpeg(frame: Any) -> Any:
    import io

    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=90)
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


def run_ood_eval(
    frames_per_lighting: int = DEFAULT_FRAMES_PER_LIGHTING,
    backend: str = "detector",
    seed: int | None = None,
    workers: int = 1,
    encoding: str = "raw",
    progress: bool = True,
) -> dict[str, Any]:
    """Render the set of ``seed`` (default: the committed one), perceive every request and
    return the strict figures per lighting and overall."""
    from tqdm import tqdm

    from evaluation.scoring import Scorecard
    from services.vlm_rag.pipeline import Perceiver

    if encoding not in ("raw", "jpeg"):
        raise ValueError(f"encoding must be raw or jpeg, got {encoding!r}")
    seed = DEFAULT_SEED if seed is None else seed
    requests = build_set(seed, frames_per_lighting)
    sha = digest(labels_text(requests, seed))
    committed = seed == DEFAULT_SEED and frames_per_lighting == DEFAULT_FRAMES_PER_LIGHTING
    matches = committed and sha == committed_digest()
    if committed and not matches:
        logger.warning("the OOD labels drawn now differ from evaluation/ood/labels.sha256")
    card = Scorecard(LIGHTINGS)
    perceiver = Perceiver.create(backend=backend)

    def score(req: Request, frames: list[Any]) -> None:
        if encoding == "jpeg":
            frames = [_jpeg(f) for f in frames]
        tall, short, _moving = req.counts()
        detail = {
            "index": req.index,
            "frames": len(frames),
            "true_counts": [tall, short],
            "shapes": [f"{o.kind}:{o.mesh or o.shape}:{o.height:.2f}" for o in req.obstacles],
        }
        # count accuracy on single frames, as for the generated layouts
        counts = (tall, short) if len(frames) == 1 else None
        card.add(req.lighting, perceiver.perceive(frames), req.case, counts, detail)

    tasks = [(seed, r) for r in requests]
    bar = tqdm(total=len(tasks), desc="perception-eval ood", unit="request", disable=not progress)
    try:
        if workers > 1:
            with mp.get_context("spawn").Pool(min(workers, 2)) as pool:
                for req, frames in pool.imap(_render_task, tasks, chunksize=2):
                    score(req, frames)
                    bar.update(1)
        else:
            for t in tasks:
                score(*_render_task(t))
                bar.update(1)
    finally:
        bar.close()
        perceiver.close()
    return {
        "set": "ood",
        "scoring": SCORING_RULE,
        "backend": backend,
        "seed": seed,
        "requests_per_lighting": len(requests) // len(LIGHTINGS),
        "encoding": encoding,
        "labels_sha256": sha,
        "labels_match_committed": matches if committed else None,
        **card.report(),
    }
