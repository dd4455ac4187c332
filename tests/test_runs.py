"""Whole headless runs: the paper's four replicas, parameter changes, records and figures."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from shared.summary import SUMMARY_KEYS
from sim.metrics import point_to_polyline
from sim.records.record import CHANNELS, read_run
from sim.runner import run_scenario
from sim.scenarios import load_scenario

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("name", ["case1", "case2", "case3", "case4"])
def test_replicas_succeed_with_paper_like_paths(
    name: str, replica_runs: dict[str, dict[str, Any]]
) -> None:
    s = replica_runs[name]
    assert set(SUMMARY_KEYS) <= set(s)
    assert s["success"] and s["collisions"] == 0, s
    if name != "case4":
        assert s["clean_success"] and s["safety_interventions"] == 0, s
    else:
        # case4's box drifts toward the robot's way at 0.1 m/s as the drone turns past the
        # shelf; the safety layer trims the turn for a few control periods (docs/BENCHMARKS.md)
        assert s["safety_interventions"] <= 20, s
    assert 4.0 <= s["drone_path_m"] <= 5.0
    # the room rule passes each box with 0.2 m beyond the half-width, wider than eq. 3's
    # swerve alone (case3: 0.56 m; the paper's figure is 0.45 m)
    assert s["max_deviation_m"] <= 0.6
    assert s["robot_path_m"] <= 1.35 * s["drone_path_m"]
    assert s["min_clearance_m"] > 0.05
    assert s["obstacle_links_formed"] >= len(load_scenario(name).short())


def test_summary_reports_the_oracle_parameters(replica_runs: dict[str, dict[str, Any]]) -> None:
    p = replica_runs["case2"]["params"]
    assert p == {
        "case_id": "II",
        "m": 1.5,
        "k": 3.0,
        "d": 3.5,
        "f_coeff": 0.35,
        "source": "default",
        "version": 0,
    }


def test_record_has_every_channel_and_the_run(replica_runs: dict[str, dict[str, Any]]) -> None:
    s = replica_runs["case4"]
    log = read_run(s["_record"])
    assert log.scenario["name"] == "case4"
    assert any(o["moving"] for o in log.scenario["obstacles"])
    assert len(log.drone_t) == len(log.robot_t) > 100
    assert log.links and log.movers and log.params
    assert log.outcome is not None and log.outcome["success"] is True
    assert set(CHANNELS) >= {"/drone/pose", "/robot/pose", "/robot/links", "/outcome"}


def test_plot_draws_the_paper_style_figure(
    replica_runs: dict[str, dict[str, Any]], tmp_path: Any
) -> None:
    from PIL import Image

    from sim.records.plot import plot_trajectory

    png = plot_trajectory(read_run(replica_runs["case4"]["_record"]), tmp_path / "case4.png")
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape[0] > 400 and img.shape[1] > 600
    blue = (img[..., 2] > 150) & (img[..., 0] < 80) & (img[..., 1] < 80)
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert blue.sum() > 200 and red.sum() > 200


def test_changing_params_from_case_i_to_case_v_changes_the_robot_path_in_case3() -> None:
    """f_coeff 0.68 against 0.15: the swerve round the boxes shrinks visibly."""
    sc = load_scenario("case3")
    runs = {}
    for p in ("I", "V"):
        from sim.runner import Runner, active_params_for

        r = Runner(sc, active_params_for(sc, p))
        robot: list[np.ndarray] = []
        orig = r.robot.tick

        def tick(*a: Any, _orig: Any = orig, _acc: list[np.ndarray] = robot, **k: Any) -> Any:
            _acc.append(np.asarray(a[1], dtype=float).copy())
            return _orig(*a, **k)

        r.robot.tick = tick  # type: ignore[method-assign]
        runs[p] = (r.run(), np.array(robot))
    (s_i, path_i), (s_v, path_v) = runs["I"], runs["V"]
    assert s_i["params"]["case_id"] == "I" and s_v["params"]["source"] == "operator"
    # the two robot paths are more than 0.15 m apart somewhere
    assert float(np.max(point_to_polyline(path_i, path_v))) > 0.15
    assert s_i["max_deviation_m"] > s_v["max_deviation_m"] + 0.1


def test_runs_are_deterministic() -> None:
    sc = load_scenario("case1")
    a, b = run_scenario(sc), run_scenario(sc)
    for key in ("drone_path_m", "robot_path_m", "max_deviation_m", "sim_time_s"):
        assert a[key] == b[key]
