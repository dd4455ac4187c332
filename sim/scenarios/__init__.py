"""Scenarios: the six named layouts (YAML files beside this module), their checks, and the
seeded generator of random layouts per family.

    from sim.scenarios import load_scenario
    scenario = load_scenario("case4")            # the fixed replica layout
    scenario = load_scenario("case6", seed=3)    # a random layout of family VI

``spec`` holds the scenario model, its validation and the YAML reader; ``generate`` draws
seeded layouts; this module picks between them by name.
"""

from __future__ import annotations

from pathlib import Path

from shared.geometry import Footprint
from sim.scenarios.generate import generate
from sim.scenarios.reader import load_scenario_file, parse_scenario, validate
from sim.scenarios.spec import (
    FAMILY_OF,
    SCENARIO_DIR,
    SCENARIO_NAMES,
    STRESS_NAMES,
    ArenaSpec,
    MoverSpec,
    ObstacleSpec,
    PointSpec,
    PoseSpec,
    Scenario,
    ScenarioError,
    passable,
)

__all__ = [
    "FAMILY_OF",
    "SCENARIO_DIR",
    "SCENARIO_NAMES",
    "STRESS_NAMES",
    "ArenaSpec",
    "MoverSpec",
    "ObstacleSpec",
    "PointSpec",
    "PoseSpec",
    "Scenario",
    "ScenarioError",
    "generate",
    "load_scenario",
    "load_scenario_file",
    "parse_scenario",
    "passable",
    "validate",
]


def load_scenario(
    name: str, seed: int | None = None, footprint: Footprint | None = None
) -> Scenario:
    """A scenario by name (``case1``..``case6``, a stress family with ``seed``, or a path to
    a YAML file).

    With ``seed`` the name picks a random layout of that family instead.
    """
    if name in STRESS_NAMES:
        if seed is None:
            raise ScenarioError(
                f"--seed: the stress family {name!r} has no fixed layout; give --seed N"
            )
        return generate(name, seed, footprint)
    if name not in SCENARIO_NAMES:
        path = Path(name)
        if path.suffix in (".yaml", ".yml") and path.exists():
            if seed is not None:
                raise ScenarioError("--seed: applies to the scenario names, not to a file")
            return load_scenario_file(path, footprint)
        raise ScenarioError(
            f"scenario: unknown name {name!r}; expected one of "
            f"{', '.join((*SCENARIO_NAMES, *STRESS_NAMES))} or a .yaml file"
        )
    if seed is None:
        return load_scenario_file(SCENARIO_DIR / f"{name}.yaml", footprint)
    return generate(name, seed, footprint)
