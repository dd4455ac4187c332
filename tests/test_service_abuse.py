"""The perception service under abuse: bodies that are too large, too slow or cut off, frames that
declare the wrong size, made-up methods, more requests than it can take, and case changes that
would grow its history or slip strings in for numbers.

The app is the real one, with the real pipeline object over a fake backend (a gate a test opens
and closes) and a hash embedder, so nothing loads a model. The real-HTTP tests serve it with the
service's own uvicorn configuration on a thread. No test measures time: each waits for an event
with a generous bound, and "at once" means "while the backend is still held shut"."""

from __future__ import annotations

import asyncio
import hashlib
import io
import json
import logging
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient
from PIL import Image, ImageFile

from services.vlm_rag.admission import Admission
from services.vlm_rag.app import create_app
from services.vlm_rag.cases import CaseDatabase
from services.vlm_rag.errors import ApiError
from services.vlm_rag.metrics import METHODS
from services.vlm_rag.pipeline import Perceiver, rules_from
from services.vlm_rag.scene import Scene
from services.vlm_rag.server import uvicorn_config
from services.vlm_rag.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
FRAME = (ROOT / "docs" / "frames" / "case2_good.png").read_bytes()
TOKEN = "abuse-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WAIT_S = 60.0


class GatedBackend:
    """Two tall obstacles and one short (case II), once ``gate`` is open."""

    name = "fake"

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.gate.set()
        self.calls = 0
        self.entered = threading.Semaphore(0)

    def load(self) -> None:
        pass

    def close(self) -> None:
        pass

    def describe(self, frames: list[Any]) -> Scene:
        self.calls += 1
        self.entered.release()
        assert self.gate.wait(WAIT_S), "the test never opened the gate"
        return Scene(tall=2, short=1, moving=None if len(frames) == 1 else 0)


class HashEmbedder:
    """The same text, the same unit vector; different texts, far apart."""

    def encode(self, texts: list[str]) -> np.ndarray:
        out = np.empty((len(texts), 384), np.float32)
        for i, text in enumerate(texts):
            seed = int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")
            v = np.random.default_rng(seed).standard_normal(384)
            out[i] = v / np.linalg.norm(v)
        return out


def make_app(tmp: Path, **overrides: Any) -> tuple[FastAPI, GatedBackend]:
    backend = GatedBackend()

    def factory(s: Settings, db: CaseDatabase) -> Perceiver:
        return Perceiver(backend, HashEmbedder(), db, rules_from(s), s.search_k)  # type: ignore[arg-type]

    settings = Settings(cases_path=tmp / "cases.json", admin_token=TOKEN, **overrides)
    return create_app(settings, factory), backend


def wait_for(what: Callable[[], bool], message: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not what():
        assert time.monotonic() < deadline, message
        time.sleep(0.02)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    app, _ = make_app(tmp_path, history_per_case=3, max_cases=8)
    with TestClient(app) as c:
        wait_for(lambda: c.get("/readyz").status_code == 200, "not ready")
        yield c


@contextmanager
def serving(app: FastAPI) -> Iterator[tuple[str, int, uvicorn.Server]]:
    """``app`` under uvicorn, configured as ``swarmvlm serve`` does, on a free loopback port."""
    s: Settings = app.state.service.settings
    server = uvicorn.Server(uvicorn_config(s.model_copy(update={"port": 0}), app))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started or not thread.is_alive(), "uvicorn did not start")
        assert server.started, "uvicorn failed to start"
        port = server.servers[0].sockets[0].getsockname()[1]
        url = f"http://127.0.0.1:{port}"
        wait_for(lambda: httpx.get(url + "/readyz").status_code == 200, "not ready")
        yield url, port, server
    finally:
        server.should_exit = True
        thread.join(WAIT_S)


def head(method: str, path: str, length: int, **headers: str) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", "Host: test", f"Content-Length: {length}"]
    lines += [f"{k.replace('_', '-')}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def read_answer(sock: socket.socket) -> tuple[int, dict[str, str], dict[str, Any]]:
    """The status, headers and JSON body of the one answer on ``sock``."""
    sock.settimeout(WAIT_S)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"the connection closed before an answer: {data!r}"
        data += chunk
    top, _, rest = data.partition(b"\r\n\r\n")
    status_line, *header_lines = top.decode().split("\r\n")
    headers = {k.lower(): v.strip() for k, v in (h.split(":", 1) for h in header_lines)}
    while len(rest) < int(headers["content-length"]):
        rest += sock.recv(65536)
    return int(status_line.split()[1]), headers, json.loads(rest)


def closed_by_server(sock: socket.socket) -> bool:
    sock.settimeout(WAIT_S)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True


def series(url: str, name: str = "swarmvlm_http_requests_total") -> list[dict[str, str]]:
    text = httpx.get(url + "/metrics").text
    return [
        dict(re.findall(r'(\w+)="([^"]*)"', line))
        for line in text.splitlines()
        if line.startswith(name + "{")
    ]


def statuses(url: str, route: str) -> set[str]:
    return {s["status"] for s in series(url) if s["route"] == route}


# ------------------------------------------------------------------------ bodies


def test_a_case_change_without_the_token_is_refused_before_its_body_is_read(
    tmp_path: Path,
) -> None:
    """A PUT declaring 20 MB is answered 401 after 32 kB: had the server waited for the rest of
    the body, no answer would come (until the body timeout's 408)."""
    app, _ = make_app(tmp_path)
    with serving(app) as (url, port, _):
        for auth in ({}, {"Authorization": "Bearer wrong"}):
            with socket.create_connection(("127.0.0.1", port)) as sock:
                sock.sendall(head("PUT", "/v1/cases/II", 20_000_000, **auth) + b"{" * 32768)
                status, headers, body = read_answer(sock)
                assert status == 401 and body["error"]["code"] == "unauthorized"
                assert headers["connection"] == "close" and closed_by_server(sock)
        # with the token, a declared size over the case limit is refused before reading too
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.sendall(head("PUT", "/v1/cases/II", 20_000_000, **AUTH) + b"{" * 1000)
            status, _, body = read_answer(sock)
            assert status == 413 and body["error"]["code"] == "body_too_large"

        def chunks() -> Iterator[bytes]:  # chunked: no Content-Length to trust
            for _ in range(8):
                yield b" " * 65536

        r = httpx.put(url + "/v1/cases/II", content=chunks(), headers=AUTH)
        assert r.status_code == 413 and r.json()["error"]["code"] == "body_too_large"
        assert httpx.get(url + "/v1/cases/II").status_code == 200  # still serving


def test_a_body_that_does_not_arrive_is_answered_408_and_its_connection_closed(
    tmp_path: Path,
) -> None:
    app, backend = make_app(tmp_path, body_timeout_s=0.5)
    with serving(app) as (url, port, _):
        socks = [socket.create_connection(("127.0.0.1", port)) for _ in range(3)]
        try:
            socks[0].sendall(
                head("POST", "/v1/perceive", 5000, Content_Type="image/png") + FRAME[:99]
            )
            socks[1].sendall(head("PUT", "/v1/cases/II", 5000, **AUTH) + b'{"title"')
            socks[2].sendall(
                head("POST", "/v1/perceive", 5000, Content_Type="multipart/form-data; boundary=b")
            )
            for sock in socks:
                status, headers, body = read_answer(sock)
                assert status == 408 and body["error"]["code"] == "body_timeout"
                assert headers["connection"] == "close" and closed_by_server(sock)
        finally:
            for sock in socks:
                sock.close()
        assert backend.calls == 0
        assert statuses(url, "/v1/perceive") == {"408"}


def test_a_client_that_leaves_mid_body_is_counted_499_and_logged_in_one_line(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    app, backend = make_app(tmp_path)
    with serving(app) as (url, port, _):
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.sendall(
                head("POST", "/v1/perceive", 100_000, Content_Type="image/png") + FRAME[:500]
            )
        wait_for(lambda: "499" in statuses(url, "/v1/perceive"), "the disconnect was not counted")
        assert statuses(url, "/v1/perceive") == {"499"} and backend.calls == 0
    lines = [r for r in caplog.records if "client closed the connection" in r.getMessage()]
    assert len(lines) == 1 and "while sending its body" in lines[0].getMessage(), lines
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


def test_routes_that_take_no_body_refuse_one(client: TestClient) -> None:
    r = client.request("GET", "/v1/cases", content=b"x" * 10)
    assert r.status_code == 413 and r.json()["error"]["code"] == "body_too_large"
    r = client.request("DELETE", "/v1/cases/V", content=b"{}", headers=AUTH)
    assert r.status_code == 413
    assert client.get("/v1/cases").status_code == 200


# ------------------------------------------------------------------------ frames


def _png_declaring(w: int, h: int) -> bytes:
    buf = io.BytesIO()
    Image.new("L", (w, h)).save(buf, "PNG")
    return buf.getvalue()


def test_a_frame_of_the_wrong_size_is_refused_from_its_header(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    decoded: list[str] = []
    real_load = ImageFile.ImageFile.load

    def spy(self: ImageFile.ImageFile) -> Any:
        decoded.append(self.format or "?")
        return real_load(self)

    monkeypatch.setattr(ImageFile.ImageFile, "load", spy)
    png = _png_declaring(4096, 4096)
    assert len(png) < 64 * 1024, len(png)  # about 16 kB that would decode to 16 M pixels
    buf = io.BytesIO()
    Image.new("L", (4096, 4096)).save(buf, "JPEG")
    for data, kind in ((png, "image/png"), (buf.getvalue(), "image/jpeg")):
        r = client.post("/v1/perceive", content=data, headers={"Content-Type": kind})
        assert r.status_code == 422 and r.json()["error"]["code"] == "wrong_image_size", r.text
        assert "4096x4096" in r.json()["error"]["message"]
        files = [("image", ("a.png", FRAME, "image/png")), ("image", ("b", data, kind))]
        r = client.post("/v1/perceive", files=files)  # the first frame is fine: neither decoded
        assert r.status_code == 422 and "image 1 is 4096x4096" in r.json()["error"]["message"]
    assert decoded == []
    backend = client.app.state.service.perceiver.backend  # type: ignore[attr-defined]
    assert backend.calls == 0
    r = client.post("/v1/perceive", content=FRAME, headers={"Content-Type": "image/png"})
    assert r.status_code == 200 and r.json()["case_id"] == "II"
    assert decoded and set(decoded) == {"PNG"}  # the spy sees a decode when there is one


# ------------------------------------------------------------------------ metrics


def test_made_up_methods_and_paths_leave_the_label_set_bounded(tmp_path: Path) -> None:
    app, _ = make_app(tmp_path)
    with serving(app) as (url, _, _):
        with httpx.Client(base_url=url) as c:

            def burst(start: int, n: int) -> None:
                for i in range(start, start + n):
                    assert c.request(f"M{i}X", "/v1/perceive").status_code == 405
                    assert c.request(f"Q{i}", f"/nowhere/{i}").status_code in (404, 405)

            burst(0, 20)
            c.get("/metrics")  # its own series, from the next scrape on
            size = len(c.get("/metrics").text.splitlines())
            burst(20, 180)
            assert len(c.get("/metrics").text.splitlines()) == size
        labels = series(url)
        paths = set(app.openapi()["paths"]) | {"/openapi.json", "/docs", "/redoc", "unmatched"}
        assert {s["method"] for s in labels} <= METHODS | {"other"}
        assert {s["route"] for s in labels} <= paths
        assert {s["method"] for s in labels if s["route"] == "/v1/perceive"} == {"other"}


# ----------------------------------------------------------------- backpressure


def _post(url: str, out: list[int]) -> threading.Thread:
    def run() -> None:
        r = httpx.post(
            url + "/v1/perceive",
            content=FRAME,
            headers={"Content-Type": "image/png"},
            timeout=WAIT_S,
        )
        out.append(r.status_code)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_requests_past_the_queue_get_503_with_retry_after_at_once(tmp_path: Path) -> None:
    app, backend = make_app(tmp_path, max_in_flight=1, max_queue=1, retry_after_s=3)
    admission = app.state.service.admission
    with serving(app) as (url, _, _):
        backend.gate.clear()
        held: list[int] = []
        first = _post(url, held)
        assert backend.entered.acquire(timeout=WAIT_S)  # the first is in the backend, held
        second = _post(url, held)
        wait_for(lambda: admission.waiting == 1, "the second request never queued")
        for _ in range(3):  # answered while the backend is still held shut
            r = httpx.post(
                url + "/v1/perceive", content=FRAME, headers={"Content-Type": "image/png"}
            )
            assert r.status_code == 503 and r.headers["retry-after"] == "3", r.text
            assert r.json()["error"]["code"] == "overloaded"
        assert held == [] and backend.calls == 1
        metrics = httpx.get(url + "/metrics").text
        assert "swarmvlm_perceive_in_flight 1.0" in metrics
        assert "swarmvlm_perceive_queued 1.0" in metrics
        backend.gate.set()
        first.join(WAIT_S)
        second.join(WAIT_S)
        assert held == [200, 200] and backend.calls == 2
        assert statuses(url, "/v1/perceive") == {"200", "503"}


def test_a_queued_request_whose_client_left_is_not_computed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    app, backend = make_app(tmp_path, max_in_flight=1, max_queue=4)
    admission = app.state.service.admission
    with serving(app) as (url, port, server):
        backend.gate.clear()
        held: list[int] = []
        first = _post(url, held)
        assert backend.entered.acquire(timeout=WAIT_S)
        with socket.create_connection(("127.0.0.1", port)) as sock:  # a whole request, then gone
            sock.sendall(head("POST", "/v1/perceive", len(FRAME), Content_Type="image/png") + FRAME)
            wait_for(lambda: admission.waiting == 1, "the request never queued")
            mine = sock.getsockname()[1]
        wait_for(
            lambda: all(
                getattr(c, "client", None) != ("127.0.0.1", mine)
                for c in list(server.server_state.connections)
            ),
            "uvicorn did not see the client leave",
        )
        backend.gate.set()
        first.join(WAIT_S)
        wait_for(lambda: "499" in statuses(url, "/v1/perceive"), "the dropped request not counted")
        assert held == [200] and backend.calls == 1 and admission.running == 0
    lines = [r.getMessage() for r in caplog.records if "client closed" in r.getMessage()]
    assert len(lines) == 1 and "waited (not computed)" in lines[0], lines


def test_the_gate_serves_in_order_and_forgets_cancelled_waiters() -> None:
    async def scenario() -> list[str]:
        gate = Admission(max_in_flight=1, max_queue=2)
        order: list[str] = []
        release = asyncio.Event()

        async def job(name: str) -> None:
            async with gate.slot():
                order.append(name)
                await release.wait()

        a = asyncio.create_task(job("a"))
        await asyncio.sleep(0)
        b, c = asyncio.create_task(job("b")), asyncio.create_task(job("c"))
        await asyncio.sleep(0)
        assert gate.running == 1 and gate.waiting == 2
        with pytest.raises(ApiError) as full:
            await job("d")
        assert full.value.status == 503 and full.value.headers == {"Retry-After": "1"}
        b.cancel()
        await asyncio.sleep(0)
        assert gate.waiting == 1
        release.set()
        await asyncio.gather(a, c)
        assert b.cancelled() and gate.running == 0 and gate.waiting == 0
        return order

    assert asyncio.run(scenario()) == ["a", "c"]


# -------------------------------------------------------------------------- cases


def _update(m: Any = 1.6, **extra: Any) -> dict[str, Any]:
    return {
        "title": "II, retuned",
        "params": {"m": m, "k": 3, "d": 3.4, "f_coeff": 0.4},
        "layout": {"tall": [2, 2], "short": [1, 1]},
        "layout_source": "paper",
        **extra,
    }


def test_the_history_keeps_the_newest_revisions_of_each_case(client: TestClient) -> None:
    for i in range(8):  # history_per_case=3
        r = client.put("/v1/cases/II", json=_update(1.5 + 0.01 * i), headers=AUTH)
        assert r.status_code == 200, r.text
    new = {**_update(), "layout": {"tall": [0, 0], "short": [0, 0]}, "title": "empty floor"}
    for _ in range(5):
        assert client.put("/v1/cases/EMPTY", json=new, headers=AUTH).status_code == 200
    assert client.delete("/v1/cases/EMPTY", headers=AUTH).status_code == 204
    history = client.get("/v1/cases").json()["history"]
    assert [h["revision"] for h in history if h["id"] == "II"] == [6, 7, 8]
    assert [h["revision"] for h in history if h["id"] == "EMPTY"] == [3, 4, 5]
    on_disk = CaseDatabase.load(client.app.state.service.settings.cases_path)  # type: ignore[attr-defined]
    assert [h.model_dump(mode="json") for h in on_disk.history] == history


def test_case_fields_are_typed_strictly_and_bounded(client: TestClient) -> None:
    def put(body: dict[str, Any], case_id: str = "II") -> Any:
        return client.put(f"/v1/cases/{case_id}", json=body, headers=AUTH)

    for bad in ("1.6", True, None, [1.6]):
        r = put(_update(m=bad))
        assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_request", bad
    for tall in (["2", 2], [2.0, 2], [True, 2]):
        r = put({**_update(), "layout": {"tall": tall, "short": [1, 1]}})
        assert r.status_code == 422, tall
    assert put(_update(m=2)).json()["params"]["m"] == 2.0  # an integer is a number
    long_text = "x" * 301
    r = put(_update(descriptions=[long_text]), "LONG")
    assert r.status_code == 422 and "at most 300" in r.json()["error"]["message"]
    r = put(_update(descriptions=["y" * 1_000_000]), "HUGE")
    assert r.status_code == 413 and r.json()["error"]["code"] == "body_too_large"
    r = put(_update(), "X" * 33)
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_case"
    r = client.get("/v1/cases/" + "Z" * 5000)
    assert r.status_code == 404 and len(r.json()["error"]["message"]) < 200
    ids = {c["id"] for c in client.get("/v1/cases").json()["cases"]}
    assert not ids & {"LONG", "HUGE"}


def test_cases_past_max_cases_are_refused(client: TestClient) -> None:
    free = {**_update(), "layout": {"tall": [0, 0], "short": [0, 0]}}
    assert client.put("/v1/cases/A", json=free, headers=AUTH).status_code == 200  # 7 cases
    free2 = {**free, "layout": {"tall": [0, 0], "short": [0, 0], "moving": "none"}}
    r = client.put("/v1/cases/B", json={**free2, "descriptions": ["a bare floor"]}, headers=AUTH)
    assert r.status_code == 200  # 8 = max_cases
    r = client.put("/v1/cases/C", json={**free2, "descriptions": ["an empty floor"]}, headers=AUTH)
    assert r.status_code == 422 and "the most allowed" in r.json()["error"]["message"]
    assert client.put("/v1/cases/B", json=free2 | {"descriptions": ["b"]}, headers=AUTH).is_success


def test_serve_configures_uvicorn_s_own_limits() -> None:
    s = Settings(max_connections=77, keep_alive_s=3, max_header_bytes=8192)
    config = uvicorn_config(s, create_app(s))
    assert (config.limit_concurrency, config.timeout_keep_alive) == (77, 3)
    assert config.h11_max_incomplete_event_size == 8192
