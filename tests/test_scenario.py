"""Scenarios as data: the six named files load, bad files are refused with the field
named, and seeded layouts are deterministic and follow their family's rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agents.robot.obstacle_links import influence_radius, project_on_polyline
from shared.geometry import Footprint
from shared.params import TABLE_I
from sim.scenarios import (
    FAMILY_OF,
    SCENARIO_DIR,
    SCENARIO_NAMES,
    ScenarioError,
    load_scenario,
    parse_scenario,
)
from sim.scenarios.generate import SHORT_OFFSET_M, generate, oracle_drone_path
from sim.scenarios.solvable import solve

FAMILY_COUNTS = {  # (tall range, short range, moving at least)
    "I": ((1, 1), (1, 1), 0),
    "II": ((2, 2), (1, 1), 0),
    "III": ((1, 1), (2, 2), 0),
    "IV": ((1, 1), (2, 2), 1),
    "V": ((3, 9), (0, 1), 0),
    "VI": ((0, 1), (3, 9), 0),
}


def _base() -> dict[str, object]:
    return yaml.safe_load((SCENARIO_DIR / "case1.yaml").read_text())


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_named_scenarios_load_with_their_family_counts(name: str) -> None:
    sc = load_scenario(name)
    assert sc.family == FAMILY_OF[name]
    (t_lo, t_hi), (s_lo, s_hi), moving = FAMILY_COUNTS[sc.family]
    assert t_lo <= len(sc.tall()) <= t_hi
    assert s_lo <= len(sc.short()) <= s_hi
    assert len(sc.movers) >= moving


def test_replicas_start_about_4_m_from_the_goal() -> None:
    for name in ("case1", "case2", "case3", "case4"):
        sc = load_scenario(name)
        d = float(np.hypot(sc.goal.x - sc.start.x, sc.goal.y - sc.start.y))
        assert 3.8 <= d <= 4.2, name


def test_replica_deflections_stay_under_half_a_metre() -> None:
    """docs/DESIGN.md: the replicas keep f_coeff * r_imp <= 0.5 m."""
    fp = Footprint()
    for name in ("case1", "case2", "case3", "case4"):
        sc = load_scenario(name)
        f = TABLE_I[sc.family].f_coeff
        for ob in sc.short():
            assert f * influence_radius(ob.radius, fp, 0.3) <= 0.5 + 1e-9, (name, ob.name)


def test_case4_is_case3_with_a_moving_box() -> None:
    c3, c4 = load_scenario("case3"), load_scenario("case4")
    assert [o.model_dump() for o in c3.obstacles] == [o.model_dump() for o in c4.obstacles]
    assert c4.movers and c4.movers[0].obstacle == "box_b" and not c3.movers
    assert 0.1 <= c4.movers[0].speed <= 0.5


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.pop("start"), "start"),
        (lambda d: d["goal"].update(x=40.0), "goal"),
        (lambda d: d["obstacles"][1].update(center=[-2.0, 0.0]), "obstacles[1].center"),
        (lambda d: d["obstacles"][0].update(height=1.1), "obstacles[0].height"),
        (lambda d: d["obstacles"][1].update(height=0.9), "obstacles[1].height"),
        (lambda d: d["obstacles"][1].update(size=[-0.1, 0.1]), "obstacles[1].size"),
        (lambda d: d["obstacles"][1].update(name="shelf_a"), "obstacles[1].name"),
        (lambda d: d["obstacles"][0].update(center=[2.0, 0.0]), "obstacles[0].center"),
        (lambda d: d.update(family="VII"), "family"),
        (lambda d: d.update(unknown_key=1), "unknown_key"),
    ],
)
def test_bad_scenarios_are_refused_naming_the_field(mutate, field: str) -> None:  # type: ignore[no-untyped-def]
    data = _base()
    mutate(data)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data)
    assert str(err.value).startswith(field), str(err.value)


def test_a_mover_that_closes_every_way_is_refused() -> None:
    """A crate that drives into the only corridor and parks there leaves no way through;
    one that parks clear of it, or that only sweeps across it, does."""
    data = _base()
    data["arena"] = {"x_min": -4.5, "x_max": 4.5, "y_min": -1.1, "y_max": 1.1}
    data["obstacles"] = [
        {
            "name": "crate",
            "kind": "short",
            "shape": "box",
            "center": [0.0, -0.8],
            "size": [0.35, 0.35],
            "height": 0.3,
        }
    ]
    data["movers"] = [
        {"obstacle": "crate", "path": [[0.0, -0.7], [0.0, 0.0]], "speed": 0.3, "mode": "once"}
    ]
    with pytest.raises(ScenarioError, match="^movers: no way"):
        parse_scenario(data)
    data["movers"] = [
        {"obstacle": "crate", "path": [[0.0, -0.7], [0.0, -0.6]], "speed": 0.3, "mode": "once"}
    ]
    assert parse_scenario(data).movers
    data["movers"] = [{"obstacle": "crate", "path": [[0.0, -0.7], [0.0, 0.7]], "speed": 0.2}]
    assert parse_scenario(data).movers


def test_mover_speed_and_reference_are_checked() -> None:
    data = _base()
    data["movers"] = [{"obstacle": "box_a", "path": [[1.0, 0.0], [1.5, 0.0]], "speed": 0.9}]
    with pytest.raises(ScenarioError, match=r"^movers\[0\]\.speed"):
        parse_scenario(data)
    data["movers"] = [{"obstacle": "nope", "path": [[1.0, 0.0], [1.5, 0.0]], "speed": 0.2}]
    with pytest.raises(ScenarioError, match=r"^movers\[0\]\.obstacle"):
        parse_scenario(data)


def test_unknown_name_lists_the_choices() -> None:
    with pytest.raises(ScenarioError, match="case1, case2"):
        load_scenario("case9")


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_seeded_layouts_are_deterministic_and_differ_by_seed(name: str) -> None:
    a, b, c = generate(name, 3), generate(name, 3), generate(name, 4)
    assert a.model_dump() == b.model_dump()
    assert a.model_dump() != c.model_dump()
    assert load_scenario(name, seed=3).model_dump() == a.model_dump()


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_seeded_layouts_follow_the_family_and_the_solvability_rule(name: str) -> None:
    """Counts per docs/DESIGN.md ("Scenarios"); each short obstacle lies within the family's
    offset range of the drone's route, and the space-time check finds a way through with
    0.05 m of clearance."""
    fp = Footprint()
    for seed in range(3):
        sc = generate(name, seed)
        (t_lo, t_hi), (s_lo, s_hi), moving = FAMILY_COUNTS[sc.family]
        assert t_lo <= len(sc.tall()) <= t_hi and s_lo <= len(sc.short()) <= s_hi
        assert len(sc.movers) >= moving
        start, goal = np.array([sc.start.x, sc.start.y]), np.array([sc.goal.x, sc.goal.y])
        path = oracle_drone_path(sc.arena_geom, sc.tall(), start, goal, fp)
        assert path is not None
        for ob in sc.short():
            _, foot, _ = project_on_polyline(ob.center_w, path)
            assert float(np.linalg.norm(ob.center_w - foot)) <= SHORT_OFFSET_M[1] + 1e-6
        assert solve(sc, fp, clearance=0.05).ok


def test_the_generators_read_no_parameter_row() -> None:
    """Layouts are drawn from geometry alone: no generator module imports or names a row of
    Table I (docs/DESIGN.md, "Scenarios")."""
    root = Path(__file__).resolve().parents[1] / "sim" / "scenarios"
    for name in ("generate.py", "stress.py", "solvable.py"):
        text = (root / name).read_text()
        for word in ("TABLE_I", "shared.params", "f_coeff", "ImpedanceParams"):
            assert word not in text, f"{name} names {word}"


def test_seed_must_be_non_negative() -> None:
    with pytest.raises(ScenarioError, match="^--seed"):
        generate("case1", -1)


def _replica_yaml() -> str:
    from sim.scenarios import SCENARIO_DIR

    return (SCENARIO_DIR / "case1.yaml").read_text()


def test_a_scenario_file_over_the_size_limit_is_refused_unread(tmp_path: Path) -> None:
    from sim.scenarios.spec import MAX_FILE_BYTES

    big = tmp_path / "big.yaml"
    big.write_text(_replica_yaml() + "\n# " + "x" * MAX_FILE_BYTES + "\n")
    with pytest.raises(ScenarioError, match="larger than") as err:
        load_scenario(str(big))
    assert "\n" not in str(err.value)


def test_too_many_obstacles_movers_or_waypoints_are_one_line_errors(tmp_path: Path) -> None:
    import yaml

    from sim.scenarios.spec import MAX_MOVERS, MAX_OBSTACLES, MAX_WAYPOINTS

    base = yaml.safe_load(_replica_yaml())
    one = base["obstacles"][0]
    cases = {
        "obstacles": {
            **base,
            "obstacles": [dict(one, name=f"o{i}") for i in range(MAX_OBSTACLES + 1)],
        },
        "movers": {
            **base,
            "movers": [{"obstacle": one["name"], "path": [[0, 0], [1, 0]], "speed": 0.1}]
            * (MAX_MOVERS + 1),
        },
        "path": {
            **base,
            "movers": [
                {
                    "obstacle": one["name"],
                    "path": [[0, i * 0.01] for i in range(MAX_WAYPOINTS + 1)],
                    "speed": 0.1,
                }
            ],
        },
    }
    for field, data in cases.items():
        path = tmp_path / f"{field}.yaml"
        path.write_text(yaml.safe_dump(data))
        with pytest.raises(ScenarioError, match=field) as err:
            load_scenario(str(path))
        assert "\n" not in str(err.value), str(err.value)


def test_yaml_errors_are_one_line_with_the_place(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nfamily: I\nobstacles: [\n  {name: a, kind: tall\n")
    with pytest.raises(ScenarioError, match=r"not valid YAML .* line \d+, column \d+") as err:
        load_scenario(str(bad))
    assert "\n" not in str(err.value)
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text('a: &a ["x", "x", "x", "x"]\nb: &b [*a, *a, *a, *a]\nc: [*b, *b, *b, *b]\n')
    with pytest.raises(ScenarioError, match="aliases"):
        load_scenario(str(bomb))
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(str(binary))


def test_the_command_line_says_a_bad_scenario_file_in_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    exe = Path(sys.executable).with_name("swarmvlm")
    out = subprocess.run(
        [str(exe), "sim", "--scenario", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "not valid YAML" in errors[0], out.stderr
    assert "Traceback" not in out.stderr
