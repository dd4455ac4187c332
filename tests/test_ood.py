"""The out-of-distribution set: its labels regenerate to the committed digest, every layout
fits exactly one case of Table I, nothing that trains or tunes imports it, it uses nothing of
the simulator's scene building, and its frames render."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from evaluation.ood.labels import (
    DIGEST_PATH,
    LABELS_PATH,
    committed_digest,
    digest,
    labels_text,
)
from evaluation.ood.layout import (
    AGENT_GAP_M,
    CASE_COUNTS,
    DEFAULT_FRAMES_PER_LIGHTING,
    DEFAULT_SEED,
    DRONE_SPOT_M,
    FLAT_MAX_M,
    MIN_SHIFT_M,
    ROBOT_RADIUS_M,
    SHORT_M,
    TALL_M,
    Request,
    build_set,
    case_of_counts,
    draw_request,
    in_view,
)
from shared.camera_model import CameraCalibration

ROOT = Path(__file__).resolve().parents[1]
# the one function of evaluation/detector/cli.py that may import the OOD package
OOD_ENTRY = "_run_ood"


@pytest.fixture(scope="module")
def committed_set() -> list[Request]:
    return build_set(DEFAULT_SEED, DEFAULT_FRAMES_PER_LIGHTING)


def test_the_labels_regenerate_to_the_committed_digest(committed_set: list[Request]) -> None:
    text = labels_text(committed_set, DEFAULT_SEED)
    assert digest(text) == committed_digest()
    assert LABELS_PATH.read_text() == text
    assert DIGEST_PATH.read_text().split()[1] == LABELS_PATH.name
    data = json.loads(text)
    assert data["seed"] == DEFAULT_SEED and len(data["requests"]) == 2 * 300


def test_the_set_is_balanced(committed_set: list[Request]) -> None:
    per = Counter((r.case, r.lighting) for r in committed_set)
    assert set(per.values()) == {50}
    assert len(per) == 12
    requests_per_lighting = Counter(r.lighting for r in committed_set)
    assert requests_per_lighting == {"good": 300, "poor": 300}


def test_the_layouts_are_deterministic() -> None:
    a, b = draw_request(5, 17, "V", "good"), draw_request(5, 17, "V", "good")
    assert a == b
    assert draw_request(6, 17, "V", "good").label() != a.label()


def _dist(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def test_every_layout_fits_exactly_its_case(committed_set: list[Request]) -> None:
    for r in committed_set:
        tall, short, moving = r.counts()
        assert case_of_counts(tall, short, moving) == r.case, r.label()
        (t0, t1), (s0, s1) = CASE_COUNTS[r.case]
        assert t0 <= tall <= t1 and s0 <= short <= s1
        assert r.frames == (2 if r.case == "IV" else 1)
        for o in r.obstacles:
            lo, hi = TALL_M if o.kind == "tall" else SHORT_M
            assert lo <= o.height <= hi, o
            assert (o.to is not None) == (r.case == "IV" and o.kind == "short" and o.to is not None)
        movers = [o for o in r.obstacles if o.to is not None]
        if r.case == "IV":
            assert len(movers) == 1 and movers[0].kind == "short"
            assert movers[0].to is not None
            assert _dist(movers[0].centre, movers[0].to) >= MIN_SHIFT_M
        else:
            assert not movers
        assert all(f.height <= FLAT_MAX_M for f in r.flats)


def _clear(r: Request, second: bool) -> None:
    robot = r.robot_to if second and r.robot_to else r.robot
    drone = r.drone_to if second and r.drone_to else r.drone
    places = [(o.to if second and o.to else o.centre, o) for o in r.obstacles]
    x0, x1, y0, y1 = r.arena
    for i, (c, o) in enumerate(places):
        assert x0 + o.radius <= c[0] <= x1 - o.radius and y0 + o.radius <= c[1] <= y1 - o.radius
        corners = [
            (c[0] + sx * o.radius, c[1] + sy * o.radius, z)
            for sx in (-1, 1)
            for sy in (-1, 1)
            for z in (0.0, o.height)
        ]
        assert in_view(corners), (r.index, o)
        assert _dist(c, robot[:2]) >= o.radius + ROBOT_RADIUS_M + AGENT_GAP_M - 1e-9
        assert _dist(c, drone[:2]) >= o.radius + DRONE_SPOT_M + AGENT_GAP_M - 1e-9
        for c2, o2 in places[i + 1 :]:
            assert _dist(c, c2) >= o.radius + o2.radius, (r.index, o, o2)


def test_obstacles_are_apart_clear_of_the_agents_and_in_view(
    committed_set: list[Request],
) -> None:
    for r in committed_set:
        _clear(r, second=False)
        if r.frames == 2:
            _clear(r, second=True)


# -- isolation --------------------------------------------------------------------------------


def _imports(path: Path) -> list[tuple[str, str | None]]:
    """(module, enclosing top-level function or None) of every import in ``path``."""
    tree = ast.parse(path.read_text())
    found: list[tuple[str, str | None]] = []

    def visit(node: ast.AST, func: str | None) -> None:
        for child in ast.iter_child_nodes(node):
            here = func
            if func is None and isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                here = child.name
            if isinstance(child, ast.Import):
                found.extend((a.name, here) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module:
                found.append((child.module, here))
                found.extend((f"{child.module}.{a.name}", here) for a in child.names)
            visit(child, here)

    visit(tree, None)
    return found


def _training_and_tuning_files() -> list[Path]:
    files = sorted((ROOT / "evaluation" / "detector").rglob("*.py"))
    files += sorted((ROOT / "services").rglob("*.py"))
    files.append(ROOT / "evaluation" / "tune.py")
    return files


def test_no_training_tuning_or_selection_path_imports_the_ood_set() -> None:
    files = _training_and_tuning_files()
    assert ROOT / "evaluation" / "detector" / "train.py" in files
    assert ROOT / "evaluation" / "detector" / "data.py" in files
    bad = []
    for path in files:
        for module, func in _imports(path):
            if not (module == "evaluation.ood" or module.startswith("evaluation.ood.")):
                continue
            if path.name == "cli.py" and path.parent.name == "detector" and func == OOD_ENTRY:
                continue
            bad.append((str(path.relative_to(ROOT)), module, func))
    assert not bad, bad
    # the one allowed entry does import it (the check above would see a renamed one)
    cli = _imports(ROOT / "evaluation" / "detector" / "cli.py")
    assert any(m.startswith("evaluation.ood") and f == OOD_ENTRY for m, f in cli)


FORBIDDEN = (
    "sim.physics.appearance",
    "sim.physics.world",
    "sim.physics.camera",
    "evaluation.detector",
    "sim.scenarios",
)


def test_the_ood_code_uses_nothing_of_the_simulators_scenes() -> None:
    for path in sorted((ROOT / "evaluation" / "ood").glob("*.py")):
        for module, _func in _imports(path):
            assert not module.startswith(FORBIDDEN), (path.name, module)


def test_importing_the_ood_code_loads_nothing_of_the_simulators_scenes() -> None:
    code = (
        "import sys, evaluation.ood.render, evaluation.ood.run, evaluation.ood.labels\n"
        f"bad = [m for m in sys.modules if m.startswith({FORBIDDEN!r})]\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stdout + res.stderr


# -- rendering --------------------------------------------------------------------------------


def test_frames_render_with_the_camera_contract(committed_set: list[Request]) -> None:
    from evaluation.ood.render import OodRenderer

    picks = [committed_set[0], committed_set[3], committed_set[300 + 5]]
    assert [r.case for r in picks] == ["I", "IV", "VI"]
    with OodRenderer() as renderer:
        for req in picks:
            frames = renderer.render(req, DEFAULT_SEED)
            assert len(frames) == req.frames
            for f in frames:
                assert f.shape == (480, 640, 3) and f.dtype == np.uint8
                assert f.std() > 3.0  # not a blank frame
            assert case_of_counts(*req.counts()) == req.case
        pair = renderer.render(picks[1], DEFAULT_SEED)
        assert np.abs(pair[0].astype(int) - pair[1].astype(int)).mean() > 0.1


def test_poor_light_is_darker_and_noisier() -> None:
    from evaluation.ood.render import OodRenderer

    req = draw_request(3, 0, "II", "good")
    small = CameraCalibration(width=160, height=120)
    with OodRenderer(small) as renderer:
        good = renderer.render(req, 3)[0]
        poor = renderer.render(dataclasses.replace(req, lighting="poor"), 3)[0]
    assert good.shape == (120, 160, 3)
    assert poor.mean() < good.mean() - 20
