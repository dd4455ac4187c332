"""The stress families: seeded, deterministic, solvable, and drawn as docs/DESIGN.md
("Scenarios") says: crossing traffic that does not yield, aisles of low shelving, an agile
drone, clutter, degraded sensing, and a mix of them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.geometry import Footprint
from sim.scenarios import ScenarioError, load_scenario
from sim.scenarios.generate import generate, oracle_drone_path
from sim.scenarios.solvable import solve
from sim.scenarios.spec import SCENARIO_NAMES, STRESS_NAMES
from sim.scenarios.stress import DEGRADED, case_of

SEEDS = (20_000, 20_001, 20_002)


@pytest.mark.parametrize("name", STRESS_NAMES)
def test_stress_layouts_are_seeded_and_solvable(name: str) -> None:
    fp = Footprint()
    a, b = generate(name, SEEDS[0]), generate(name, SEEDS[0])
    assert a.model_dump() == b.model_dump()
    assert generate(name, SEEDS[1]).model_dump() != a.model_dump()
    assert load_scenario(name, seed=SEEDS[0]).model_dump() == a.model_dump()
    for seed in SEEDS:
        sc = generate(name, seed)
        assert sc.name == name and sc.suite == name and sc.seed == seed
        assert solve(sc, fp, clearance=0.05).ok


def test_crossing_traffic_crosses_the_route_and_does_not_yield() -> None:
    fp = Footprint()
    for seed in range(20_000, 20_006):
        sc = generate("cross", seed)
        assert 1 <= len(sc.movers) <= 3
        start, goal = np.array([sc.start.x, sc.start.y]), np.array([sc.goal.x, sc.goal.y])
        route = oracle_drone_path(sc.arena_geom, sc.tall(), start, goal, fp)
        assert route is not None
        for mv in sc.movers:
            assert not mv.yields and 0.2 <= mv.speed <= 0.8 and mv.mode in ("once", "shuttle")
            a, b = (np.array(p) for p in (mv.path[0], mv.path[-1]))
            u = route[-1] - route[0]

            def cross(w: np.ndarray, u: np.ndarray = u) -> float:
                return float(u[0] * w[1] - u[1] * w[0])

            side = cross(a - route[0]) * cross(b - route[0])
            assert side < 0, "a crossing mover's ends lie on either side of the route"


def test_aisle_gaps_agile_drone_clutter_counts_and_degraded_sensing() -> None:
    for seed in SEEDS:
        aisle = generate("aisle", seed)
        assert sum(o.name.startswith("shelf_") for o in aisle.obstacles) >= 2
        assert all(o.height <= 0.5 for o in aisle.short())
        agile = generate("agile", seed)
        assert agile.drone is not None
        assert (agile.drone.max_speed, agile.drone.max_accel) == (1.0, 3.0)
        assert len(agile.tall()) >= 2
        clutter = generate("clutter", seed)
        assert 5 <= len(clutter.short()) <= 10
        degraded = generate("degraded", seed)
        assert degraded.sensors == DEGRADED
        assert (DEGRADED.lidar_noise_m, DEGRADED.lidar_dropout, DEGRADED.pose_latency_s) == (
            0.02,
            0.05,
            0.1,
        )
        base = [generate(n, seed) for n in SCENARIO_NAMES]
        assert any(b.obstacles == degraded.obstacles for b in base)


def test_mixed_draws_from_the_other_stress_families() -> None:
    drawn = {generate("mixed", s).description.split(":")[1].split()[0] for s in range(40)}
    assert len(drawn) >= 3


def test_case_of_counts() -> None:
    assert case_of(1, 1, 0) == "I" and case_of(2, 1, 0) == "II" and case_of(1, 2, 0) == "III"
    assert case_of(1, 2, 1) == "IV" and case_of(4, 0, 0) == "V" and case_of(0, 5, 0) == "VI"
    assert case_of(2, 2, 0) is None and case_of(0, 1, 1) is None


def test_stress_family_names_need_a_seed() -> None:
    with pytest.raises(ScenarioError, match="--seed"):
        load_scenario("cross")


def test_agile_drone_limits_reach_the_runner() -> None:
    from sim.runner import for_scenario, make_config

    sc = generate("agile", SEEDS[0])
    cfg = for_scenario(make_config(), sc)
    assert math.isclose(cfg.drone.apf.v_max, 1.0) and math.isclose(cfg.drone.apf.a_max, 3.0)
    deg = for_scenario(make_config(), generate("degraded", SEEDS[0]))
    assert deg.world.lidar.noise_std == 0.02 and deg.world.lidar.dropout == 0.05
