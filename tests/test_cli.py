"""The ``swarmvlm`` command line, run as a real subprocess the way a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from shared.summary import SUMMARY_KEYS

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
    from swarmvlm.cli import app

    names = {c.name for c in app.registered_commands if c.name} | {
        c.callback.__name__ for c in app.registered_commands if not c.name and c.callback
    }
    assert names == set(COMMANDS)


def test_the_world_prints_its_summary_for_the_logs() -> None:
    """A world on its own (no agents come) ends with an error after its wait; one that runs to
    the end prints the summary as JSON (docker compose logs show it): the launcher's stack
    test reads the summary from the bus, this one from the world's stdout."""
    from sim.nodes.launcher import Stack, StackSpec

    spec = StackSpec(scenario="case1", params="I")
    with Stack(spec) as stack:
        stack.start("router")
        drone, robot = stack.start("drone"), stack.start("robot")
        world = subprocess.run(
            [sys.executable, "-m", "swarmvlm.cli", "world", "--scenario", "case1", "--connect",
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
    out = _swarmvlm("perception-bridge", "--route", "1,2,x")
    assert out.returncode == 2 and "--route" in out.stderr, out.stderr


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


def test_version_prints_the_installed_version() -> None:
    import swarmvlm

    out = _swarmvlm("--version")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"swarmvlm {swarmvlm.__version__}"
    assert swarmvlm.__version__ != "0+unknown"


@pytest.mark.parametrize("command", [["up"], ["robot"], ["world"], ["drone"]])
def test_verbose_logs_at_debug_in_every_process(command: list[str]) -> None:
    """``swarmvlm -v <command>`` logs at DEBUG (the process's own logging set-up keeps the
    level the flag chose); without ``-v`` there is no DEBUG line. A bad ``--timing`` ends each
    command right after its logging is set up."""
    loud = _swarmvlm("-v", *command, "--timing", "bogus")
    quiet = _swarmvlm(*command, "--timing", "bogus")
    for out in (loud, quiet):
        assert out.returncode == 2 and "--timing" in out.stderr, out.stderr
    assert f"[{command[0]}] DEBUG" in loud.stderr, loud.stderr
    assert "DEBUG" not in quiet.stderr, quiet.stderr


def test_up_passes_verbose_to_every_process_it_starts() -> None:
    from sim.nodes.launcher import Stack, StackSpec

    for verbose in (False, True):
        stack = Stack(StackSpec(scenario="case1", verbose=verbose, perception=False))
        for role in ("router", "world", "drone", "robot"):
            argv = stack.argv(role)
            assert ("-v" in argv) is verbose, argv
            assert argv.index(role) > argv.index("swarmvlm.cli")
        stack.stop_all()


def _readme_example() -> str:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("\n## Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("\n```", 1)[0]


def test_the_readme_python_api_example_runs() -> None:
    """The README's Python API example, run as a user would paste it."""
    code = _readme_example()
    assert "swarmvlm.run_scenario" in code
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=False
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    success, clean, deviation = lines[0].split()
    assert success in ("True", "False") and clean in ("True", "False")
    assert 0.0 <= float(deviation) < 5.0
    assert lines[1].startswith("case6")


def test_the_python_api_returns_a_typed_summary_and_refuses_bad_input() -> None:
    import swarmvlm
    from shared.summary import RunSummary
    from sim.scenarios import ScenarioError

    summary = swarmvlm.run_scenario("case1", params="I")
    assert isinstance(summary, RunSummary) and summary.params.case_id == "I"
    assert summary.success == summary["success"] and summary.as_dict()["family"] == "I"
    with pytest.raises(ValueError, match="unknown params"):
        swarmvlm.run_scenario("case1", params="VII")
    with pytest.raises(ScenarioError):
        swarmvlm.run_scenario("case9")
    layout = swarmvlm.generate("case6", 3)
    assert layout == swarmvlm.load_scenario("case6", seed=3)
