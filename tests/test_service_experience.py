"""The service's answers with the experience database (docs/DESIGN.md, "Experiences").

What these tests prove: a confident answer carries the set of the experience it was retrieved
from, its distance and the scene's features, with or without the route; a malformed ``route``
or ``frame_gap_s`` is a clear 422 and the service keeps serving.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from services.vlm_rag.app import create_app
from services.vlm_rag.settings import Settings

FRAMES = Path(__file__).resolve().parents[1] / "docs" / "frames"


def _frame(name: str) -> tuple[bytes, str]:
    path = next(FRAMES.glob(f"{name}.*"))
    return path.read_bytes(), "image/png" if path.suffix == ".png" else "image/jpeg"


def _err(r: httpx.Response, status: int, code: str) -> None:
    assert r.status_code == status, r.text
    assert r.json()["error"]["code"] == code, r.json()


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    tmp = tmp_path_factory.mktemp("svc_exp")
    with TestClient(create_app(Settings(cases_path=tmp / "cases.json", max_frames=4))) as c:
        deadline = time.monotonic() + 120.0
        while c.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, "not ready in 120 s"
            time.sleep(0.2)
        yield c


def test_a_confident_answer_carries_the_experience_its_set_came_from(client: TestClient) -> None:
    from services.vlm_rag.experience import ExperienceDatabase, default_experience_path

    shipped = {e.id: e for e in ExperienceDatabase.load(default_experience_path()).experiences}
    data, kind = _frame("case1_good")
    files = [("image", ("a.png", data, kind)), ("image", ("b.png", data, kind))]
    r = client.post("/v1/perceive?route=-3,0,3,0&frame_gap_s=0.5", files=files)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["confident"] and body["case_id"] == "I"
    (eid,) = body["experience"]
    assert body["params"] == shipped[eid].params.model_dump() and not body["blended"]
    assert body["experience_distance"] >= 0.0
    f = body["features"]
    assert (f["tall"], f["short"], f["moving"]) == (1, 1, 0) and f["short_offset_m"] is not None
    # without a route the answer still comes from an experience (the offset left out)
    plain = client.post("/v1/perceive", files=files).json()
    assert plain["experience"] is not None and plain["case_id"] == "I"


def test_malformed_scene_context_gets_a_clear_error(client: TestClient) -> None:
    data, kind = _frame("case1_good")
    files = [("image", ("a.png", data, kind))]
    for query, code in (
        ("route=1,2,3", "bad_route"),
        ("route=a,b,c,d", "bad_route"),
        ("route=0,0,nan,1", "bad_route"),
        ("frame_gap_s=0", "bad_frame_gap"),
        ("frame_gap_s=soon", "bad_frame_gap"),
    ):
        _err(client.post(f"/v1/perceive?{query}", files=files), 422, code)
    assert client.post("/v1/perceive", files=files).status_code == 200
