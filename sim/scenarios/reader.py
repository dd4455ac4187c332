"""Reading scenarios: YAML files and mappings, validated whole.

``validate`` is the whole check: the parts (``spec.validate_static``) and a way from start to
goal for the robot, by the static corridor flood (``spec.passable``) or, with movers, by the
space-time search (``sim.scenarios.solvable``). Malformed or impossible scenarios are refused
with a message that names the field::

    obstacles[1].center: obstacle 'box1' covers the robot's start pose
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from shared.geometry import Footprint
from sim.scenarios.solvable import solve
from sim.scenarios.spec import (
    MAX_FILE_BYTES,
    Scenario,
    ScenarioError,
    passable,
    validate_static,
)


class _NoAliasLoader(yaml.SafeLoader):
    """YAML without anchors' aliases: a few lines of aliases can expand to gigabytes."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()  # type: ignore[no-untyped-call]  # the stub lacks types
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed in a scenario", event.start_mark
            )
        return super().compose_node(parent, index)


def validate(scenario: Scenario, footprint: Footprint | None = None) -> Scenario:
    """Check that a scenario can be run; raise ``ScenarioError`` naming the field.

    Besides the checks of :func:`validate_static`, a way from start to goal must be left for
    the robot: a corridor of its width where nothing moves (:func:`passable`), or, with
    movers, a way through space and time (``sim.scenarios.solvable``)."""
    fp = footprint or Footprint()
    validate_static(scenario, fp)
    if scenario.movers:
        ok = solve(scenario, fp).ok
    else:
        ok = passable(scenario, fp)
    if not ok:
        field = "movers" if scenario.movers else "obstacles"
        raise ScenarioError(
            f"{field}: no way from start to goal is left for the robot ({fp.width:.2f} m wide)"
        )
    return scenario


def parse_scenario(
    data: object, source: str = "<scenario>", footprint: Footprint | None = None
) -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a mapping")
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in first["loc"])
        loc = loc.replace(".[", "[")
        raise ScenarioError(f"{loc or source}: {first['msg']}") from None
    return validate(sc, footprint)


def load_scenario_file(path: str | Path, footprint: Footprint | None = None) -> Scenario:
    """A scenario from a YAML file; every failure is one ``ScenarioError`` line naming the
    file and, for YAML, the line and column."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"{p}: larger than {MAX_FILE_BYTES:,} bytes; not a scenario")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{p}: not valid YAML ({_yaml_reason(exc)})") from None
    return parse_scenario(data, str(p), footprint)


def _yaml_reason(exc: yaml.YAMLError) -> str:
    """A YAML error in one line: what is wrong and where (line and column, from 1)."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}"
