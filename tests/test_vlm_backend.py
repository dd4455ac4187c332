"""The pointing parser and the ``vlm`` backend, end to end on a CPU with a tiny random model.

The model is built once per module by :func:`services.vlm_rag.backends.tiny_vlm.build_tiny_vlm`
(a tiny LLaVA: two-layer CLIP tower, two-layer Llama, word-level tokenizer made offline) and
saved with ``save_pretrained`` under ``tmp_path_factory``. It is LLaVA rather than Molmo2
because transformers implements ``Molmo2ImageProcessor`` only on the torchvision backend and
torchvision is not installed in this environment, so no Molmo2 processor can be built or loaded
here; Molmo2's reply format is covered by the parser tests with strings in its format.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.vlm_rag.backends import vlm
from services.vlm_rag.backends.base import BackendError, PerceptionBackend
from services.vlm_rag.pointing import (
    PixelPoint,
    dedupe,
    parse_points,
    pointing_prompt,
    to_molmo2,
)
from services.vlm_rag.scene import Scene
from shared.camera_model import CameraCalibration

W, H = 640, 480
CAL = CameraCalibration()


# -- the parser ------------------------------------------------------------------------------


def _uv(points: list[PixelPoint]) -> list[tuple[float, float]]:
    return [(round(p.u, 3), round(p.v, 3)) for p in points]


def test_molmo2_points_are_thousandths_after_the_image_index() -> None:
    text = '<points coords="1 1 500 250 2 125 750" alt="boxes">boxes</points>'
    points = parse_points(text, W, H)
    assert _uv(points) == [(320.0, 120.0), (80.0, 360.0)]
    assert {p.label for p in points} == {"boxes"}


def test_molmo2_groups_of_several_images_and_the_image_filter() -> None:
    text = '<points coords="1 1 555 169;2 3 649 154 4 709 162" alt="x">x</points>'
    assert len(parse_points(text, W, H)) == 3
    only_2 = parse_points(text, W, H, image=2)
    assert _uv(only_2) == [(415.36, 73.92), (453.76, 77.76)]
    # self-closing tags, tracks and comma separated groups are read too
    assert len(parse_points('<points coords="1 1 100 200, 1 2 300 400"/>', W, H)) == 2
    assert len(parse_points('<tracks coords="0.0 1 635 522;0.5 1 606 490">t</tracks>', W, H)) == 2


def test_molmo1_point_and_points_are_percent() -> None:
    one = parse_points('<point x="61.5" y="40.6" alt="box">box</point>', W, H)
    assert _uv(one) == [(393.6, 194.88)]
    assert one[0].label == "box"
    many = parse_points(
        '<points x1="10.0" y1="20.0" x2="30.5" y2="40.5" alt="boxes">boxes</points>', W, H
    )
    assert _uv(many) == [(64.0, 96.0), (195.2, 194.4)]
    # no alt: the tag's text is the label
    assert parse_points('<point x="50" y="50">a crate</point>', W, H)[0].label == "a crate"


def test_json_fallback_normalised_or_pixels() -> None:
    fenced = 'Here:\n```json\n[{"x": 0.31, "y": 0.52}, {"x": 0.5, "y": 0.5}]\n```'
    assert _uv(parse_points(fenced, W, H)) == [(198.4, 249.6), (320.0, 240.0)]
    assert _uv(parse_points("[[100, 200], [300.5, 400]]", W, H)) == [(100.0, 200.0), (300.5, 400.0)]
    wrapped = '{"points": [{"point": [10, 20], "label": "rack"}, {"u": 5, "v": 6}]}'
    assert [(p.u, p.v, p.label) for p in parse_points(wrapped, W, H)] == [
        (10.0, 20.0, "rack"),
        (5.0, 6.0, ""),
    ]
    assert parse_points("[]", W, H) == []


def test_tags_win_over_json() -> None:
    text = '[[1, 2]] <points coords="1 1 500 500">a</points>'
    assert _uv(parse_points(text, W, H)) == [(320.0, 240.0)]


@pytest.mark.parametrize(
    "text",
    [
        "",
        None,
        "There are none.",
        '<points coords="1 2',
        '<points coords="banana 1 2 3">x</points>',
        '<point x="abc" y="1">x</point>',
        "[[1, 2], [3]]",
        '{"answer": [5, 6]}',
        "[{'x': 1, 'y': 2}]",
        "{" * 500,
        '<points coords="1 1 999999 5">x</points><point x="-3" y="5">y</point>',
    ],
)
def test_malformed_text_gives_no_points(text: Any) -> None:
    assert parse_points(text, W, H) == []


def test_points_outside_the_image_are_dropped() -> None:
    text = '<points coords="1 1 500 500 2 1001 500 3 500 1200">a</points>'
    assert _uv(parse_points(text, W, H)) == [(320.0, 240.0)]
    assert parse_points('<point x="150" y="20">a</point>', W, H) == []
    assert _uv(parse_points("[[100, 200], [700, 5], [-1, 3]]", W, H)) == [(100.0, 200.0)]


def test_to_molmo2_round_trips_and_dedupe() -> None:
    pts = [(100.0, 50.0), (600.0, 400.0)]
    back = parse_points(to_molmo2(pts, W, H, "boxes"), W, H)
    assert all(math.dist(a, b) < 0.5 for a, b in zip(pts, _uv(back), strict=True))
    assert parse_points(to_molmo2([], W, H, "boxes"), W, H) == []
    near = [PixelPoint(10, 10), PixelPoint(12, 11), PixelPoint(40, 10)]
    assert dedupe(near, 8.0) == [near[0], near[2]]


def test_prompts_name_the_kind_and_exclude_the_agents() -> None:
    tall, short = pointing_prompt("tall"), pointing_prompt("short")
    assert tall.startswith("This is a top-down") and "Point to all" in tall
    assert "racks" in tall and "1 m" in tall and "boxes" in short and "0.5 m" in short
    assert all("drone" in p and "ground robot" in p for p in (tall, short))
    assert "JSON" in pointing_prompt("short", "json", 640, 480)


# -- points -> scene (no model) ---------------------------------------------------------------


def _molmo2_at(floor_xy: list[tuple[float, float]], z: float) -> str:
    uv = CAL.world_to_pixel([(x, y, z) for x, y in floor_xy])
    return to_molmo2([(float(u), float(v)) for u, v in uv], W, H, "obstacles")


def test_known_replies_map_to_counts_and_floor_positions() -> None:
    backend = vlm.build(CAL, {"model": "unused"})
    tall_xy = [(2.0, 1.0), (-3.0, -2.0)]
    short_xy = [(0.5, -1.5)]
    scene = backend.parse(_molmo2_at(tall_xy, 1.0), _molmo2_at(short_xy, 0.125), W, H)
    assert (scene.tall, scene.short, scene.moving) == (2, 1, None)
    got = {o.kind: [] for o in scene.obstacles}
    for o in scene.obstacles:
        got[o.kind].append(o.floor_m)
    for want, have in ((tall_xy, got["tall"]), (short_xy, got["short"])):
        for (x, y), (gx, gy) in zip(want, have, strict=True):
            assert math.hypot(x - gx, y - gy) < 0.02
    # the image point of each obstacle is kept as the model gave it
    assert scene.obstacles[0].px == pytest.approx(
        tuple(CAL.world_to_pixel((2.0, 1.0, 1.0))[0]), abs=1
    )


def test_a_short_point_on_a_tall_obstacle_is_dropped_and_junk_gives_an_empty_scene() -> None:
    backend = vlm.build(CAL, {"model": "unused"})
    same = '<points coords="1 1 500 500">x</points>'
    scene = backend.parse(same, same, W, H)
    assert (scene.tall, scene.short) == (1, 0)
    junk = backend.parse("Do JSON x objects ] on", "<points coords=", W, H)
    assert junk == Scene(tall=0, short=0, moving=None, obstacles=[])


def test_several_frames_mark_the_moved_box() -> None:
    replies = {
        (0, "tall"): _molmo2_at([(2.0, 1.0)], 1.0),
        (0, "short"): _molmo2_at([(0.5, -1.5), (-1.0, 2.0)], 0.125),
        (1, "tall"): _molmo2_at([(2.0, 1.0)], 1.0),
        (1, "short"): _molmo2_at([(0.8, -1.5), (-1.0, 2.0)], 0.125),
    }
    frames = [np.full((H, W, 3), i, dtype=np.uint8) for i in range(2)]

    def ask(frame: np.ndarray, kind: str) -> str:
        return replies[(int(frame[0, 0, 0]), kind)]

    scene = vlm.scene_of_frames(frames, ask, vlm.PointsToObstacles(CAL))
    assert (scene.tall, scene.short, scene.moving) == (1, 2, 1)
    moved = [o for o in scene.obstacles if o.moving]
    assert moved[0].kind == "short" and moved[0].floor_m[0] == pytest.approx(0.8, abs=0.02)


def test_points_in_a_resized_image_are_scaled_to_the_calibration() -> None:
    to_obs = vlm.PointsToObstacles(CAL)
    (obs,) = to_obs.obstacles([PixelPoint(160, 120)], [], image_size=(320, 240))
    assert obs.px == (320.0, 240.0) and obs.floor_m == pytest.approx((0.0, 0.0), abs=1e-9)


def test_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown vlm backend options"):
        vlm.build(CAL, {"modle": "x"})
    with pytest.raises(ValueError, match="quantization"):
        vlm.build(CAL, {"quantization": "8bit"})
    with pytest.raises(ValueError, match="device"):
        vlm.build(CAL, {"device": "tpu"})


# -- the whole path on a tiny random model ----------------------------------------------------


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from services.vlm_rag.backends.tiny_vlm import build_tiny_vlm

    return build_tiny_vlm(tmp_path_factory.mktemp("tiny-vlm") / "model")


@pytest.fixture(scope="module")
def loaded(tiny_model: Path) -> Any:
    import transformers

    calls: list[tuple[str, dict[str, Any]]] = []
    originals = {}
    for name in ("AutoModelForImageTextToText", "AutoProcessor"):
        cls = getattr(transformers, name)
        originals[name] = cls.from_pretrained

        def spy(path: Any, *args: Any, _orig: Any = cls.from_pretrained, **kwargs: Any) -> Any:
            calls.append((str(path), kwargs))
            return _orig(path, *args, **kwargs)

        cls.from_pretrained = spy
    try:
        backend = vlm.build(
            CAL,
            {
                "model": str(tiny_model),
                "device": "cpu",
                "quantization": "none",
                "max_new_tokens": 8,
            },
        )
        start = time.perf_counter()
        backend.load()
        load_s = time.perf_counter() - start
    finally:
        for name, orig in originals.items():
            getattr(transformers, name).from_pretrained = orig
    yield backend, calls, load_s
    backend.close()


def test_the_backend_loads_the_directory_with_local_files_only(
    loaded: Any, tiny_model: Path
) -> None:
    backend, calls, load_s = loaded
    assert isinstance(backend, PerceptionBackend) and backend.name == "vlm"
    assert len(calls) == 2
    for path, kwargs in calls:
        assert path == str(tiny_model)
        assert kwargs["local_files_only"] is True and kwargs["trust_remote_code"] is False
    assert type(backend.model).__name__ == "LlavaForConditionalGeneration"
    assert (backend.device, backend.quantization) == ("cpu", "none")
    assert load_s < 30


def test_describe_runs_generate_on_a_real_frame(loaded: Any) -> None:
    backend, _, _ = loaded
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    reply = backend.generate(frame, "tall")
    assert isinstance(reply, str) and reply  # random weights: junk words, but words
    scene = backend.describe([frame])
    assert isinstance(scene, Scene) and scene.moving is None
    assert scene.tall + scene.short == len(scene.obstacles)
    two = backend.describe([frame, frame])
    assert isinstance(two, Scene) and two.moving is not None


def test_describe_refuses_bad_frames(loaded: Any) -> None:
    backend, _, _ = loaded
    with pytest.raises(ValueError):
        backend.describe([np.zeros((H, W), dtype=np.uint8)])


def test_4bit_on_cpu_is_a_clear_error_and_auto_falls_back(tiny_model: Path) -> None:
    four = vlm.build(CAL, {"model": str(tiny_model), "device": "cpu", "quantization": "4bit"})
    with pytest.raises(BackendError, match="4bit.*CUDA"):
        four.load()
    auto = vlm.build(
        CAL, {"model": str(tiny_model), "device": "cpu", "quantization": "auto", "dtype": "float32"}
    )
    auto.load()
    assert auto.quantization == "none"
    auto.close()


def test_missing_model_is_an_error_without_download(tmp_path: Path) -> None:
    pytest.importorskip("transformers")
    with pytest.raises(BackendError, match="local files"):
        vlm.build(CAL, {"model": str(tmp_path / "nothing-here"), "device": "cpu"}).load()
    with pytest.raises(BackendError, match="local files"):
        vlm.build(CAL, {"model": "allenai/not-a-cached-model", "device": "cpu"}).load()
    with pytest.raises(BackendError, match="not loaded"):
        vlm.build(CAL, {"model": "x"}).describe([np.zeros((H, W, 3), dtype=np.uint8)])
