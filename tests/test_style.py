"""House rules that code review would otherwise have to catch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Pure cores: numpy-only maths, never an I/O framework.
# The agents' and shared modules are pure, all but their bus and command-line adapters.
ADAPTERS = {"node.py"}
# the service's maths: the scene template, the cases, the confidence rules, motion
PURE_SERVICE = {
    ROOT / "services" / "vlm_rag" / f"{m}.py" for m in ("scene", "cases", "retrieval", "motion")
}
PURE = [
    *(f for f in sorted((ROOT / "agents").rglob("*.py")) if f.name not in ADAPTERS),
    *(f for f in sorted((ROOT / "shared").glob("*.py")) if f.name not in ADAPTERS),
    # the bus's configuration and receive holders; its session and lockstep modules are Zenoh's
    ROOT / "shared" / "bus" / "config.py",
    ROOT / "shared" / "bus" / "holders.py",
    ROOT / "sim" / "metrics.py",
    ROOT / "sim" / "physics" / "flight_controller.py",
    ROOT / "sim" / "physics" / "lidar.py",
    *sorted(PURE_SERVICE),
]
FORBIDDEN = {
    "zenoh",
    "pybullet",
    "pybullet_data",
    "fastapi",
    "httpx",
    "torch",
    "uvicorn",
    "sim",
    "services",
    "tests",
}
# the service's pure modules import each other (and nothing else of the service)
ALLOWED: dict[Path, set[str]] = {p: {"services"} for p in PURE_SERVICE}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_pure_cores_import_no_simulator_bus_or_service() -> None:
    bad = {}
    for path in PURE:
        hits = (_imports(path) & FORBIDDEN) - ALLOWED.get(path, set())
        if hits:
            bad[str(path.relative_to(ROOT))] = sorted(hits)
    assert not bad, bad


def test_pure_service_modules_import_only_each_other() -> None:
    pure = {f"services.vlm_rag.{p.stem}" for p in PURE_SERVICE}
    for path in PURE_SERVICE:
        tree = ast.parse(path.read_text())
        used = {
            n.module
            for n in ast.walk(tree)
            if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("services")
        }
        assert used <= pure, (path.name, used - pure)


def test_agent_processes_import_no_simulator() -> None:
    """The agents run on boards without PyBullet: their processes use only the bus."""
    for path in (ROOT / "agents").rglob("*.py"):
        assert not _imports(path) & {"pybullet", "pybullet_data", "sim", "torch"}, path


def test_no_production_code_imports_tests() -> None:
    for path in [
        *(ROOT / "sim").rglob("*.py"),
        *(ROOT / "agents").rglob("*.py"),
        *(ROOT / "shared").rglob("*.py"),
        *(ROOT / "services").rglob("*.py"),
        *(ROOT / "evaluation").rglob("*.py"),
        *(ROOT / "swarmvlm").rglob("*.py"),
    ]:
        assert "tests" not in _imports(path), path


def test_cli_imports_heavy_modules_lazily() -> None:
    """``swarmvlm drone --help`` must work where only the agents' extra is installed."""
    code = (
        "import sys, swarmvlm.cli; heavy = {'pybullet', 'matplotlib', 'mcap', 'torch'}; "
        "print(sorted(heavy & set(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]"


def test_ruff_is_clean() -> None:
    ruff = Path(sys.executable).with_name("ruff")
    out = subprocess.run(
        [str(ruff), "check", "--quiet", str(ROOT)], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stdout + out.stderr


# Files over the limit, each with the one sentence that says why it is one job.
LONG_FILES: dict[str, str] = {
    "sim/physics/appearance.py": "the look of a rendered scene (colours, textures, light, "
    "distractors) drawn from one seed and applied to the world's bodies.",
}
MAX_LINES = 500


def test_no_source_file_is_over_the_limit_without_a_reason() -> None:
    """A file over about 500 lines usually holds two jobs; the few that do not say why."""
    rooms = ("shared", "agents", "sim", "services", "evaluation", "swarmvlm", "bench", "tests")
    long = {
        str(path.relative_to(ROOT)): n
        for room in rooms
        for path in (ROOT / room).rglob("*.py")
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    unexplained = {f: n for f, n in long.items() if f not in LONG_FILES}
    assert not unexplained, unexplained
    assert set(LONG_FILES) <= set(long), "an exception that is no longer needed"
