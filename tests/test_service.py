"""The perception service over HTTP, with the real detector, MiniLM and FAISS.

One app (TestClient, lifespan included) is shared by the in-process tests; one real
``swarmvlm serve`` under uvicorn on a loopback port is shared by the real-HTTP tests and the
schemathesis fuzzer."""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from services.vlm_rag.app import create_app
from services.vlm_rag.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
FRAMES = ROOT / "docs" / "frames"
TOKEN = "test-token"


def _frame(name: str) -> tuple[bytes, str]:
    path = next(FRAMES.glob(f"{name}.*"))
    return path.read_bytes(), "image/png" if path.suffix == ".png" else "image/jpeg"


def _png(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, "PNG")
    return buf.getvalue()


def _wait_ready(get: Any, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = get("/readyz")
        if r.status_code == 200:
            return dict(r.json())
        time.sleep(0.2)
    raise AssertionError(f"not ready in {timeout_s} s: {r.text}")


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    tmp = tmp_path_factory.mktemp("svc")
    settings = Settings(cases_path=tmp / "cases.json", admin_token=TOKEN, max_frames=4)
    with TestClient(create_app(settings)) as c:
        _wait_ready(c.get)
        c.cases_path = settings.cases_path  # type: ignore[attr-defined]
        yield c


AUTH = {"Authorization": f"Bearer {TOKEN}"}


# ------------------------------------------------------------------------- perceive


@pytest.mark.parametrize(
    "case",
    [
        "case1",
        "case2",
        pytest.param(
            "case3",
            marks=pytest.mark.xfail(
                strict=True,
                reason="the case3 replica's 12 cm box is smaller than any box the detector was "
                "trained on (16-44 cm): it is missed, and the answer falls back (MODEL_CARD.md)",
            ),
        ),
        "case5",
        "case6",
    ],
)
def test_sample_frames_give_their_case(client: TestClient, case: str) -> None:
    want = {"case1": "I", "case2": "II", "case3": "III", "case5": "V", "case6": "VI"}[case]
    for light in ("good", "poor"):
        data, kind = _frame(f"{case}_{light}")
        r = client.post("/v1/perceive", files=[("image", (f"{case}.png", data, kind))])
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["case_id"] == want and body["confident"], (light, body)
        assert body["scene"]["moving"] is None  # one frame: motion unknown
        assert body["description"].startswith("warehouse floor seen from above.")
        assert set(body["timings_ms"]) == {"decode", "model", "embed", "search", "total"}
        assert body["backend"] == "detector" and body["frames"] == 1


def test_raw_body_and_multipart_give_the_same_answer(client: TestClient) -> None:
    data, kind = _frame("case2_good")
    raw = client.post("/v1/perceive", content=data, headers={"Content-Type": kind}).json()
    part = client.post("/v1/perceive", files=[("image", ("f.png", data, kind))]).json()
    assert raw["case_id"] == part["case_id"] == "II"
    assert raw["scene"] == part["scene"] and raw["distance"] == part["distance"]


def test_a_single_frame_cannot_show_motion(client: TestClient) -> None:
    data, kind = _frame("case4_good")
    body = client.post("/v1/perceive", content=data, headers={"Content-Type": kind}).json()
    assert body["scene"]["moving"] is None and body["case_id"] != "IV"


def test_two_frames_of_a_static_scene_move_nothing(client: TestClient) -> None:
    data, kind = _frame("case1_good")
    files = [("image", ("a.png", data, kind)), ("image", ("b.png", data, kind))]
    body = client.post("/v1/perceive", files=files).json()
    assert body["frames"] == 2 and body["scene"]["moving"] == 0 and body["case_id"] == "I"


def test_an_empty_floor_is_not_confident_and_falls_back(client: TestClient) -> None:
    data, kind = _frame("case1_good")
    floor = np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).copy()
    floor[:, :] = floor[240, 600]  # one floor colour everywhere: nothing to see
    body = client.post(
        "/v1/perceive", content=_png(floor), headers={"Content-Type": "image/png"}
    ).json()
    assert not body["confident"] and body["fallback"] and body["case_id"] == "III"
    assert body["reason"]


def test_stored_descriptions_of_different_cases_are_far_enough_apart(client: TestClient) -> None:
    """The confidence rules rest on this: a scene whose description is stored lies at 0 from it
    and at least the smallest gap between two cases' descriptions from any other case."""
    perceiver = client.app.state.service.perceiver  # type: ignore[attr-defined]
    entries = perceiver.db.entries()
    vectors = perceiver.embedder.encode([text for _, text in entries])
    gaps = np.linalg.norm(vectors[:, None] - vectors[None], axis=2)
    other_case = np.array([[a[0] != b[0] for b in entries] for a in entries])
    smallest = float(gaps[other_case].min())
    assert smallest >= 0.028, smallest  # 0.029, case II's description against case III's
    rules = perceiver.rules
    assert smallest > rules.max_distance and smallest > rules.min_margin


# ------------------------------------------------------------------------ bad input


def _err(r: httpx.Response, status: int, code: str) -> None:
    assert r.status_code == status, r.text
    assert r.json()["error"]["code"] == code, r.json()


def test_bad_perceive_requests_get_clear_errors(client: TestClient) -> None:
    data, kind = _frame("case1_good")
    post = client.post
    _err(
        post("/v1/perceive", content=b"", headers={"Content-Type": "image/png"}), 400, "empty_body"
    )
    _err(
        post("/v1/perceive", content=b"nope" * 10, headers={"Content-Type": "image/png"}),
        400,
        "not_an_image",
    )
    _err(
        post("/v1/perceive", content=data[: len(data) // 2], headers={"Content-Type": kind}),
        400,
        "bad_image",
    )
    _err(
        post("/v1/perceive", content=data, headers={"Content-Type": "image/gif"}),
        415,
        "unsupported_media_type",
    )
    _err(post("/v1/perceive", content=data), 415, "unsupported_media_type")
    _err(post("/v1/perceive", files=[("other", ("f.png", data, kind))]), 400, "no_image")
    text_field = b'--b\r\nContent-Disposition: form-data; name="image"\r\n\r\ntext\r\n--b--\r\n'
    _err(
        post(
            "/v1/perceive",
            content=text_field,
            headers={"Content-Type": "multipart/form-data; boundary=b"},
        ),
        400,
        "bad_multipart",
    )
    too_many = [("image", (f"{i}.png", data, kind)) for i in range(5)]
    _err(post("/v1/perceive", files=too_many), 422, "too_many_frames")
    small = _png(np.zeros((48, 64, 3), np.uint8))
    _err(
        post("/v1/perceive", content=small, headers={"Content-Type": "image/png"}),
        422,
        "wrong_image_size",
    )
    broken = post(
        "/v1/perceive",
        content=b"--x\r\nbroken",
        headers={"Content-Type": "multipart/form-data; boundary=x"},
    )
    assert broken.status_code == 400, broken.text  # a truncated body holds no image field
    assert broken.json()["error"]["code"] in ("bad_multipart", "no_image")
    # and the service still answers
    assert post("/v1/perceive", content=data, headers={"Content-Type": kind}).status_code == 200


def test_a_body_over_the_limit_is_refused_while_reading(client: TestClient) -> None:
    limit = 10 * 1024 * 1024
    big = b"\x89PNG\r\n\x1a\n" + b"\0" * limit
    r = client.post("/v1/perceive", content=big, headers={"Content-Type": "image/png"})
    _err(r, 413, "body_too_large")  # declared Content-Length

    def chunks() -> Iterator[bytes]:  # chunked: no Content-Length to trust
        for _ in range(12):
            yield b"\0" * (1024 * 1024)

    r = client.post("/v1/perceive", content=chunks(), headers={"Content-Type": "image/png"})
    _err(r, 413, "body_too_large")


# -------------------------------------------------------------------------- cases


def _update(m: float = 1.6) -> dict[str, Any]:
    return {
        "title": "II, retuned",
        "params": {"m": m, "k": 3.1, "d": 3.4, "f_coeff": 0.4},
        "layout": {"tall": [2, 2], "short": [1, 1]},
        "layout_source": "paper",
    }


def test_case_changes_need_the_token(client: TestClient) -> None:
    _err(client.put("/v1/cases/II", json=_update()), 401, "unauthorized")
    bad = {"Authorization": "Bearer wrong"}
    _err(client.put("/v1/cases/II", json=_update(), headers=bad), 401, "unauthorized")
    _err(client.delete("/v1/cases/II", headers=bad), 401, "unauthorized")


@pytest.fixture(scope="module")
def paper_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """A service whose answers carry Table I's rows (``PARAMS_FROM=paper``)."""
    tmp = tmp_path_factory.mktemp("svc_paper")
    settings = Settings(
        cases_path=tmp / "cases.json", admin_token=TOKEN, max_frames=4, params_from="paper"
    )
    with TestClient(create_app(settings)) as c:
        _wait_ready(c.get)
        c.cases_path = settings.cases_path  # type: ignore[attr-defined]
        yield c


def test_a_case_change_is_validated_kept_written_and_served(paper_client: TestClient) -> None:
    client = paper_client
    before = client.get("/v1/cases/II").json()
    _err(
        client.put("/v1/cases/II", json={**_update(), "params": {"m": -1}}, headers=AUTH),
        422,
        "invalid_request",
    )
    r = client.put("/v1/cases/II", json=_update(1.55), headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["revision"] == before["revision"] + 1
    listing = client.get("/v1/cases").json()
    assert any(h["id"] == "II" and h["revision"] == before["revision"] for h in listing["history"])
    on_disk = Path(client.cases_path).read_text()  # type: ignore[attr-defined]
    assert '"m": 1.55' in on_disk
    data, kind = _frame("case2_good")
    body = client.post("/v1/perceive", content=data, headers={"Content-Type": kind}).json()
    assert body["case_id"] == "II" and body["params"]["m"] == 1.55 and body["experience"] is None
    # a duplicate description is refused, and names both cases
    case_ii = next(c for c in listing["cases"] if c["id"] == "II")
    dup = {**_update(), "descriptions": case_ii["descriptions"][:1]}
    r = client.put("/v1/cases/NEW", json=dup, headers=AUTH)
    _err(r, 422, "invalid_case")
    assert "both case II and case NEW" in r.json()["error"]["message"]


def test_delete_keeps_the_fallback_and_reports_unknown_cases(client: TestClient) -> None:
    _err(client.delete("/v1/cases/III", headers=AUTH), 409, "case_protected")
    _err(client.delete("/v1/cases/NOPE", headers=AUTH), 404, "unknown_case")
    _err(client.get("/v1/cases/NOPE"), 404, "unknown_case")


def test_rebuilding_the_index_drops_no_request_in_flight(client: TestClient) -> None:
    data, kind = _frame("case1_good")
    errors: list[str] = []
    stop = threading.Event()

    def hammer() -> None:
        while not stop.is_set():
            r = client.post("/v1/perceive", content=data, headers={"Content-Type": kind})
            if r.status_code != 200 or r.json()["case_id"] != "I":
                errors.append(r.text)

    workers = [threading.Thread(target=hammer) for _ in range(3)]
    for w in workers:
        w.start()
    try:
        for i in range(4):
            r = client.put("/v1/cases/II", json=_update(1.5 + 0.01 * i), headers=AUTH)
            assert r.status_code == 200, r.text
    finally:
        stop.set()
        for w in workers:
            w.join(30)
    assert not errors, errors[:3]


# ---------------------------------------------------------------------------- ops


def test_health_ready_and_metrics(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz").json()
    assert ready["ready"] and ready["backend"] == "detector" and ready["cases"] >= 6
    text = client.get("/metrics").text
    assert (
        'swarmvlm_http_requests_total{backend="detector",method="POST",route="/v1/perceive"' in text
    )
    assert "swarmvlm_http_request_seconds_bucket" in text
    assert 'swarmvlm_perceive_stage_seconds_count{backend="detector",stage="model"}' in text
    _err(client.get("/nowhere"), 404, "not_found")


def test_readiness_is_false_until_loaded(tmp_path: Path) -> None:
    gate = threading.Event()
    from services.vlm_rag.app import default_factory

    def slow(settings: Settings, db: Any) -> Any:
        gate.wait(60)
        return default_factory(settings, db)

    app = create_app(Settings(cases_path=tmp_path / "c.json"), slow)
    with TestClient(app) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json()["ready"] is False
        assert c.get("/healthz").status_code == 200
        data, kind = _frame("case1_good")
        _err(c.post("/v1/perceive", content=data, headers={"Content-Type": kind}), 503, "not_ready")
        gate.set()
        _wait_ready(c.get)


# ---------------------------------------------------------------- real HTTP, uvicorn


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from sim.nodes.launcher import free_port

    port = free_port()
    tmp = tmp_path_factory.mktemp("srv")
    env = {
        **os.environ,
        "SWARMVLM_PERCEPTION_CASES_PATH": str(tmp / "cases.json"),
        "SWARMVLM_PERCEPTION_ADMIN_TOKEN": TOKEN,
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmvlm.cli", "serve", "--port", str(port)],
        env=env,
        stdin=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert proc.poll() is None, "swarmvlm serve exited"
            try:
                if httpx.get(url + "/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
        # uvicorn shuts down gracefully, then re-raises the signal: killed by SIGTERM, or 0
        assert code in (0, -signal.SIGTERM), f"swarmvlm serve exited with {code} on SIGTERM"


def test_real_http_through_uvicorn(server: str) -> None:
    data, kind = _frame("case3_good")
    with httpx.Client(base_url=server, timeout=30) as c:
        r = c.post("/v1/perceive", files=[("image", ("case3.png", data, kind))])
        assert r.status_code == 200 and r.json()["case_id"] == "III"
        schema = c.get("/openapi.json").json()
        body = schema["paths"]["/v1/perceive"]["post"]["requestBody"]["content"]
        assert set(body) == {"multipart/form-data", "image/png", "image/jpeg"}
        assert "PerceiveResponse" in schema["components"]["schemas"]


def test_four_concurrent_clients_all_get_answers(server: str) -> None:
    data, kind = _frame("case2_good")
    results: list[int] = []

    def run() -> None:
        with httpx.Client(base_url=server, timeout=60) as c:
            for _ in range(5):
                r = c.post("/v1/perceive", content=data, headers={"Content-Type": kind})
                results.append(r.status_code if r.json()["case_id"] == "II" else -1)

    threads = [threading.Thread(target=run) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert results == [200] * 20


def test_real_http_refuses_a_tokenless_put_before_its_body_and_bounds_labels(
    server: str,
) -> None:
    """A PUT declaring 20 MB without the token is answered 401 after 32 kB: the server never
    waits for the rest. Made-up methods are counted as "other"."""
    port = httpx.URL(server).port
    assert port is not None
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(
            b"PUT /v1/cases/II HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
            b"Content-Length: 20000000\r\n\r\n" + b"{" * 32768
        )
        sock.settimeout(60)
        answer = b""
        while b"\r\n\r\n" not in answer:
            chunk = sock.recv(4096)
            assert chunk, answer
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 401"), answer[:200]
    with httpx.Client(base_url=server, timeout=30) as c:
        for i in range(50):
            assert c.request(f"BOGUS{i}", "/v1/cases").status_code == 405
        text = c.get("/metrics").text
    assert "BOGUS" not in text
    assert 'method="other",route="/v1/cases",status="405"' in text


def test_fuzzed_requests_never_get_a_server_error(server: str) -> None:
    """schemathesis generates requests from /openapi.json; none may produce a 5xx."""
    import schemathesis
    from hypothesis import HealthCheck, settings

    schema = schemathesis.openapi.from_url(server + "/openapi.json")
    failures: list[str] = []
    for result in schema.get_all_operations():
        op = result.ok()

        @settings(
            max_examples=25,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            case.headers = {**(case.headers or {}), **AUTH}
            response = case.call(timeout=30)
            if response.status_code >= 500:
                failures.append(
                    f"{case.method} {case.path}: {response.status_code} {response.text[:200]}"
                )

        from hypothesis import given

        given(op.as_strategy())(check)()
    assert not failures, failures[:5]
