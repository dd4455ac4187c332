"""The perception bridge: camera frames from the bus to the service, answers back as parameters.

    swarmvlm perception-bridge --connect tcp/127.0.0.1:7447 --url http://127.0.0.1:8080

It keeps the recent camera frames, and every ``period_s`` (sim time in lockstep, wall time in
realtime) sends the service two of them, the newest and one at least ``min_gap_s`` older, so
moving obstacles can be told from static ones. Each answer is published as
``PerceptionParams``; the robot agent adopts it by the rules of ``docs/DESIGN.md`` (twice the same
confident case in a row). If the service is down or slow, nothing is published, the agents keep
the parameters they have, and the bridge retries with exponential backoff: perception failing
never stops anything moving.

In ``lockstep`` the bridge takes part in the world's barrier on ticks that carry a frame: it
answers such a tick with an ``Ack`` on ``perception/ack`` after its request for that frame (if
one was due) has been answered and published, so a run with perception is deterministic. Its
liveliness token is declared once the service reports ready.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import httpx

from shared.bus import Bus
from shared.keys import Keys
from shared.messages import Ack, CameraFrame, PerceptionParams
from shared.runtime import Timing

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BridgeConfig:
    # the perception service's base URL
    url: str = "http://127.0.0.1:8080"
    timing: Timing = "lockstep"
    # one request per this many seconds (sim time in lockstep, wall time in realtime) [s]
    period_s: float = 1.0
    # the older frame of a request is at least this much older than the newest [s]
    min_gap_s: float = 0.5
    # one request may take this long [s, wall]
    timeout_s: float = 5.0
    # after a failure wait this long, doubling up to backoff_max_s [s]
    backoff_s: float = 0.5
    backoff_max_s: float = 10.0
    # how long to wait for the service's /readyz at start-up [s, wall]
    ready_timeout_s: float = 180.0
    # frames kept [-]
    history: int = 16
    # the team's start and goal (x0, y0, x1, y1) [m], sent so the scene's features can be
    # measured against the route; None leaves those features unknown
    route: tuple[float, float, float, float] | None = None


@dataclass
class BridgeStats:
    requests: int = 0
    answers: int = 0
    failures: int = 0
    last_case: str | None = None


class PerceptionBridge:
    def __init__(self, bus: Bus, keys: Keys, cfg: BridgeConfig) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.frames = bus.queue(keys.camera_frame, CameraFrame, maxsize=cfg.history)
        self.stats = BridgeStats()
        self._held: deque[CameraFrame] = deque(maxlen=cfg.history)
        self._last_request_t: float | None = None
        self._retry_at = -float("inf")
        self._backoff = cfg.backoff_s
        self._client = httpx.Client(base_url=cfg.url, timeout=cfg.timeout_s)

    # ------------------------------------------------------------------ start-up
    def wait_ready(self, stop: threading.Event) -> bool:
        """Poll ``/readyz`` until the service is ready (True) or the time is up (False)."""
        deadline = time.monotonic() + self.cfg.ready_timeout_s
        said = False
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                r = self._client.get("/readyz", timeout=2.0)
                if r.status_code == 200:
                    logger.info("perception service at %s is ready: %s", self.cfg.url, r.json())
                    return True
                detail = r.text[:200]
            except httpx.HTTPError as exc:
                detail = f"{type(exc).__name__}: {exc}"
            if not said:
                logger.info("waiting for the perception service at %s (%s)", self.cfg.url, detail)
                said = True
            stop.wait(0.5)
        if not stop.is_set():
            logger.error(
                "the perception service at %s was not ready within %.0f s",
                self.cfg.url,
                self.cfg.ready_timeout_s,
            )
        return False

    # --------------------------------------------------------------------- frames
    def _pick(self, now: CameraFrame) -> list[CameraFrame] | None:
        """The frames of a request due now: one at least ``min_gap_s`` older, and ``now``."""
        if self._last_request_t is not None and now.t - self._last_request_t < self.cfg.period_s:
            return None
        older = [f for f in self._held if now.t - f.t >= self.cfg.min_gap_s - 1e-9]
        if not older:
            return None
        return [older[-1], now]

    def _clock(self, frame: CameraFrame) -> float:
        return frame.t if self.cfg.timing == "lockstep" else time.monotonic()

    def handle(self, frame: CameraFrame) -> None:
        """Take one frame: send a request if one is due, publish the answer."""
        chosen = self._pick(frame)
        self._held.append(frame)
        if chosen is None:
            return
        if self._clock(frame) < self._retry_at:
            return
        self._last_request_t = frame.t
        answer = self._request(chosen)
        if answer is None:
            self.stats.failures += 1
            self._retry_at = self._clock(frame) + self._backoff
            self._backoff = min(self._backoff * 2.0, self.cfg.backoff_max_s)
            return
        self._backoff = self.cfg.backoff_s
        self.stats.answers += 1
        p = answer["params"]
        self.bus.publish(
            self.keys.params_perception,
            PerceptionParams(
                t=frame.t,
                case_id=answer["case_id"],
                confident=bool(answer["confident"]),
                distance=float(answer["distance"]),
                m=p["m"],
                k=p["k"],
                d=p["d"],
                f_coeff=p["f_coeff"],
            ),
        )
        if answer["case_id"] != self.stats.last_case:
            logger.info(
                "perception: case %s at t=%.2f s (distance %.3f, %s)",
                answer["case_id"],
                frame.t,
                answer["distance"],
                "confident" if answer["confident"] else f"not confident: {answer['reason']}",
            )
        self.stats.last_case = answer["case_id"]

    def _request(self, frames: list[CameraFrame]) -> dict[str, Any] | None:
        files = [
            ("image", (f"frame_{f.tick}.{f.encoding}", f.data, f"image/{f.encoding}"))
            for f in frames
        ]
        self.stats.requests += 1
        query: dict[str, str] = {}
        if self.cfg.route is not None:
            query["route"] = ",".join(f"{x:.3f}" for x in self.cfg.route)
        gap = frames[-1].t - frames[0].t
        if len(frames) > 1 and 0.0 < gap <= 60.0:
            query["frame_gap_s"] = f"{gap:.4f}"
        try:
            r = self._client.post("/v1/perceive", files=files, params=query)
        except httpx.HTTPError as exc:
            logger.warning("perception request failed (%s: %s); retrying", type(exc).__name__, exc)
            return None
        if r.status_code != 200:
            logger.warning("perception answered %d: %s", r.status_code, r.text[:300])
            return None
        try:
            body: dict[str, Any] = r.json()
            body["params"]["m"]  # noqa: B018 - the shape is checked here, not later
            return body
        except (ValueError, KeyError, TypeError) as exc:
            logger.warning("perception answered something unreadable: %s", exc)
            return None

    # ----------------------------------------------------------------------- loop
    def run(self, stop: threading.Event) -> None:
        if not self.wait_ready(stop):
            return
        self.bus.token("perception")
        while not stop.is_set():
            frame = self.frames.get(timeout=0.2)
            if frame is None:
                continue
            self.handle(frame)
            if self.cfg.timing == "lockstep" and frame.tick is not None:
                self.bus.publish(self.keys.perception_ack, Ack(tick=frame.tick, agent="perception"))
        logger.info(
            "perception bridge stops: %d requests, %d answers, %d failures",
            self.stats.requests,
            self.stats.answers,
            self.stats.failures,
        )

    def close(self) -> None:
        self._client.close()
