"""The ``swarmvlm`` command line, run as a real subprocess the way a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.runner import SUMMARY_KEYS

COMMANDS = [
    "sim",
    "render",
    "plot",
    "router",
    "world",
    "camera",
    "drone",
    "robot",
    "up",
    "mission",
    "params",
    "serve",
    "perception-bridge",
    "train-detector",
    "perception-eval",
    "mavlink",
    "eval",
    "tune",
    "report",
]


def _swarmvlm(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("swarmvlm")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.mark.parametrize("command", [[], *[[c] for c in COMMANDS]])
def test_every_help_page_reads(command: list[str]) -> None:
    out = _swarmvlm(*command, "--help")
    assert out.returncode == 0, out.stderr
    assert "Usage" in out.stdout
    if command:
        assert "--" in out.stdout  # options are listed


def test_every_command_has_a_help_page_test() -> None:
    from shared.cli import app

    names = {c.name for c in app.registered_commands if c.name} | {
        c.callback.__name__ for c in app.registered_commands if not c.name and c.callback
    }
    assert names == set(COMMANDS)


def test_the_world_prints_its_summary_for_the_logs() -> None:
    """A world on its own (no agents come) ends with an error after its wait; one that runs to
    the end prints the summary as JSON (docker compose logs show it): the launcher's stack
    test reads the summary from the bus, this one from the world's stdout."""
    from sim.launcher import Stack, StackSpec

    spec = StackSpec(scenario="case1", params="I")
    with Stack(spec) as stack:
        stack.start("router")
        drone, robot = stack.start("drone"), stack.start("robot")
        world = subprocess.run(
            [sys.executable, "-m", "shared.cli", "world", "--scenario", "case1", "--connect",
             spec.endpoint],
            capture_output=True, text=True, timeout=240, check=False,
        )  # fmt: skip
        assert drone.poll() is None and robot.poll() is None
    assert world.returncode == 0, world.stderr[-2000:]
    summary = json.loads(world.stdout.strip().splitlines()[-1])
    assert summary["success"] and set(SUMMARY_KEYS) <= set(summary)


def test_bad_perception_options_are_one_line_errors() -> None:
    out = _swarmvlm("serve", "--backend", "nonsense")
    assert out.returncode == 2 and "--backend" in out.stderr, out.stderr
    out = _swarmvlm("serve", "--backend-options", "{not json")
    assert out.returncode == 2 and "not JSON" in out.stderr, out.stderr
    out = _swarmvlm("up", "--perception", "maybe")
    assert out.returncode == 2 and "--perception" in out.stderr, out.stderr
    out = _swarmvlm("perception-bridge", "--period-s", "0")
    assert out.returncode == 2 and "--period-s" in out.stderr, out.stderr


@pytest.mark.sim
def test_sim_json_is_one_clean_json_object_with_the_documented_keys() -> None:
    out = _swarmvlm("sim", "--scenario", "case1", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)  # nothing else on stdout, not even PyBullet's banner
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["success"] is True and summary["params"]["case_id"] == "I"


@pytest.mark.sim
def test_sim_records_and_plot_draws_it(tmp_path: Path) -> None:
    record = tmp_path / "run.mcap"
    out = _swarmvlm(
        "sim", "--scenario", "case2", "--seed", "1", "--params", "III", "--record", str(record)
    )
    assert out.returncode == 0, out.stderr
    assert "SUCCESS" in out.stdout and "case III" in out.stdout and record.exists()
    png = tmp_path / "fig.png"
    out = _swarmvlm("plot", str(record), "--out", str(png), "--velocity")
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000
    assert (tmp_path / "fig_velocity.png").stat().st_size > 5_000


@pytest.mark.sim
def test_render_writes_a_640x480_png(tmp_path: Path) -> None:
    from PIL import Image

    png = tmp_path / "frame.png"
    out = _swarmvlm(
        "render", "--scenario", "case3", "--seed", "2", "--lighting", "poor", "--out", str(png)
    )
    assert out.returncode == 0, out.stderr
    assert Image.open(png).size == (640, 480)


@pytest.mark.parametrize(
    "args, message",
    [
        (["sim", "--scenario", "nowhere"], "unknown name"),
        (["sim", "--scenario", "case1", "--params", "VII"], "--params"),
        (["sim", "--scenario", "case1", "--seed", "-3"], "--seed"),
        (["render", "--lighting", "dusk"], "--lighting"),
        (["plot", "missing.mcap"], "no such file"),
    ],
)
def test_bad_input_is_a_clear_error_not_a_traceback(args: list[str], message: str) -> None:
    out = _swarmvlm(*args)
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr


def test_plot_refuses_a_file_that_is_not_a_record(tmp_path: Path) -> None:
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"not an mcap file at all")
    out = _swarmvlm("plot", str(bogus))
    assert out.returncode == 2 and "cannot read" in out.stderr
