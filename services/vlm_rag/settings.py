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

from services.vlm_rag.cases import default_cases_path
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
    # largest request body [bytes]; enforced while reading
    max_body_bytes: int = Field(default=10 * 1024 * 1024, ge=1024)
    # largest image [pixels]; a bigger one is refused before it is decoded (decompression bombs)
    max_pixels: int = Field(default=4096 * 4096, ge=256)
    # most frames in one request
    max_frames: int = Field(default=8, ge=1, le=64)
    # retrieval: see services/vlm_rag/retrieval.py
    max_distance: float = Field(default=0.02, gt=0.0)
    min_margin: float = Field(default=0.01, ge=0.0)
    fallback_case: str = "III"
    # neighbours fetched from the index per request
    search_k: int = Field(default=16, ge=2, le=1024)
    # descriptions whose embeddings are kept (0: embed every request afresh)
    embed_cache_size: int = Field(default=4096, ge=0)
    # PyTorch intra-op threads for the backend and the embedder (0: PyTorch's default, one per
    # core). The model runs one request at a time, so its threads are how it uses the cores.
    torch_threads: int = Field(default=0, ge=0, le=256)
    # the camera
    calibration: Calibration = Field(default_factory=Calibration)
    # log level of the service
    log_level: Literal["debug", "info", "warning", "error"] = "info"


@lru_cache
def get_settings() -> Settings:
    return Settings()
