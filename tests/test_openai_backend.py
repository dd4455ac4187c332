"""The ``openai`` backend against a real chat-completions server on 127.0.0.1.

The server is a small FastAPI app run by uvicorn in a thread, on a socket bound to a free port;
each test scripts its answers (status, body, delay) and reads back the requests it received.
Every server is stopped at the end of its fixture, and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import base64
import io
import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from PIL import Image

from services.vlm_rag.backends import openai_compat
from services.vlm_rag.backends.base import BackendError, PerceptionBackend
from services.vlm_rag.pointing import to_molmo2
from shared.camera_model import CameraCalibration

W, H = 640, 480
CAL = CameraCalibration()
KEY = "sk-test-123"


@dataclass
class Script:
    """What the fake server answers, in order; the last answer repeats."""

    # (status, reply text or error body, delay [s]) per request
    answers: list[tuple[int, str, float]] = field(default_factory=list)
    # every request body and its Authorization header, as received
    received: list[tuple[dict[str, Any], str | None]] = field(default_factory=list)

    def next(self) -> tuple[int, str, float]:
        i = min(len(self.received) - 1, len(self.answers) - 1)
        return self.answers[i]


def _app(script: Script) -> FastAPI:
    app = FastAPI()

    @app.post("/v1/chat/completions")
    async def chat(request: Request) -> JSONResponse:
        script.received.append((await request.json(), request.headers.get("authorization")))
        status, text, delay = script.next()
        if delay:
            await asyncio.sleep(delay)
        if status != 200:
            return JSONResponse({"error": {"message": text}}, status_code=status)
        return JSONResponse(
            {
                "id": "chatcmpl-1",
                "object": "chat.completion",
                "model": "served-vlm",
                "choices": [
                    {
                        "index": 0,
                        "message": {"role": "assistant", "content": text},
                        "finish_reason": "stop",
                    }
                ],
            }
        )

    @app.get("/v1/models")
    async def models() -> dict[str, Any]:
        return {"object": "list", "data": [{"id": "served-vlm", "object": "model"}]}

    return app


@dataclass
class Server:
    script: Script
    base_url: str


@pytest.fixture
def server() -> Iterator[Server]:
    script = Script(answers=[(200, "There are none.", 0.0)])
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(
        _app(script), log_level="warning", lifespan="off", timeout_graceful_shutdown=1
    )
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not srv.started:
        assert time.monotonic() < deadline, "the test server did not start within 10 s"
        time.sleep(0.01)
    try:
        yield Server(script, f"http://127.0.0.1:{port}/v1")
    finally:
        srv.should_exit = True
        thread.join(timeout=10.0)
        sock.close()
        assert not thread.is_alive(), "the test server did not stop within 10 s"


def _backend(base_url: str, **options: Any) -> openai_compat.OpenAIBackend:
    opts: dict[str, object] = {
        "base_url": base_url,
        "model": "served-vlm",
        "api_key": KEY,
        "timeout_s": 2.0,
        "retries": 2,
        "backoff_s": 0.01,
    }
    opts.update(options)
    backend = openai_compat.build(CAL, opts)
    backend.load()
    return backend


def _frame() -> np.ndarray:
    frame = np.zeros((H, W, 3), dtype=np.uint8)
    frame[100:140, 200:260] = (200, 120, 40)
    return frame


def _molmo2_at(floor_xy: list[tuple[float, float]], z: float) -> str:
    uv = CAL.world_to_pixel([(x, y, z) for x, y in floor_xy])
    return to_molmo2([(float(u), float(v)) for u, v in uv], W, H, "obstacles")


def test_request_carries_the_frame_as_a_data_url_and_the_bearer_key(server: Server) -> None:
    backend = _backend(server.base_url)
    assert isinstance(backend, PerceptionBackend) and backend.name == "openai"
    backend.describe([_frame()])
    backend.close()
    assert len(server.script.received) == 2  # the tall prompt, then the short one
    prompts = []
    for body, auth in server.script.received:
        assert auth == f"Bearer {KEY}"
        assert body["model"] == "served-vlm" and body["temperature"] == 0.0
        (message,) = body["messages"]
        parts = {p["type"]: p for p in message["content"]}
        prompts.append(parts["text"]["text"])
        url = parts["image_url"]["image_url"]["url"]
        assert url.startswith("data:image/png;base64,")
        image = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
        assert image.size == (W, H)
        assert np.array_equal(np.asarray(image.convert("RGB")), _frame())
    assert "tall obstacles" in prompts[0] and "short obstacles" in prompts[1]


def test_no_key_sends_no_authorization_and_model_comes_from_the_server(server: Server) -> None:
    backend = _backend(server.base_url, api_key=None, model=None)
    assert backend.model == "served-vlm"
    backend.describe([_frame()])
    backend.close()
    assert all(auth is None for _, auth in server.script.received)


def test_pointing_replies_become_the_scene(server: Server) -> None:
    tall_xy, short_xy = [(2.0, 1.0)], [(0.5, -1.5), (-2.5, 2.0)]
    server.script.answers = [
        (200, "Sure. " + _molmo2_at(tall_xy, 1.0), 0.0),
        (200, _molmo2_at(short_xy, 0.125), 0.0),
    ]
    backend = _backend(server.base_url)
    scene = backend.describe([_frame()])
    backend.close()
    assert (scene.tall, scene.short, scene.moving) == (1, 2, None)
    tall = [o.floor_m for o in scene.obstacles if o.kind == "tall"]
    short = [o.floor_m for o in scene.obstacles if o.kind == "short"]
    for want, have in ((tall_xy, tall), (short_xy, short)):
        assert all(math.dist(a, b) < 0.02 for a, b in zip(want, have, strict=True))


def test_json_replies_in_the_json_prompt_style(server: Server) -> None:
    server.script.answers = [(200, "[]", 0.0), (200, '```json\n[{"x": 320, "y": 240}]\n```', 0.0)]
    backend = _backend(server.base_url, prompt_style="json", image_format="jpeg")
    scene = backend.describe([_frame()])
    backend.close()
    assert (scene.tall, scene.short) == (0, 1)
    assert scene.obstacles[0].floor_m == pytest.approx((0.0, 0.0), abs=1e-9)
    body, _ = server.script.received[0]
    content = body["messages"][0]["content"]
    assert "JSON" in content[0]["text"]
    assert content[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")


def test_two_500s_then_200_is_retried_and_succeeds(server: Server) -> None:
    server.script.answers = [
        (500, "overloaded", 0.0),
        (503, "still overloaded", 0.0),
        (200, '<points coords="1 1 500 500">rack</points>', 0.0),
    ]
    backend = _backend(server.base_url, retries=2)
    text = backend.ask(_frame(), "tall")
    backend.close()
    assert len(server.script.received) == 3
    assert "<points" in text


def test_429_is_retried_too(server: Server) -> None:
    server.script.answers = [(429, "slow down", 0.0), (200, "There are none.", 0.0)]
    backend = _backend(server.base_url, retries=1)
    assert backend.ask(_frame(), "short") == "There are none."
    backend.close()
    assert len(server.script.received) == 2


def test_400_is_not_retried(server: Server) -> None:
    server.script.answers = [(400, "image_url is not supported by this model", 0.0)]
    backend = _backend(server.base_url, retries=3)
    with pytest.raises(BackendError, match="HTTP 400.*not retried.*image_url is not supported"):
        backend.describe([_frame()])
    backend.close()
    assert len(server.script.received) == 1


def test_500_every_time_fails_after_the_retries(server: Server) -> None:
    server.script.answers = [(500, "broken", 0.0)]
    backend = _backend(server.base_url, retries=2)
    with pytest.raises(BackendError, match="after 3 tries: HTTP 500"):
        backend.ask(_frame(), "tall")
    backend.close()
    assert len(server.script.received) == 3


def test_a_server_that_never_answers_times_out_after_the_retries(server: Server) -> None:
    server.script.answers = [(200, "too late", 3.0)]
    backend = _backend(server.base_url, timeout_s=0.3, retries=1)
    start = time.monotonic()
    with pytest.raises(BackendError, match="after 2 tries: no answer within 0.3 s"):
        backend.ask(_frame(), "tall")
    elapsed = time.monotonic() - start
    backend.close()
    assert len(server.script.received) == 2
    assert 0.6 <= elapsed < 2.5


def test_a_closed_port_is_a_backend_error() -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens there now
    backend = _backend(f"http://127.0.0.1:{port}/v1", retries=2, backoff_s=0.01)
    start = time.monotonic()
    with pytest.raises(BackendError, match="after 3 tries: cannot reach the server"):
        backend.describe([_frame()])
    backend.close()
    assert time.monotonic() - start < 5.0
    with pytest.raises(BackendError, match="cannot reach"):
        _backend(f"http://127.0.0.1:{port}/v1", model=None, retries=0)


def test_bad_replies_and_options() -> None:
    assert openai_compat.reply_text({"choices": [{"message": {"content": None}}]}) == ""
    parts = {"choices": [{"message": {"content": [{"type": "text", "text": "a"}, {"text": "b"}]}}]}
    assert openai_compat.reply_text(parts) == "ab"
    with pytest.raises(BackendError, match="not a chat-completions answer"):
        openai_compat.reply_text({"error": "x"})
    with pytest.raises(ValueError, match="unknown openai backend options"):
        openai_compat.build(CAL, {"url": "http://x"})
    with pytest.raises(ValueError, match="base_url"):
        openai_compat.build(CAL, {"base_url": "127.0.0.1:8000"})
    with pytest.raises(BackendError, match="not loaded"):
        openai_compat.build(CAL, {}).describe([_frame()])
