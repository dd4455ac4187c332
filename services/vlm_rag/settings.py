"""The perception service's settings: environment variables with the ``SWARMVLM_PERCEPTION_``
prefix (or a ``.env`` file), over these defaults.

    SWARMVLM_PERCEPTION_BACKEND=detector SWARMVLM_PERCEPTION_PORT=8080 swarmvlm serve
    SWARMVLM_PERCEPTION_ADMIN_TOKEN=s3cret ...        # enables PUT/DELETE /v1/cases
    SWARMVLM_PERCEPTION_CALIBRATION='{"position": [0, 0, 7.5]}'   # nested fields as JSON

``get_settings()`` is cached, so a process reads its environment once; tests build a
:class:`Settings` themselves and hand it to :func:`services.vlm_rag.app.create_app`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.vlm_rag.cases import (
    DEFAULT_HISTORY_PER_CASE,
    DEFAULT_HISTORY_TOTAL,
    DEFAULT_MAX_CASES,
    Bounds,
    default_cases_path,
)
from shared.camera_model import CameraCalibration

ENV_PREFIX = "SWARMVLM_PERCEPTION_"


class Calibration(BaseModel):
    """The camera's intrinsics and pose (docs/DESIGN.md, the camera); the default is the
    simulator's camera."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # image size [px]
    width: int = Field(default=640, ge=16, le=8192)
    height: int = Field(default=480, ge=16, le=8192)
    # vertical field of view [deg]
    fov_v_deg: float = Field(default=60.0, gt=1.0, lt=179.0)
    # camera centre [m; world frame]
    position: tuple[float, float, float] = (0.0, 0.0, 7.0)
    # rotation of the image axes about world z [rad]
    yaw: float = 0.0

    def camera(self) -> CameraCalibration:
        return CameraCalibration(
            width=self.width,
            height=self.height,
            fov_v_deg=self.fov_v_deg,
            position=self.position,
            yaw=self.yaw,
        )


def default_torch_threads() -> int:
    """Half the cores, at least one (the measurement: docs/PERCEPTION.md, settings)."""
    return max(1, (os.cpu_count() or 1) // 2)


def _state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "swarmvlm"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_file=".env", extra="ignore", env_nested_delimiter="__"
    )

    # which backend describes the scene: detector (CPU default), vlm, openai
    backend: str = "detector"
    # backend-specific options (JSON object), e.g. {"model": "/models/Molmo2-8B"} for vlm
    backend_options: dict[str, Any] = Field(default_factory=dict)
    # where uvicorn listens
    host: str = "127.0.0.1"
    port: int = Field(default=8080, ge=0, le=65535)
    # the case database the service reads and writes; created from the packaged one if missing
    cases_path: Path = Field(default_factory=lambda: _state_dir() / "cases.json")
    # the database copied to cases_path on first start
    seed_cases_path: Path = Field(default_factory=default_cases_path)
    # bearer token for PUT/DELETE /v1/cases; unset disables case changes
    admin_token: SecretStr | None = None
    # largest body of POST /v1/perceive [bytes]; enforced while reading
    max_body_bytes: int = Field(default=10 * 1024 * 1024, ge=1024)
    # largest body of PUT /v1/cases/{id} [bytes] (the largest valid case is about 160 kB);
    # routes that take no body refuse one
    max_case_body_bytes: int = Field(default=256 * 1024, ge=1024)
    # the whole body must have arrived this long after the headers [s]; 408 otherwise
    body_timeout_s: float = Field(default=10.0, gt=0.0, le=3600.0)
    # largest image [pixels]; a bigger one is refused before it is decoded (decompression bombs)
    max_pixels: int = Field(default=4096 * 4096, ge=256)
    # most frames in one request
    max_frames: int = Field(default=8, ge=1, le=64)
    # retrieval: see services/vlm_rag/retrieval.py
    max_distance: float = Field(default=0.02, gt=0.0)
    min_margin: float = Field(default=0.01, ge=0.0)
    fallback_case: str = "III"
    # where a confident answer's parameters come from: "experience" (the experience database,
    # docs/DESIGN.md "Experiences") or "paper" (the matched case's Table I row)
    params_from: str = Field(default="experience", pattern="^(experience|paper)$")
    # the experience database (default: the one shipped) and whether to blend neighbours
    experience_path: Path | None = None
    experience_blend: bool = False
    # neighbours fetched from the index per request
    search_k: int = Field(default=16, ge=2, le=1024)
    # descriptions whose embeddings are kept (0: embed every request afresh)
    embed_cache_size: int = Field(default=4096, ge=0)
    # PyTorch intra-op threads for the backend and the embedder (0: PyTorch's default, one per
    # core). The default, half the cores, is measured (docs/PERCEPTION.md, settings): the model
    # runs one request at a time, and the other cores decode the next frames.
    torch_threads: int = Field(default_factory=default_torch_threads, ge=0, le=256)
    # perceive requests being decoded or computed at once; more wait in a queue
    max_in_flight: int = Field(default=2, ge=1, le=64)
    # perceive requests waiting for a slot; past it, 503 overloaded with Retry-After at once
    max_queue: int = Field(default=8, ge=0, le=1024)
    # the Retry-After of a 503 overloaded [s]
    retry_after_s: int = Field(default=1, ge=1, le=3600)
    # earlier revisions kept per case and in all (the oldest go first), and most cases stored
    history_per_case: int = Field(default=DEFAULT_HISTORY_PER_CASE, ge=0, le=1000)
    max_history: int = Field(default=DEFAULT_HISTORY_TOTAL, ge=0, le=100_000)
    max_cases: int = Field(default=DEFAULT_MAX_CASES, ge=1, le=4096)
    # uvicorn: connections and requests at once before its own plain-text 503
    # (limit_concurrency), idle keep-alive [s] (timeout_keep_alive), the largest request head
    # [bytes] (h11_max_incomplete_event_size)
    max_connections: int = Field(default=128, ge=4, le=65536)
    keep_alive_s: int = Field(default=5, ge=1, le=300)
    max_header_bytes: int = Field(default=16 * 1024, ge=1024, le=1024 * 1024)
    # the camera
    calibration: Calibration = Field(default_factory=Calibration)
    # log level of the service
    log_level: Literal["debug", "info", "warning", "error"] = "info"


def case_bounds(s: Settings) -> Bounds:
    """What a change to the case database keeps, from the settings."""
    return Bounds(s.history_per_case, s.max_history, s.max_cases)


@lru_cache
def get_settings() -> Settings:
    return Settings()
