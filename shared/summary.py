"""The run's summary: one typed model for ``sim``, ``up``, ``eval`` and the Python API.

    from sim.runner import run_scenario
    summary = run_scenario(load_scenario("case4"))
    summary.success, summary.max_deviation_m     # typed fields
    summary.as_dict()                            # the plain JSON object ``--json`` prints

The metrics are defined in docs/DESIGN.md ("Metrics"). A run in one process fills the fields
every run has; a run of the whole stack (``swarmvlm up``) adds what only the stack knows (its
timing mode, missed answers, dropped messages, what perception said, its wall time), and
``as_dict`` leaves out what a run did not set, so both print as they always have.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict


class SummaryParams(BaseModel):
    """The parameter set a run ended on (``shared.params.ActiveParams.to_dict``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    case_id: str
    # virtual mass [kg]
    m: float
    # virtual stiffness [N/m]
    k: float
    # virtual damping [N*s/m]
    d: float
    # deflection coefficient [-]
    f_coeff: float
    source: Literal["default", "operator", "perception", "tuned"]
    version: int


class RunSummary(BaseModel):
    """What one run of a scenario measured (docs/DESIGN.md, "Metrics")."""

    model_config = ConfigDict(extra="forbid")

    scenario: str
    family: str
    seed: int | None
    success: bool
    # success with no safety-layer intervention
    clean_success: bool
    # "success", "collision", "stuck" or "time limit"
    reason: str
    collisions: int
    # horizontal path lengths from the drone's first arrival at cruise altitude [m]
    drone_path_m: float
    robot_path_m: float
    # largest distance of a robot sample from the drone's xy polyline [m]
    max_deviation_m: float
    # RMS jerk of the robot's horizontal motion [m/s^3]
    rms_jerk_mps3: float
    # distance between the robot and its impedance reference x_ref, RMS and largest [m]
    formation_rms_m: float
    formation_max_m: float
    # control periods with the robot's clearance under 0.10 m
    near_misses: int
    # smallest distance between an agent's collision shape and any obstacle or wall [m]
    min_clearance_m: float
    safety_interventions: int
    obstacle_links_formed: int
    stuck: bool
    # sim time at which both agents were first at the goal [s]; None if never
    time_to_goal_s: float | None
    # simulated time [s]
    sim_time_s: float
    # wall-clock time of the run [s]
    wall_time_s: float
    # sim time over wall time [-]; None for a run that took no time
    realtime_factor: float | None
    params: SummaryParams

    # --- a run of the whole stack only ---
    # "lockstep" or "realtime"
    timing: str | None = None
    # ticks each role failed to answer in time, by role
    missed_answers: dict[str, int] | None = None
    # payloads dropped as malformed, by key expression
    dropped_messages: dict[str, int] | None = None
    # what perception answered and which case was adopted, when (None: no perception)
    perception: dict[str, Any] | None = None
    # wall-clock time of the whole stack, start to stop [s]
    stack_wall_time_s: float | None = None
    # processes of the stack that exited during the run, by role, with their exit status
    failed_processes: dict[str, int] | None = None
    # how many times the launcher lost the Zenoh router during the run
    router_losses: int | None = None

    def as_dict(self) -> dict[str, Any]:
        """The summary as a plain JSON-ready dict, with only the fields this run set."""
        return self.model_dump(exclude_unset=True)

    def __getitem__(self, key: str) -> Any:
        """``summary["robot_path_m"]``: a field by name, as in the JSON object."""
        if key not in type(self).model_fields:
            raise KeyError(key)
        value = getattr(self, key)
        return value.model_dump() if isinstance(value, BaseModel) else value

    def get(self, key: str, default: Any = None) -> Any:
        """A field by name, or ``default`` when the run did not set it."""
        return self[key] if key in self.model_fields_set else default


# the fields every run's summary has, in order
SUMMARY_KEYS: tuple[str, ...] = tuple(
    name for name, f in RunSummary.model_fields.items() if f.is_required()
)
