"""The ``openai`` backend: a VLM behind an OpenAI-compatible chat-completions server points.

    backend = build(CameraCalibration(), {"base_url": "http://127.0.0.1:8000/v1",
                                          "model": "allenai/Molmo2-8B"})
    backend.load()                          # an HTTP client; no request yet
    scene = backend.describe([frame_rgb])   # two POST /chat/completions per frame

For a server such as vLLM (``vllm serve allenai/Molmo2-8B``). Each frame is sent as a base64
PNG (or JPEG) data URL in an ``image_url`` content part, next to the same pointing prompts the
local ``vlm`` backend uses (:func:`services.vlm_rag.pointing.pointing_prompt`); the reply text
is parsed by :mod:`services.vlm_rag.pointing` and the points become obstacles exactly as in
:mod:`services.vlm_rag.backends.vlm` (:class:`~services.vlm_rag.backends.vlm.PointsToObstacles`).

Requests are greedy (``temperature`` 0). Connection errors, timeouts, HTTP 429 and 5xx are
retried ``retries`` times with exponential backoff (``backoff_s``, doubled each time, at most
``max_backoff_s``; a numeric ``Retry-After`` is honoured within that cap); any other 4xx fails
at once. Every failure is a :class:`~services.vlm_rag.backends.base.BackendError`.

Options: ``base_url`` (the API root, ending in ``/v1``), ``model`` (the served model's name;
when left out, the first of ``GET /models``), ``api_key`` (optional; sent as a bearer token;
default ``$SWARMVLM_OPENAI_API_KEY``), ``timeout_s``, ``retries``, ``backoff_s``,
``max_backoff_s``, ``max_tokens``, ``image_format`` (``png`` | ``jpeg``), ``prompt_style``
(``molmo`` for Molmo-family models, ``json`` for VLMs that answer with JSON points), plus the
point-to-floor options of the vlm backend (``point_z_tall_m``, ``point_z_short_m``,
``min_separation_px``).
"""

from __future__ import annotations

import base64
import io
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np

from services.vlm_rag.backends.base import BackendError, FrameU8
from services.vlm_rag.backends.vlm import PointsToObstacles, points_options, scene_of_frames
from services.vlm_rag.pointing import PromptStyle, pointing_prompt
from services.vlm_rag.scene import ObstacleKind, Scene
from shared.camera_model import CameraCalibration

logger = logging.getLogger(__name__)

API_KEY_ENV = "SWARMVLM_OPENAI_API_KEY"
_RETRY_STATUS = frozenset({429, 500, 502, 503, 504})


@dataclass(frozen=True)
class OpenAIConfig:
    """Settings of the OpenAI-compatible backend (see the module docstring)."""

    # the API root, e.g. http://127.0.0.1:8000/v1
    base_url: str = "http://127.0.0.1:8000/v1"
    # the served model's name; None asks the server (the first of GET /models)
    model: str | None = None
    # a bearer token; None sends no Authorization header
    api_key: str | None = field(default_factory=lambda: os.environ.get(API_KEY_ENV) or None)
    # limit on each request: connect, read, write and pool [s]
    timeout_s: float = 30.0
    # how many times a failed request is tried again (connection, timeout, 429, 5xx)
    retries: int = 2
    # wait before the first retry; doubled after each [s]
    backoff_s: float = 0.5
    # the longest wait between two tries [s]
    max_backoff_s: float = 8.0
    # length limit of each reply [tokens]
    max_tokens: int = 256
    # how the frame is encoded in the data URL: "png" (lossless) or "jpeg"
    image_format: str = "png"
    # "molmo" ("Point to ...") or "json" (asks for a JSON list of pixel points)
    prompt_style: PromptStyle = "molmo"

    def __post_init__(self) -> None:
        if not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must be an http(s) URL, got {self.base_url!r}")
        if self.timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s}")
        if self.retries < 0:
            raise ValueError(f"retries cannot be negative, got {self.retries}")
        if self.backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError("backoff_s and max_backoff_s cannot be negative")
        if self.image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be png or jpeg, got {self.image_format!r}")
        if self.prompt_style not in ("molmo", "json"):
            raise ValueError(f"prompt_style must be molmo or json, got {self.prompt_style!r}")
        if self.max_tokens < 1:
            raise ValueError(f"max_tokens must be at least 1, got {self.max_tokens}")


class OpenAIBackend:
    """Frames in, a scene out, through a remote chat-completions server."""

    name = "openai"

    def __init__(self, config: OpenAIConfig, to_obstacles: PointsToObstacles) -> None:
        self.config = config
        self.to_obstacles = to_obstacles
        self.model: str | None = config.model
        self._client: httpx.Client | None = None

    def load(self) -> None:
        cfg = self.config
        headers = {"Authorization": f"Bearer {cfg.api_key}"} if cfg.api_key else {}
        self._client = httpx.Client(
            base_url=cfg.base_url.rstrip("/") + "/", timeout=cfg.timeout_s, headers=headers
        )
        if self.model is None:
            listing = self._request("GET", "models")
            try:
                self.model = str(listing["data"][0]["id"])
            except (KeyError, IndexError, TypeError) as exc:
                raise BackendError(
                    f"{cfg.base_url}/models lists no model; set the 'model' option"
                ) from exc
        logger.info("openai backend: %s at %s", self.model, cfg.base_url)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def describe(self, frames: Sequence[FrameU8]) -> Scene:
        if self._client is None:
            raise BackendError("the openai backend is not loaded; call load() first")
        return scene_of_frames(frames, self.ask, self.to_obstacles)

    def ask(self, frame: FrameU8, kind: ObstacleKind) -> str:
        """The server's reply to the pointing prompt for ``kind`` about ``frame``."""
        height, width = frame.shape[:2]
        prompt = pointing_prompt(kind, self.config.prompt_style, width, height)
        body = {
            "model": self.model,
            "messages": [
                {
                    "role": "user",
                    "content": [
                        {"type": "text", "text": prompt},
                        {"type": "image_url", "image_url": {"url": self.data_url(frame)}},
                    ],
                }
            ],
            "temperature": 0.0,
            "max_tokens": self.config.max_tokens,
        }
        return reply_text(self._request("POST", "chat/completions", json=body))

    def data_url(self, frame: FrameU8) -> str:
        """``frame`` as a ``data:image/...;base64,`` URL."""
        from PIL import Image

        buffer = io.BytesIO()
        image = Image.fromarray(np.ascontiguousarray(frame))
        image.save(buffer, format=self.config.image_format.upper())
        encoded = base64.b64encode(buffer.getvalue()).decode("ascii")
        return f"data:image/{self.config.image_format};base64,{encoded}"

    def _request(self, method: str, path: str, json: dict[str, Any] | None = None) -> Any:
        """The JSON answer to one request, with the retries of the module docstring."""
        if self._client is None:
            raise BackendError("the openai backend is not loaded; call load() first")
        cfg = self.config
        url = f"{cfg.base_url.rstrip('/')}/{path}"
        problem = ""
        retry_after: float | None = None
        for attempt in range(cfg.retries + 1):
            if attempt:
                backoff = cfg.backoff_s * 2 ** (attempt - 1)
                wait = min(cfg.max_backoff_s, max(backoff, retry_after or 0.0))
                logger.warning(
                    "%s %s: %s; try %d in %.2f s", method, url, problem, attempt + 1, wait
                )
                time.sleep(wait)
            retry_after = None
            try:
                response = self._client.request(method, path, json=json)
            except httpx.TimeoutException:
                problem = f"no answer within {cfg.timeout_s} s"
                continue
            except (httpx.NetworkError, httpx.RemoteProtocolError) as exc:
                problem = f"cannot reach the server ({type(exc).__name__}: {exc})"
                continue
            except httpx.HTTPError as exc:
                raise BackendError(f"{method} {url} failed: {exc}") from exc
            if response.status_code in _RETRY_STATUS:
                problem = f"HTTP {response.status_code}: {_snippet(response)}"
                retry_after = _retry_after_s(response)
                continue
            if response.status_code >= 400:
                raise BackendError(
                    f"{method} {url} was refused with HTTP {response.status_code} (not retried): "
                    f"{_snippet(response)}"
                )
            try:
                return response.json()
            except ValueError as exc:
                raise BackendError(
                    f"{method} {url} answered no JSON: {_snippet(response)}"
                ) from exc
        raise BackendError(f"{method} {url} failed after {cfg.retries + 1} tries: {problem}")


def reply_text(answer: Any) -> str:
    """The assistant's text in a chat-completions answer (a string or a list of text parts)."""
    try:
        content = answer["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError) as exc:
        raise BackendError(f"not a chat-completions answer: {str(answer)[:200]}") from exc
    if content is None:
        return ""
    if isinstance(content, list):
        return "".join(str(part.get("text", "")) for part in content if isinstance(part, dict))
    return str(content)


def _snippet(response: httpx.Response, limit: int = 200) -> str:
    text = response.text.strip().replace("\n", " ")
    return text[:limit] or "(empty body)"


def _retry_after_s(response: httpx.Response) -> float | None:
    try:
        value = float(response.headers.get("retry-after", ""))
    except ValueError:
        return None
    return value if value >= 0 else None


def build(calibration: CameraCalibration, options: dict[str, object]) -> OpenAIBackend:
    """The ``openai`` backend of these options (see the module docstring)."""
    opts = dict(options)
    to_obstacles = points_options(calibration, opts)
    casts: dict[str, type] = {
        "base_url": str,
        "model": str,
        "api_key": str,
        "timeout_s": float,
        "retries": int,
        "backoff_s": float,
        "max_backoff_s": float,
        "max_tokens": int,
        "image_format": str,
        "prompt_style": str,
    }
    unknown = sorted(set(opts) - set(casts))
    if unknown:
        raise ValueError(f"unknown openai backend options: {', '.join(unknown)}")
    values = {k: casts[k](v) for k, v in opts.items() if v is not None}
    return OpenAIBackend(OpenAIConfig(**values), to_obstacles)
