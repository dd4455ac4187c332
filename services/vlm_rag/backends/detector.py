"""The ``detector`` perception backend: the project's own small CNN, the service's CPU default.

    backend = build(CameraCalibration(), {"threads": 1})
    backend.load()
    scene = backend.describe([frame_rgb])   # (480, 640, 3) uint8 frames, oldest first

Each frame is averaged 2x2 to 320x240 and run through
:class:`~services.vlm_rag.detector.model.DetectorNet`; the decoded centres become
:class:`~services.vlm_rag.scene.SceneObstacle` with ``px`` the obstacle's bounding-volume centre
in the full-resolution image and ``floor_m`` where the ray through that pixel meets the plane
at half the predicted height, i.e. the centre of the footprint (parallax taken out). With several
frames, :func:`~services.vlm_rag.motion.mark_motion` says which obstacles moved.

Options: ``weights`` (path; default ``services/vlm_rag/weights/detector.pt``), ``threads``
(torch intra-op threads; default: as the service set them), ``tta`` (test-time augmentation:
``flip4``, the default, runs the frame and its three mirror images as one batch and averages
the four heatmaps; ``none`` runs it once, about 3.5 times faster), ``score_threshold``
(heatmap score a centre needs;
default 0.3 with ``flip4``, 0.4 with ``none``, each the best exact-count accuracy on the
held-out seeds 0-149 of the model card). Only 640x480 frames are accepted: the weights were
trained on that camera.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.vlm_rag.backends.base import BackendError, FrameU8, check_frames
from services.vlm_rag.motion import mark_motion
from services.vlm_rag.scene import Scene, SceneObstacle
from shared.camera_model import CameraCalibration

logger = logging.getLogger(__name__)

# the packaged weights
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "detector.pt"
# heatmap score a detection needs [0-1], per test-time augmentation (chosen on held-out seeds)
DEFAULT_SCORE_THRESHOLD = {"flip4": 0.3, "none": 0.4}
# the modes of services.vlm_rag.detector.model.predict (not imported here: it imports torch)
TTA_MODES = tuple(DEFAULT_SCORE_THRESHOLD)
# the frame size the weights were trained on (width, height) [px]
FRAME_SIZE = (640, 480)


class DetectorBackend:
    """Frames in, a scene out, with the detector network."""

    name = "detector"

    def __init__(
        self,
        calibration: CameraCalibration,
        weights: Path = DEFAULT_WEIGHTS,
        threads: int | None = None,
        score_threshold: float | None = None,
        tta: str = "flip4",
    ) -> None:
        if (calibration.width, calibration.height) != FRAME_SIZE:
            raise ValueError(
                f"the detector was trained on {FRAME_SIZE[0]}x{FRAME_SIZE[1]} frames; the "
                f"calibration is {calibration.width}x{calibration.height}"
            )
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads}")
        if tta not in TTA_MODES:
            raise ValueError(f"tta must be one of {', '.join(TTA_MODES)}, got {tta!r}")
        if score_threshold is None:
            score_threshold = DEFAULT_SCORE_THRESHOLD[tta]
        if not 0.0 < score_threshold < 1.0:
            raise ValueError(f"score_threshold must lie in (0, 1), got {score_threshold}")
        self.tta = tta
        self.calibration = calibration
        self.weights = Path(weights)
        self.threads = threads
        self.score_threshold = float(score_threshold)
        self._net: Any = None

    def load(self) -> None:
        """Load the weights (``torch.load(..., weights_only=True)``) and set torch's threads."""
        import torch

        from services.vlm_rag.detector.model import DetectorNet

        if not self.weights.is_file():
            raise BackendError(
                f"detector weights not found at {self.weights}; train them with "
                "`swarmvlm train-detector --out <path>`"
            )
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            blob = torch.load(self.weights, map_location="cpu", weights_only=True)
            net = DetectorNet()
            net.load_state_dict(blob["state_dict"])
        except (RuntimeError, KeyError, OSError) as exc:
            raise BackendError(f"cannot load detector weights {self.weights}: {exc}") from exc
        net.eval()
        self._net = net
        logger.info(
            "detector loaded from %s (%d torch threads, tta %s, threshold %.2f)",
            self.weights,
            torch.get_num_threads(),
            self.tta,
            self.score_threshold,
        )

    def detect(self, frame: FrameU8) -> list[SceneObstacle]:
        """The obstacles in one (480, 640, 3) uint8 frame, ``moving`` None."""
        import torch

        from services.vlm_rag.detector.model import decode, downsample, predict

        if self._net is None:
            self.load()
        small = downsample(frame)
        x = torch.from_numpy(small).permute(2, 0, 1)[None].float().div_(255.0)
        with torch.inference_mode():
            out = predict(self._net, x, self.tta)[0]
        dets = decode(out, self.score_threshold)
        if not dets:
            return []
        uv = np.array([[d.u, d.v] for d in dets])
        obstacles = []
        for d, (u, v) in zip(dets, uv, strict=True):
            xy = self.calibration.pixel_to_floor([[u, v]], z=d.height_m / 2)[0]
            obstacles.append(
                SceneObstacle(
                    kind="tall" if d.kind == "tall" else "short",
                    moving=None,
                    px=(round(float(u), 1), round(float(v), 1)),
                    floor_m=(round(float(xy[0]), 3), round(float(xy[1]), 3)),
                )
            )
        return obstacles

    def describe(self, frames: Sequence[FrameU8]) -> Scene:
        """The scene in ``frames`` (oldest first): the last frame's obstacles, motion marked."""
        check_frames(frames)
        h, w = frames[0].shape[:2]
        if (w, h) != FRAME_SIZE:
            raise ValueError(
                f"the detector takes {FRAME_SIZE[0]}x{FRAME_SIZE[1]} frames (the calibrated "
                f"camera), got {w}x{h}"
            )
        per_frame = [self.detect(f) for f in frames]
        return Scene.from_obstacles(mark_motion(per_frame), frames=len(frames))

    def close(self) -> None:
        self._net = None


def build(calibration: CameraCalibration, options: dict[str, object]) -> DetectorBackend:
    """The factory entry: options ``weights``, ``threads``, ``tta``, ``score_threshold``."""
    known = {"weights", "threads", "score_threshold", "tta"}
    unknown = sorted(set(options) - known)
    if unknown:
        logger.warning("detector: ignoring unknown option(s) %s", unknown)
    weights = options.get("weights") or DEFAULT_WEIGHTS
    threads = options.get("threads")
    threshold = options.get("score_threshold")
    return DetectorBackend(
        calibration,
        weights=Path(str(weights)),
        threads=None if threads is None else int(str(threads)),
        score_threshold=None if threshold is None else float(str(threshold)),
        tta=str(options.get("tta") or "flip4"),
    )
