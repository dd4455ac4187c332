"""The perception service's pure parts: the scene template, the case database, the confidence
rules, motion marking, image decoding, the backend registry and the service's import graph (no
model, no HTTP)."""

from __future__ import annotations

import ast
import io
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageFile

from services.vlm_rag.cases import (
    LAYOUTS,
    Bounds,
    CaseDatabase,
    CaseError,
    CaseUpdate,
    Layout,
    Params,
    default_cases_path,
    default_database,
    parse_description,
    template_descriptions,
)
from services.vlm_rag.images import ImageError, decode_image, probe_image
from services.vlm_rag.motion import mark_motion, match
from services.vlm_rag.retrieval import RetrievalRules, decide
from services.vlm_rag.scene import Scene, SceneObstacle, count_word, describe, describe_counts
from shared.camera_model import CameraCalibration
from shared.params import TABLE_I

# ------------------------------------------------------------------------------ the scene


def test_template_spells_counts_and_unknown_motion_as_none() -> None:
    text = describe(Scene(tall=1, short=2, moving=None))
    assert text == (
        "warehouse floor seen from above. tall obstacles: one. short obstacles: two. "
        "moving obstacles: none."
    )
    assert describe(Scene(tall=1, short=2, moving=0)) == text
    assert "moving obstacles: one." in describe(Scene(tall=1, short=2, moving=1))
    assert count_word(0) == "none" and count_word(10) == "ten" and count_word(12) == "12"


def test_scene_counts_must_agree_with_its_obstacles() -> None:
    ob = SceneObstacle(kind="tall", px=(10.0, 20.0), floor_m=(0.0, 0.0))
    with pytest.raises(ValueError, match="disagree"):
        Scene(tall=2, short=0, obstacles=[ob])
    with pytest.raises(ValueError, match="exceeds"):
        Scene(tall=1, short=0, moving=2)
    scene = Scene.from_obstacles([ob, ob.model_copy(update={"kind": "short"})], frames=1)
    assert (scene.tall, scene.short, scene.moving) == (1, 1, None)


# ------------------------------------------------------------------------- the database


def test_shipped_database_is_table_one_in_the_template() -> None:
    db = CaseDatabase.load(default_cases_path())
    assert db.ids == ["I", "II", "III", "IV", "V", "VI"]
    assert db == default_database()  # the data file is what the code documents
    for cid, (_, layout, source) in LAYOUTS.items():
        case = db.get(cid)
        assert case.layout == layout and case.layout_source == source
        assert case.params.model_dump() == TABLE_I[cid].to_dict()
        for text in case.descriptions:
            counts = parse_description(text)
            assert counts is not None and layout.admits(*counts), text
    # I-III are the paper's layouts, IV-VI this project's reading
    assert [c.layout_source for c in db.cases] == ["paper"] * 3 + ["project"] * 3
    table = {c.id: (c.params.m, c.params.k, c.params.d, c.params.f_coeff) for c in db.cases}
    assert table["I"] == (1.0, 5.0, 2.5, 0.68) and table["VI"] == (1.2, 3.8, 4.0, 0.65)


def test_descriptions_cover_every_count_combination_of_each_family() -> None:
    db = default_database()
    owner = {parse_description(t): cid for cid, t in db.entries()}
    assert owner[(1, 1, 0)] == "I" and owner[(2, 1, 0)] == "II" and owner[(1, 2, 0)] == "III"
    assert owner[(1, 2, 1)] == "IV" and owner[(1, 2, 2)] == "IV"
    for t in range(3, 9):
        assert owner[(t, 0, 0)] == owner[(t, 1, 0)] == "V"
        assert owner[(0, t, 0)] == owner[(1, t, 0)] == "VI"


def test_duplicate_descriptions_are_refused_within_and_across_cases() -> None:
    db = default_database()
    text = db.get("II").descriptions[0]
    update = CaseUpdate(
        title="copy of II",
        params=Params(m=1.0, k=2.0, d=3.0, f_coeff=0.3),
        layout=Layout(tall=(2, 2), short=(1, 1)),
        descriptions=[text],
    )
    with pytest.raises(CaseError, match="both case II and case X"):
        db.upsert("X", update)
    with pytest.raises(CaseError, match="listed twice"):
        db.upsert("II", update.model_copy(update={"descriptions": [text, text]}))


def test_a_description_contradicting_its_layout_is_refused() -> None:
    db = default_database()
    update = CaseUpdate(
        title="bad",
        params=Params(m=1.0, k=2.0, d=3.0, f_coeff=0.3),
        layout=Layout(tall=(1, 1), short=(1, 1)),
        descriptions=[describe_counts(4, 0, 0)],
    )
    with pytest.raises(CaseError, match="contradicts its layout"):
        db.upsert("I", update)


@pytest.mark.parametrize(
    ("field", "value"), [("m", 0.0), ("k", -1.0), ("d", 1e6), ("f_coeff", 3.0)]
)
def test_parameters_out_of_range_are_refused(field: str, value: float) -> None:
    good = {"m": 1.0, "k": 2.0, "d": 3.0, "f_coeff": 0.3}
    with pytest.raises(ValueError, match=field):
        Params(**{**good, field: value})


def test_a_change_keeps_the_previous_revision_and_delete_keeps_the_case() -> None:
    db = default_database()
    update = CaseUpdate(
        title="II, retuned",
        params=Params(m=1.6, k=3.1, d=3.4, f_coeff=0.4),
        layout=Layout(tall=(2, 2), short=(1, 1)),
    )
    new = db.upsert("II", update)
    assert new.get("II").revision == 2 and new.get("II").params.m == 1.6
    assert new.history[-1] == db.get("II")
    assert new.get("II").descriptions == template_descriptions(update.layout)
    gone = new.delete("I", frozenset({"III"}))
    assert "I" not in gone.ids and gone.history[-1] == db.get("I")
    with pytest.raises(CaseError, match="fallback"):
        gone.delete("III", frozenset({"III"}))
    with pytest.raises(KeyError):
        gone.delete("nope")


@pytest.mark.parametrize("value", ["1.1", True, None, "inf"])
def test_parameters_are_numbers_not_strings_or_bools(value: object) -> None:
    good = {"m": 1.0, "k": 2, "d": 3.0, "f_coeff": 0.3}  # an int is a number
    assert Params.model_validate(good).k == 2.0
    with pytest.raises(ValueError, match="m"):
        Params.model_validate({**good, "m": value})
    with pytest.raises(ValueError, match="tall"):
        Layout.model_validate({"tall": [value, 1], "short": [1, 1]})


def test_the_history_is_bounded_per_case_and_in_all() -> None:
    db = default_database()
    for i in range(6):
        update = CaseUpdate(
            title=f"II, take {i}",
            params=Params(m=1.0 + 0.01 * i, k=2.0, d=3.0, f_coeff=0.3),
            layout=Layout(tall=(2, 2), short=(1, 1)),
        )
        db = db.upsert("II", update, Bounds(history_per_case=2))
    assert [h.revision for h in db.history] == [5, 6] and db.get("II").revision == 7
    gone = db.delete("I", bounds=Bounds(history_per_case=2, history_total=2))
    assert [(h.id, h.revision) for h in gone.history] == [("II", 6), ("I", 1)]
    assert db.upsert("II", update, Bounds(history_per_case=0)).history == []
    with pytest.raises(CaseError, match="the most allowed"):
        db.upsert("NEW", update.model_copy(update={"descriptions": ["x"]}), Bounds(max_cases=6))
    long_text = update.model_copy(update={"descriptions": ["y" * 301]})
    with pytest.raises(CaseError, match="at most 300"):
        db.upsert("II", long_text)


def test_save_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "cases.json"
    db = default_database()
    db.save(path)
    before = path.read_bytes()

    def broken(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    changed = db.upsert(
        "II",
        CaseUpdate(
            title="t",
            params=Params(m=1.0, k=2.0, d=3.0, f_coeff=0.3),
            layout=Layout(tall=(2, 2), short=(1, 1)),
        ),
    )
    with pytest.raises(OSError, match="disk full"):
        changed.save(path)
    assert path.read_bytes() == before  # the old file is whole
    assert [p.name for p in tmp_path.iterdir()] == ["cases.json"]  # no temporary left behind


def test_a_broken_database_file_names_the_problem(tmp_path: Path) -> None:
    raw = json.loads(default_cases_path().read_text())
    raw["cases"][1]["params"]["k"] = -3
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(CaseError, match=r"cases\.1\.params\.k"):
        CaseDatabase.load(bad)
    with pytest.raises(CaseError, match="no such case database"):
        CaseDatabase.load(tmp_path / "missing.json")


# ---------------------------------------------------------------------------- retrieval

RULES = RetrievalRules(max_distance=0.02, min_margin=0.01, fallback_case="III")


def test_an_exact_match_is_confident() -> None:
    d = decide([("II", 0.0), ("III", 0.03)], Scene(tall=2, short=1), default_database(), RULES)
    assert (d.case_id, d.confident, d.fallback, d.reason) == ("II", True, False, "")


def test_far_tied_or_contradicted_answers_fall_back() -> None:
    db = default_database()
    far = decide([("II", 0.08), ("III", 0.2)], Scene(tall=2, short=1), db, RULES)
    assert far.fallback and far.case_id == "III" and "away" in far.reason
    tie = decide([("II", 0.0), ("III", 0.005)], Scene(tall=2, short=1), db, RULES)
    assert not tie.confident and "too close" in tie.reason
    wrong = decide([("II", 0.0), ("III", 0.05)], Scene(tall=1, short=1), db, RULES)
    assert not wrong.confident and "contradicts" in wrong.reason
    assert wrong.nearest_case_id == "II" and wrong.case_id == "III"


def test_unknown_motion_counts_as_static_for_the_layout() -> None:
    layout = default_database().get("IV").layout
    assert not layout.admits_scene(Scene(tall=1, short=2, moving=None))
    assert layout.admits_scene(Scene(tall=1, short=2, moving=1))
    assert default_database().get("III").layout.admits_scene(Scene(tall=1, short=2))
    assert default_database().get("V").layout.admits(12, 1, 0)  # "3 or more" is open-ended


# ------------------------------------------------------------------------------- motion


def _ob(kind: str, x: float, y: float) -> SceneObstacle:
    return SceneObstacle(kind=kind, px=(0.0, 0.0), floor_m=(x, y))  # type: ignore[arg-type]


def test_motion_pairs_same_kind_nearest_and_flags_shifts() -> None:
    first = [_ob("tall", 0.0, 0.0), _ob("short", 1.0, 1.0), _ob("short", 2.0, 0.0)]
    last = [_ob("tall", 0.01, 0.0), _ob("short", 1.0, 1.2), _ob("short", 2.0, 0.0)]
    out = mark_motion([first, last])
    assert [o.moving for o in out] == [False, True, False]
    assert all(o.moving is None for o in mark_motion([last]))
    # an obstacle with no partner in the first frame came into view or moved: moving
    assert mark_motion([first[:1], last[:2]])[1].moving is True
    assert match(np.zeros((0, 2)), np.zeros((3, 2))) == []


# ------------------------------------------------------------------------------- images


def _png(w: int = 640, h: int = 480) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), 100, np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def _bomb_png(w: int, h: int) -> bytes:
    """A PNG whose header claims w x h pixels, with almost no data behind it."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + chunk(b"IEND", b"")
    )


def test_the_declared_size_is_read_without_decoding(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_decoding(self: object) -> None:
        raise AssertionError("decoded")

    jpeg = io.BytesIO()
    Image.new("L", (4096, 2048)).save(jpeg, "JPEG")
    monkeypatch.setattr(ImageFile.ImageFile, "load", no_decoding)
    assert probe_image(_bomb_png(4096, 4096), "image/png", 4096 * 4096) == (4096, 4096)
    assert probe_image(jpeg.getvalue(), None, 4096 * 4096) == (4096, 2048)  # SOF, by magic
    with pytest.raises(ImageError) as err:
        probe_image(_bomb_png(100_000, 100_000), "image/png", 4096 * 4096)
    assert err.value.code == "too_many_pixels"


def test_images_decode_to_rgb() -> None:
    img = decode_image(_png(), "image/png", 10**7)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    buf = io.BytesIO()
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(buf, "JPEG")
    assert decode_image(buf.getvalue(), None, 10**7).shape == (48, 64, 3)  # told by magic


@pytest.mark.parametrize(
    ("data", "kind", "status", "code"),
    [
        (b"", "image/png", 400, "empty_image"),
        (b"definitely not an image", "image/png", 400, "not_an_image"),
        (b"GIF89a....", None, 400, "not_an_image"),
        (_png()[:300], "image/png", 400, "bad_image"),
        (_png(), "image/jpeg", 400, "not_an_image"),
        (_png(), "image/gif", 415, "unsupported_media_type"),
        (_bomb_png(100_000, 100_000), "image/png", 413, "too_many_pixels"),
    ],
)
def test_bad_images_get_a_clear_error(data: bytes, kind: str, status: int, code: str) -> None:
    with pytest.raises(ImageError) as err:
        decode_image(data, kind, 4096 * 4096)
    assert (err.value.status, err.value.code) == (status, code)
    if code != "bad_image":  # the header alone tells every other fault
        with pytest.raises(ImageError) as err:
            probe_image(data, kind, 4096 * 4096)
        assert (err.value.status, err.value.code) == (status, code)


# --------------------------------------------------------------------- backends, imports


def test_the_registry_names_the_backends_and_refuses_others() -> None:
    from services.vlm_rag.backends.registry import backend_names, make_backend

    assert backend_names() == ["detector", "openai", "vlm"]
    with pytest.raises(ValueError, match="choose one of detector, openai, vlm"):
        make_backend("nope", CameraCalibration())


def test_importing_the_service_imports_no_model_library() -> None:
    code = (
        "import sys, services.vlm_rag.app, services.vlm_rag.backends.registry as r; "
        "r.backend_names(); "
        "print(sorted(m for m in ('torch', 'transformers', 'faiss', 'sentence_transformers') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _service_imports() -> dict[str, set[str]]:
    """Each module of services/vlm_rag -> the names it imports, at any depth (functions too)."""
    root = Path(__file__).resolve().parents[1]
    out: dict[str, set[str]] = {}
    for f in (root / "services" / "vlm_rag").rglob("*.py"):
        parts = list(f.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        names: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{f}: relative import"
                names.add(node.module or "")
                names.update(f"{node.module}.{a.name}" for a in node.names)
        out[".".join(parts)] = names
    return out


def test_the_service_modules_import_no_cycle_and_nothing_of_the_simulation() -> None:
    imports = _service_imports()
    for module, names in imports.items():
        outside = {n.split(".")[0] for n in names} & {"sim", "evaluation", "agents", "swarmvlm"}
        assert not outside, f"{module} imports {sorted(outside)}"
    graph = {m: {n for n in names if n in imports and n != m} for m, names in imports.items()}
    done: set[str] = set()

    def visit(m: str, path: list[str]) -> None:
        if m in path:
            raise AssertionError("import cycle: " + " -> ".join([*path[path.index(m) :], m]))
        if m in done:
            return
        for n in sorted(graph[m]):
            visit(n, [*path, m])
        done.add(m)

    for m in sorted(graph):
        visit(m, [])
