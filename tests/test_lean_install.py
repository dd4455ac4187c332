"""A board's install: the project with the ``agents`` extra alone, in a fresh virtual environment.

The agents run on the vehicles' own computers, where there is no room (or no wheel) for PyTorch,
PyBullet, transformers, FAISS or pymavlink. This builds that install once for the module, as a
person would on a board (``python -m venv``, then ``pip install <checkout>[agents]``, not
editable), and checks what is and is not in it. pip may fetch from the package index; its cache
makes a repeat fast.

The checkout is copied first (its metadata and four packages) so that the wheel build writes its
``build/`` and ``*.egg-info`` folders in the temporary folder, never in the working tree.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

# none of these may come with the agents extra
HEAVY = ("torch", "pybullet", "transformers", "faiss", "pymavlink")


def _clean_env(venv: Path) -> dict[str, str]:
    """The environment of a shell on the board: the venv's bin first, nothing of ours."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP")
    }
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["COLUMNS"] = "200"
    return env


def _run(
    argv: list[str], venv: Path, cwd: Path, timeout: float
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        argv,
        cwd=cwd,
        env=_clean_env(venv),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="module")
def lean_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A venv holding the project with only the agents extra (built once for this module, the
    way ``bench/agents_footprint.py`` builds it), with a board's clean environment."""
    from bench.agents_footprint import build_lean_venv

    root = tmp_path_factory.mktemp("lean")
    return build_lean_venv(root, env=_clean_env(root / "venv"), timeout=540)


def test_agents_extra_brings_nothing_heavy(lean_venv: Path) -> None:
    """torch, pybullet, transformers, faiss and pymavlink cannot be imported; the bus can."""
    probe = (
        "import importlib.util, json, sys; "
        "print(json.dumps({m: importlib.util.find_spec(m) is not None for m in sys.argv[1:]}))"
    )
    r = _run(
        [str(lean_venv / "bin" / "python"), "-c", probe, *HEAVY, "zenoh", "numpy"],
        lean_venv,
        lean_venv,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    found = json.loads(r.stdout)
    assert not any(found[m] for m in HEAVY), {m: found[m] for m in HEAVY}
    assert found["zenoh"] and found["numpy"], found


def test_project_is_installed_not_linked(lean_venv: Path) -> None:
    """The venv runs its own copy of the project (a wheel), not the working tree."""
    probe = (
        "import json, swarmvlm.cli, importlib.metadata as md; "
        "d = md.distribution('swarmvlm'); "
        "print(json.dumps({'file': swarmvlm.cli.__file__, "
        "'direct_url': d.read_text('direct_url.json')}))"
    )
    r = _run([str(lean_venv / "bin" / "python"), "-c", probe], lean_venv, lean_venv, timeout=60)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert Path(info["file"]).is_relative_to(lean_venv), info["file"]
    direct_url = json.loads(info["direct_url"] or "{}")
    assert not direct_url.get("dir_info", {}).get("editable", False), direct_url


@pytest.mark.parametrize("role", ["drone", "robot"])
def test_agent_commands_run(lean_venv: Path, role: str) -> None:
    """``swarmvlm drone --help`` and ``swarmvlm robot --help`` work from the lean venv."""
    r = _run([str(lean_venv / "bin" / "swarmvlm"), role, "--help"], lean_venv, lean_venv, 60)
    assert r.returncode == 0, f"swarmvlm {role} --help failed:\n{r.stdout}\n{r.stderr}"
    assert f"swarmvlm {role}" in r.stdout
    assert "--connect" in r.stdout and "--stale-s" in r.stdout


def test_agent_processes_import(lean_venv: Path) -> None:
    """What the agents' processes import when they start (their nodes and the bus) is there:
    ``--help`` alone does not import them."""
    r = _run(
        [str(lean_venv / "bin" / "python"), "-c", "import agents.drone.node, agents.robot.node"],
        lean_venv,
        lean_venv,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
