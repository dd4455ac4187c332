"""A perceived trial's parameters: the perception pipeline on the trial's own rendered frames.

The frames are what the bridge sends in ``up``: two requests of two frames 0.5 s apart, at
t = 0 and t = 1 s of the trial's own world, under the trial's lighting. Each request carries the
team's start and goal and the frames' time span, so the pipeline can measure the scene's
features (gaps, offsets from the route, movers' velocities) for the experience database. The
answers are adopted as the robot agent adopts them (``agents.robot.params_policy``), else the
fallback case is flown.
"""

from __future__ import annotations

from typing import Any

from shared.params import ImpedanceParams

LIGHTINGS: tuple[str, ...] = ("good", "poor")
# the case flown when perception gives no confident answer twice in a row
# (docs/DESIGN.md, "Parameters")
FALLBACK_CASE = "III"
# the two perception requests of a perceived trial: their start times [s] and frame gap [s]
PERCEIVE_AT_S: tuple[float, ...] = (0.0, 1.0)
FRAME_GAP_S = 0.5

_PERCEIVERS: dict[str, Any] = {}


def perceiver(params_from: str = "experience") -> Any:
    """The worker's own perception pipeline (detector backend), loaded on first use."""
    if params_from not in _PERCEIVERS:
        from services.vlm_rag.pipeline import Perceiver

        _PERCEIVERS[params_from] = Perceiver.create(backend="detector", params_from=params_from)
    return _PERCEIVERS[params_from]


def perceive_trial(
    scenario: Any, lighting: str, seed: int, params_from: str = "experience"
) -> dict[str, Any]:
    """The perceived case of a trial's layout: the answers on its rendered frames, adopted as the
    robot agent adopts them. Returns ``case_id``, ``params``, ``answers`` and the last answer's
    ``distance`` and ``confident``."""
    import numpy as np

    from agents.robot.params_policy import ParamsPolicy
    from sim.physics.world import World
    from sim.runner import make_config

    cfg = make_config().world
    rng = np.random.default_rng([seed, 23, LIGHTINGS.index(lighting)])
    policy = ParamsPolicy(FALLBACK_CASE)
    answers: list[str] = []
    last: Any = None
    route = ((scenario.start.x, scenario.start.y), (scenario.goal.x, scenario.goal.y))
    with World(scenario, cfg, noise_seed=seed) as world:
        world.set_appearance(seed)
        steps_per_s = world.cfg.control_hz
        for start in PERCEIVE_AT_S:
            while world.t < start - 1e-9:
                world.step_control()
            first = world.render(lighting, rng)
            for _ in range(round(FRAME_GAP_S * steps_per_s)):
                world.step_control()
            second = world.render(lighting, rng)
            last = perceiver(params_from).perceive([first, second], route, FRAME_GAP_S)
            answers.append(last.case_id)
            p = last.params
            policy.perception(
                last.case_id, last.confident, ImpedanceParams(p.m, p.k, p.d, p.f_coeff)
            )
    active = policy.active
    return {
        "case_id": active.case_id,
        "params": active.params,
        "answers": answers,
        "distance": float(last.distance),
        "confident": bool(last.confident),
        "perceived": active.source == "perception",
    }
