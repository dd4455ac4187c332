"""The Python API's run: a scenario by name, file or object, to its end, in this process.

from swarmvlm.api import run_scenario
summary = run_scenario("case4")  # the replica of the paper's dynamic case III
summary = run_scenario("case6", seed=3, params="VI")  # a random layout, Table I's row VI
summary = run_scenario("my_layout.yaml", record="runs/mine.mcap")
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shared.summary import RunSummary
    from sim.runner import RunConfig
    from sim.scenarios import Scenario


def run_scenario(
    name_or_path: str | Path | Scenario,
    seed: int | None = None,
    params: str | None = None,
    *,
    record: str | Path | None = None,
    config: RunConfig | None = None,
    gui: bool = False,
) -> RunSummary:
    """Run a scenario headless (drone and robot agents in one loop with the PyBullet world)
    and return its summary.

    ``name_or_path``: ``case1``..``case6``, a scenario YAML file, or a loaded ``Scenario``;
    ``seed``: draw a random layout of the named family instead of its fixed one; ``params``:
    a case of Table I (``I``..``VI``) to pin, or ``None``/``"oracle"`` for the family's own
    row; ``record``: also write the run to an MCAP file; ``config``: a ``sim.runner.RunConfig``
    (default ``sim.runner.make_config()``, the Husky). Raises ``ValueError`` (a
    ``ScenarioError`` for the scenario) on bad input, before anything runs.
    """
    from shared.params import resolve_params
    from sim.runner import run_scenario as run
    from sim.scenarios import Scenario, load_scenario

    if params is not None and params.lower() != "oracle":
        resolve_params(params)  # a clear ValueError before any world is built
    if isinstance(name_or_path, Scenario):
        if seed is not None:
            raise ValueError("seed: applies to a scenario name, not to a loaded scenario")
        scenario = name_or_path
    else:
        scenario = load_scenario(str(name_or_path), seed)
    return run(scenario, params, cfg=config, record=record, gui=gui)
