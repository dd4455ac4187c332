"""The ``vlm`` backend: a local Hugging Face image-text-to-text model points at the obstacles.

    backend = build(CameraCalibration(), {"model": "/models/Molmo2-8B", "quantization": "4bit"})
    backend.load()                         # from the directory (or the local HF cache) only
    scene = backend.describe([frame_rgb])  # (480, 640, 3) uint8 -> Scene

Any model that ``AutoModelForImageTextToText`` and ``AutoProcessor`` load works; the default is
Molmo2 (``allenai/Molmo2-8B``), which points natively. Per frame the model is asked twice, with
the prompts of :func:`services.vlm_rag.pointing.pointing_prompt`: once to point at the tall
obstacles (taller than the drone's 1 m cruise altitude: racks, shelves, pillars) and once at the
short ones (boxes, crates, pallets, at most 0.5 m), never at the drone or the ground robot. The
replies are parsed by :mod:`services.vlm_rag.pointing`; each point becomes a
:class:`~services.vlm_rag.scene.SceneObstacle` whose ``floor_m`` is the pixel's ray met with the
plane ``z = point_z_m[kind]`` (see :class:`PointsToObstacles`). With several frames each one is
described and :func:`~services.vlm_rag.motion.mark_motion` says which obstacles moved.

Loading never downloads: ``local_files_only=True`` everywhere and ``HF_HUB_OFFLINE=1`` unless
the environment says otherwise. ``model`` is a directory, or a hub id already in the local HF
cache. Remote code is never trusted.

Note on the paper's model: SwarmVLM used Molmo-7B-D (``allenai/Molmo-7B-D-0924``) in 4-bit. Its
``trust_remote_code`` modelling file does not run on transformers 4.49 or later (it calls
``_extract_past_from_model_output``, which was removed), and this project pins transformers 5.x.
Molmo2 is supported natively by transformers 5.x (``Molmo2ForConditionalGeneration``), so it is
the default here; its pointing format differs from Molmo 1's and both are parsed.

Options (``build(calibration, options)``):

- ``model``: a directory or a cached hub id; default ``$SWARMVLM_VLM_MODEL`` or
  ``allenai/Molmo2-8B``.
- ``device``: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"`` (also ``"cuda:1"``).
- ``quantization``: ``"none"``, ``"4bit"`` (bitsandbytes NF4; needs CUDA, bitsandbytes and
  accelerate, else a BackendError) or ``"auto"`` (4-bit where possible, else none); default
  ``"auto"``.
- ``dtype``: ``"auto"`` (bfloat16 on CUDA where supported, else float16 on CUDA, float32 on CPU),
  ``"float32"``, ``"float16"`` or ``"bfloat16"``; also the 4-bit compute dtype.
- ``max_new_tokens``: the reply's length limit (greedy decoding).
- ``point_z_tall_m`` / ``point_z_short_m``: the height a pointed pixel is taken to lie at.
- ``min_separation_px``: points of one kind closer than this are one obstacle.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from services.vlm_rag.backends.base import BackendError, FrameU8, check_frames
from services.vlm_rag.motion import mark_motion
from services.vlm_rag.pointing import PixelPoint, dedupe, parse_points, pointing_prompt
from services.vlm_rag.scene import ObstacleKind, Scene, SceneObstacle
from shared.camera_model import CameraCalibration

logger = logging.getLogger(__name__)

DEFAULT_MODEL = "allenai/Molmo2-8B"
MODEL_ENV = "SWARMVLM_VLM_MODEL"
Quantization = Literal["none", "4bit", "auto"]
_DTYPES = ("auto", "float32", "float16", "bfloat16")


# -- points -> obstacles, shared with the openai backend ---------------------------------------


@dataclass(frozen=True)
class PointsToObstacles:
    """Turns pointed pixels into obstacles on the floor.

    A pointed pixel is the image of some point of the obstacle at an unknown height z_true: the
    camera sees a tall obstacle's top face (displaced outward by parallax) and its sides. The
    ray through the pixel is met with the plane ``z`` = about half the kind's typical height
    (tall: racks about 2 m -> 1.0 m; short: boxes about 0.25 m -> 0.125 m). An obstacle at a
    horizontal distance d from the point below the camera (at height H = 7 m) then comes out
    ``d * |z - z_true| / (H - z_true)`` away from where it is. The centre of a 2 m rack's blob
    (halfway between the images of its footprint and its top centre) is the image of
    z_true ~ 1.2 m, so 1.0 m leaves about 0.03 d (0.2 m at the image corners); a model that
    points at the top face's centre (z_true = 2 m) leaves 0.2 d. For short obstacles the error
    is under 0.02 d either way. Both heights are options.
    """

    calibration: CameraCalibration
    # the height a point on a tall obstacle is taken to lie at [m]
    point_z_tall_m: float = 1.0
    # the height a point on a short obstacle is taken to lie at [m]
    point_z_short_m: float = 0.125
    # points of one kind closer than this are the same obstacle [px]
    min_separation_px: float = 8.0

    def obstacles(
        self,
        tall: Sequence[PixelPoint],
        short: Sequence[PixelPoint],
        image_size: tuple[int, int] | None = None,
    ) -> list[SceneObstacle]:
        """The obstacles of pointed pixels, in the calibration's image (``image_size`` (w, h)
        [px] is the size the points are in; they are rescaled when it differs). A short point
        within ``min_separation_px`` of a tall one is dropped: the drone must avoid that one."""
        tall_pts = dedupe(self._rescale(tall, image_size), self.min_separation_px)
        short_pts = [
            p
            for p in dedupe(self._rescale(short, image_size), self.min_separation_px)
            if all(math.hypot(p.u - q.u, p.v - q.v) >= self.min_separation_px for q in tall_pts)
        ]
        out: list[SceneObstacle] = []
        for kind, pts, z in (
            ("tall", tall_pts, self.point_z_tall_m),
            ("short", short_pts, self.point_z_short_m),
        ):
            if not pts:
                continue
            uv = np.array([(p.u, p.v) for p in pts], dtype=np.float64)
            floor = self.calibration.pixel_to_floor(uv, z=z)
            for (u, v), (x, y) in zip(uv, floor, strict=True):
                if np.isfinite(x) and np.isfinite(y):
                    out.append(
                        SceneObstacle(
                            kind=kind,  # type: ignore[arg-type]
                            moving=None,
                            px=(float(u), float(v)),
                            floor_m=(float(x), float(y)),
                        )
                    )
        return out

    def from_replies(
        self, tall_text: str, short_text: str, width: int, height: int
    ) -> list[SceneObstacle]:
        """The obstacles in the two replies (tall prompt, short prompt) about a ``width`` x
        ``height`` image; junk replies give no obstacles."""
        return self.obstacles(
            parse_points(tall_text, width, height),
            parse_points(short_text, width, height),
            (width, height),
        )

    def _rescale(
        self, points: Sequence[PixelPoint], image_size: tuple[int, int] | None
    ) -> list[PixelPoint]:
        if image_size is None or image_size == (self.calibration.width, self.calibration.height):
            return list(points)
        sx = self.calibration.width / image_size[0]
        sy = self.calibration.height / image_size[1]
        return [PixelPoint(p.u * sx, p.v * sy, p.label) for p in points]


def scene_of_frames(
    frames: Sequence[FrameU8],
    ask: Callable[[FrameU8, ObstacleKind], str],
    to_obstacles: PointsToObstacles,
) -> Scene:
    """The scene of ``frames`` (oldest first): ``ask(frame, kind) -> reply text`` is called for
    both kinds on every frame, and motion is marked when there are several."""
    check_frames(frames)
    per_frame: list[list[SceneObstacle]] = []
    for frame in frames:
        height, width = frame.shape[:2]
        tall, short = ask(frame, "tall"), ask(frame, "short")
        logger.debug("replies: tall %r, short %r", tall, short)
        per_frame.append(to_obstacles.from_replies(tall, short, width, height))
    return Scene.from_obstacles(mark_motion(per_frame), frames=len(frames))


def points_options(calibration: CameraCalibration, options: dict[str, object]) -> PointsToObstacles:
    """The :class:`PointsToObstacles` of a backend's options (removed from ``options``)."""
    defaults = PointsToObstacles(calibration)
    return PointsToObstacles(
        calibration,
        point_z_tall_m=float(options.pop("point_z_tall_m", defaults.point_z_tall_m)),  # type: ignore[arg-type]
        point_z_short_m=float(options.pop("point_z_short_m", defaults.point_z_short_m)),  # type: ignore[arg-type]
        min_separation_px=float(
            options.pop("min_separation_px", defaults.min_separation_px)  # type: ignore[arg-type]
        ),
    )


# -- the backend ------------------------------------------------------------------------------


@dataclass(frozen=True)
class VlmConfig:
    """Settings of the local VLM backend (see the module docstring)."""

    # a model directory, or a hub id already in the local HF cache
    model: str = field(default_factory=lambda: os.environ.get(MODEL_ENV, DEFAULT_MODEL))
    # "auto" (CUDA when available), "cpu", "cuda" or "cuda:<n>"
    device: str = "auto"
    # "none", "4bit" (bitsandbytes NF4 on CUDA) or "auto" (4-bit where possible)
    quantization: Quantization = "auto"
    # weights' (and 4-bit compute) dtype: "auto", "float32", "float16" or "bfloat16"
    dtype: str = "auto"
    # length limit of each reply [tokens]
    max_new_tokens: int = 256

    def __post_init__(self) -> None:
        if self.quantization not in ("none", "4bit", "auto"):
            raise ValueError(f"quantization must be none, 4bit or auto, got {self.quantization!r}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {', '.join(_DTYPES)}, got {self.dtype!r}")
        if not (self.device in ("auto", "cpu") or self.device.startswith("cuda")):
            raise ValueError(f"device must be auto, cpu or cuda[:n], got {self.device!r}")
        if self.max_new_tokens < 1:
            raise ValueError(f"max_new_tokens must be at least 1, got {self.max_new_tokens}")


class VlmBackend:
    """Frames in, a scene out, through a local image-text-to-text model that points."""

    name = "vlm"

    def __init__(self, config: VlmConfig, to_obstacles: PointsToObstacles) -> None:
        self.config = config
        self.to_obstacles = to_obstacles
        self.model: Any = None
        self.processor: Any = None
        # what load() chose: the torch device, dtype and quantization actually in use
        self.device: str | None = None
        self.dtype: Any = None
        self.quantization: str | None = None
        self._lock = threading.Lock()

    # -- life cycle ---------------------------------------------------------------------------

    def load(self) -> None:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            import torch
            from transformers import AutoModelForImageTextToText, AutoProcessor
        except ImportError as exc:
            raise BackendError(f"the vlm backend needs torch and transformers: {exc}") from exc

        cfg = self.config
        device = self._resolve_device(torch)
        quantization = self._resolve_quantization(device)
        dtype = self._resolve_dtype(torch, device)
        kwargs: dict[str, Any] = {
            "local_files_only": True,
            "trust_remote_code": False,
            "dtype": dtype,
        }
        if quantization == "4bit":
            # bitsandbytes places the weights itself while loading (this needs accelerate)
            kwargs["device_map"] = {"": device}
            from transformers import BitsAndBytesConfig

            kwargs["quantization_config"] = BitsAndBytesConfig(
                load_in_4bit=True,
                bnb_4bit_quant_type="nf4",
                bnb_4bit_compute_dtype=dtype,
            )
        start = time.perf_counter()
        try:
            processor = AutoProcessor.from_pretrained(
                cfg.model, local_files_only=True, trust_remote_code=False
            )
            model = AutoModelForImageTextToText.from_pretrained(cfg.model, **kwargs)
            if quantization == "none":
                model = model.to(device)  # type: ignore[arg-type]  # stub: to(device: str)
        except (OSError, ValueError, KeyError, ImportError, RuntimeError) as exc:
            raise BackendError(
                f"could not load VLM {cfg.model!r} from local files (no download is tried; give "
                f"a model directory or a hub id already in the HF cache): {exc}"
            ) from exc
        model.eval()
        self.model, self.processor = model, processor
        self.device, self.dtype, self.quantization = device, dtype, quantization
        logger.info(
            "vlm %s (%s) loaded on %s, %s, quantization %s, in %.1f s",
            cfg.model,
            type(model).__name__,
            device,
            str(dtype).removeprefix("torch."),
            quantization,
            time.perf_counter() - start,
        )

    def close(self) -> None:
        on_cuda = bool(self.device and self.device.startswith("cuda"))
        self.model = None
        self.processor = None
        if on_cuda:
            import torch

            torch.cuda.empty_cache()

    # -- perception ---------------------------------------------------------------------------

    def describe(self, frames: Sequence[FrameU8]) -> Scene:
        if self.model is None:
            raise BackendError("the vlm backend is not loaded; call load() first")
        return scene_of_frames(frames, self.generate, self.to_obstacles)

    def parse(self, tall_text: str, short_text: str, width: int, height: int) -> Scene:
        """The single-frame scene of two replies (the step after :meth:`generate`)."""
        return Scene.from_obstacles(
            self.to_obstacles.from_replies(tall_text, short_text, width, height)
        )

    def generate(self, frame: FrameU8, kind: ObstacleKind) -> str:
        """The model's reply to the pointing prompt for ``kind`` about ``frame`` (greedy)."""
        import torch
        from PIL import Image

        height, width = frame.shape[:2]
        prompt = pointing_prompt(kind, "molmo", width, height)
        image = Image.fromarray(np.ascontiguousarray(frame))
        with self._lock:
            try:
                inputs = self._inputs(image, prompt)
                input_len = int(inputs["input_ids"].shape[1])
                with torch.inference_mode():
                    out = self.model.generate(
                        **inputs,
                        max_new_tokens=self.config.max_new_tokens,
                        do_sample=False,
                    )
                text = self._decode(out[:, input_len:])
            except (RuntimeError, ValueError, TypeError, IndexError, KeyError) as exc:
                raise BackendError(f"the VLM failed on a frame: {exc}") from exc
        return text

    # -- helpers ------------------------------------------------------------------------------

    def _inputs(self, image: Any, prompt: str) -> Any:
        """Tokens and pixels for one image and one question, on the model's device."""
        import torch

        proc = self.processor
        if getattr(proc, "chat_template", None):
            messages = [
                {
                    "role": "user",
                    "content": [{"type": "image"}, {"type": "text", "text": prompt}],
                }
            ]
            text = proc.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
        else:
            image_token = getattr(proc, "image_token", None)
            text = f"{image_token}\n{prompt}" if image_token else prompt
        inputs = proc(images=[image], text=[text], return_tensors="pt")
        moved = {}
        for key, value in inputs.items():
            if isinstance(value, torch.Tensor):
                value = value.to(self.model.device)
                if torch.is_floating_point(value):
                    value = value.to(self.dtype)
            moved[key] = value
        return moved

    def _decode(self, new_tokens: Any) -> str:
        proc = self.processor
        decoder = proc if hasattr(proc, "batch_decode") else proc.tokenizer
        return str(decoder.batch_decode(new_tokens, skip_special_tokens=True)[0]).strip()

    def _resolve_device(self, torch: Any) -> str:
        device = self.config.device
        if device == "auto":
            return "cuda" if torch.cuda.is_available() else "cpu"
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise BackendError(f"device {device!r} asked for, but torch sees no CUDA device")
        return device

    def _resolve_quantization(self, device: str) -> str:
        wanted = self.config.quantization
        if wanted == "none":
            return "none"
        problems = []
        if not device.startswith("cuda"):
            problems.append(f"it needs a CUDA device (device is {device!r})")
        for package in ("bitsandbytes", "accelerate"):
            if importlib.util.find_spec(package) is None:
                problems.append(f"{package} is not installed")
        if not problems:
            return "4bit"
        if wanted == "auto":
            logger.info("no 4-bit quantization: %s; loading unquantized", "; ".join(problems))
            return "none"
        raise BackendError(
            "quantization '4bit' (bitsandbytes NF4) is not possible: "
            + "; ".join(problems)
            + ". Use quantization 'none', or 'auto' to fall back to it."
        )

    def _resolve_dtype(self, torch: Any, device: str) -> Any:
        name = self.config.dtype
        if name == "auto":
            if not device.startswith("cuda"):
                return torch.float32
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return getattr(torch, name)


def build(calibration: CameraCalibration, options: dict[str, object]) -> VlmBackend:
    """The ``vlm`` backend of these options (see the module docstring); unknown keys are errors."""
    opts = dict(options)
    to_obstacles = points_options(calibration, opts)
    known = {"model", "device", "quantization", "dtype", "max_new_tokens"}
    unknown = sorted(set(opts) - known)
    if unknown:
        raise ValueError(f"unknown vlm backend options: {', '.join(unknown)}")
    if "max_new_tokens" in opts:
        opts["max_new_tokens"] = int(opts["max_new_tokens"])  # type: ignore[call-overload]
    config = VlmConfig(**{k: v for k, v in opts.items() if v is not None})  # type: ignore[arg-type]
    return VlmBackend(config, to_obstacles)
