"""The case database: the six cases of Table I, their layouts and their stored descriptions.

    db = CaseDatabase.load(default_cases_path())
    db.get("II").params                      # Params(m=1.5, k=3.0, d=3.5, f_coeff=0.35)
    new = db.upsert("II", CaseUpdate(...))  # validated; the old revision goes to its history
    new.save(path)                           # atomic: a temporary file, then a rename

The file (``services/vlm_rag/data/cases.json``) holds, for each case, Table I's parameters, the
layout the case stands for (counts of tall and short obstacles, whether something moves), whether
that layout is the paper's or this project's reading, and the descriptions that are embedded:
one per count combination the layout allows, all in the template of
:mod:`services.vlm_rag.scene`. Cases I to III are the paper's layouts; IV to VI are this
project's reading (the paper shows III with a moving box and labels it IV, and does not describe V
and VI).

Validation (on load and on every change): parameters within physical ranges, layouts within
themselves, each description in the template and consistent with its own case's layout, and no
description stored twice, in one case or across two (identical texts with different parameters
would make top-1 retrieval ambiguous). Numbers are typed strictly (``"m": "1.1"`` and
``"m": true`` are refused, ``"m": 1`` is 1.0; counts must be integers), a description is at
most :data:`MAX_DESCRIPTION_CHARS` characters and a case has at most :data:`MAX_DESCRIPTIONS`
of them. A change keeps at most ``history_per_case`` earlier revisions of each case and at most
``history_total`` in all (the oldest go first), and refuses a new case past ``max_cases``
(:class:`Bounds`).

Pure: pydantic and the standard library.
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.vlm_rag.scene import DESCRIPTION_VERSION, Scene, count_word, describe_counts
from shared.fields import bounded, inside_envelope
from shared.files import atomic_write
from shared.params import TABLE_I

CASE_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
# the longest description and the most descriptions of one case (a layout spelling out every
# count combination has at most 324; a template description is about 110 characters)
MAX_DESCRIPTION_CHARS = 300
MAX_DESCRIPTIONS = 500
# what a change keeps by default: earlier revisions per case and in all, and cases
DEFAULT_HISTORY_PER_CASE = 20
DEFAULT_HISTORY_TOTAL = 200
DEFAULT_MAX_CASES = 64
# a count of a layout: an integer, never a string, a float or a bool
Count = Annotated[int, Field(strict=True)]
# the largest count a stored layout spells out (V and VI say "3 or more")
MAX_STORED_COUNT = 8
_TEMPLATE = re.compile(
    r"^warehouse floor seen from above\. tall obstacles: (\w+)\. short obstacles: (\w+)\. "
    r"moving obstacles: (\w+)\.$"
)
_NUMBER = {count_word(n): n for n in range(100)}


class CaseError(ValueError):
    """A case or a change to the database breaks a rule; the message says which."""


@dataclass(frozen=True)
class Bounds:
    """What a change keeps: earlier revisions per case and in all, and the most cases."""

    history_per_case: int = DEFAULT_HISTORY_PER_CASE
    history_total: int = DEFAULT_HISTORY_TOTAL
    max_cases: int = DEFAULT_MAX_CASES


class Params(BaseModel):
    """Impedance parameters (paper Table I), inside the one envelope every process uses
    (``shared.params.PARAM_BOUNDS``)."""

    # strict numbers: an int is taken as a float, a string or a bool is refused
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)

    # virtual mass [kg]
    m: float = bounded("m")
    # virtual stiffness [N/m]
    k: float = bounded("k")
    # virtual damping [N*s/m]
    d: float = bounded("d")
    # impedance (deflection) force coefficient F [-]
    f_coeff: float = bounded("f_coeff")

    # and inside the envelope of what the robot can track (shared.params.ENVELOPE)
    check_envelope = model_validator(mode="after")(inside_envelope)


class Layout(BaseModel):
    """What a case looks like: inclusive count ranges and whether something moves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tall: tuple[Count, Count]
    short: tuple[Count, Count]
    # "none": nothing moves; "some": at least one obstacle moves
    moving: Literal["none", "some"] = "none"

    @model_validator(mode="after")
    def _ranges(self) -> Layout:
        for name, (lo, hi) in (("tall", self.tall), ("short", self.short)):
            if not 0 <= lo <= hi <= MAX_STORED_COUNT:
                raise ValueError(
                    f"layout.{name} must be [min, max] with 0 <= min <= max <= "
                    f"{MAX_STORED_COUNT}, got [{lo}, {hi}]"
                )
        if self.moving == "some" and self.tall[1] + self.short[1] == 0:
            raise ValueError("a layout with moving obstacles needs at least one obstacle")
        return self

    def admits(self, tall: int, short: int, moving: int | None) -> bool:
        """Whether counts ``(tall, short, moving)`` fit this layout; unknown motion (None)
        counts as none moving, as the template renders it."""
        n_moving = moving or 0
        if self.moving == "none" and n_moving > 0:
            return False
        if self.moving == "some" and n_moving == 0:
            return False
        hi_t = self.tall[1] if self.tall[1] < MAX_STORED_COUNT else 10**6
        hi_s = self.short[1] if self.short[1] < MAX_STORED_COUNT else 10**6
        return self.tall[0] <= tall <= hi_t and self.short[0] <= short <= hi_s

    def admits_scene(self, scene: Scene) -> bool:
        return self.admits(scene.tall, scene.short, scene.moving)

    def combinations(self) -> list[tuple[int, int, int]]:
        """Every ``(tall, short, moving)`` this layout spells out, for its descriptions. In a
        layout with motion the movers are short obstacles (docs/DESIGN.md: racks stand still), so
        1 to ``short`` of them move."""
        out = []
        for t in range(self.tall[0], self.tall[1] + 1):
            for s in range(self.short[0], self.short[1] + 1):
                if self.moving == "none":
                    out.append((t, s, 0))
                else:
                    out.extend((t, s, mv) for mv in range(1, s + 1))
        return out


def template_descriptions(layout: Layout) -> list[str]:
    """The template descriptions of every count combination of ``layout``."""
    return [describe_counts(t, s, mv) for t, s, mv in layout.combinations()]


def parse_description(text: str) -> tuple[int, int, int] | None:
    """The counts a template description states, None for any other text."""
    match = _TEMPLATE.match(text)
    if match is None:
        return None
    try:
        t, s, mv = (_NUMBER[g] for g in match.groups())
    except KeyError:
        return None
    return t, s, mv


class Case(BaseModel):
    """One stored case: its parameters, its layout and the descriptions that retrieve it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str
    title: str
    params: Params
    layout: Layout
    # where the layout comes from: the paper's own or this project's reading of it
    layout_source: Literal["paper", "project"]
    descriptions: list[str] = Field(min_length=1)
    revision: int = Field(default=1, ge=1, strict=True)
    updated: str = ""

    @model_validator(mode="after")
    def _consistent(self) -> Case:
        if not CASE_ID.match(self.id):
            shown = self.id if len(self.id) <= 40 else self.id[:40] + "..."
            raise ValueError(f"case id {shown!r} must be 1-32 letters, digits, '_' or '-'")
        if len(self.descriptions) > MAX_DESCRIPTIONS:
            raise ValueError(
                f"case {self.id}: {len(self.descriptions)} descriptions, at most "
                f"{MAX_DESCRIPTIONS} allowed"
            )
        if len(set(self.descriptions)) != len(self.descriptions):
            raise ValueError(f"case {self.id}: a description is listed twice")
        for text in self.descriptions:
            if not text.strip():
                raise ValueError(f"case {self.id}: an empty description")
            if len(text) > MAX_DESCRIPTION_CHARS:
                raise ValueError(
                    f"case {self.id}: a description of {len(text)} characters, at most "
                    f"{MAX_DESCRIPTION_CHARS} allowed"
                )
            counts = parse_description(text)
            if counts is not None and not self.layout.admits(*counts):
                raise ValueError(
                    f"case {self.id}: description {text!r} contradicts its layout "
                    f"(tall {list(self.layout.tall)}, short {list(self.layout.short)}, "
                    f"moving {self.layout.moving})"
                )
        return self


class CaseUpdate(BaseModel):
    """The body of ``PUT /v1/cases/{id}``: a whole case but its id and bookkeeping.

    ``descriptions`` may be left out: the layout's template descriptions are then used.
    """

    model_config = ConfigDict(extra="forbid")

    title: str = Field(min_length=1, max_length=200)
    params: Params
    layout: Layout
    layout_source: Literal["paper", "project"] = "project"
    descriptions: list[str] | None = Field(default=None, min_length=1, max_length=500)


class CaseDatabase(BaseModel):
    """Every case, in order, with the earlier revisions of changed or deleted ones."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: Literal[1] = 1
    description_version: int = DESCRIPTION_VERSION
    cases: list[Case] = Field(min_length=1)
    history: list[Case] = Field(default_factory=list)

    @model_validator(mode="after")
    def _unique(self) -> CaseDatabase:
        if self.description_version != DESCRIPTION_VERSION:
            raise ValueError(
                f"descriptions were written for template version {self.description_version}, "
                f"this code renders version {DESCRIPTION_VERSION}: regenerate them"
            )
        ids = [c.id for c in self.cases]
        if len(set(ids)) != len(ids):
            raise ValueError(f"case ids must be unique, got {ids}")
        owner: dict[str, str] = {}
        for case in self.cases:
            for text in case.descriptions:
                if text in owner:
                    raise ValueError(
                        f"description {text!r} is stored for both case {owner[text]} and case "
                        f"{case.id}: identical texts would make retrieval ambiguous"
                    )
                owner[text] = case.id
        return self

    # ---------------------------------------------------------------- queries
    @property
    def ids(self) -> list[str]:
        return [c.id for c in self.cases]

    def get(self, case_id: str) -> Case:
        for case in self.cases:
            if case.id == case_id:
                return case
        raise KeyError(case_id)

    def entries(self) -> list[tuple[str, str]]:
        """``(case_id, description)`` for every stored description, in index order."""
        return [(c.id, text) for c in self.cases for text in c.descriptions]

    # ---------------------------------------------------------------- changes
    def upsert(self, case_id: str, update: CaseUpdate, bounds: Bounds = Bounds()) -> CaseDatabase:
        """A new database with ``case_id`` created or replaced, the replaced revision kept in
        the history as ``bounds`` allow; raises :class:`CaseError`, also for a new case past
        ``bounds.max_cases``."""
        old = next((c for c in self.cases if c.id == case_id), None)
        if old is None and len(self.cases) >= bounds.max_cases:
            raise CaseError(f"the database holds {len(self.cases)} cases, the most allowed")
        descriptions = update.descriptions or template_descriptions(update.layout)
        try:
            new_case = Case(
                id=case_id,
                title=update.title,
                params=update.params,
                layout=update.layout,
                layout_source=update.layout_source,
                descriptions=descriptions,
                revision=1 if old is None else old.revision + 1,
                updated=_now(),
            )
            cases = [new_case if c.id == case_id else c for c in self.cases]
            if old is None:
                cases.append(new_case)
            history = [*self.history, old] if old is not None else list(self.history)
            return CaseDatabase(cases=cases, history=trim_history(history, bounds))
        except ValueError as exc:
            raise CaseError(first_error(exc)) from None

    def delete(
        self, case_id: str, protected: frozenset[str] = frozenset(), bounds: Bounds = Bounds()
    ) -> CaseDatabase:
        """A new database without ``case_id`` (kept in the history as ``bounds`` allow); KeyError
        if unknown, :class:`CaseError` for a protected case or the last one."""
        old = self.get(case_id)
        if case_id in protected:
            raise CaseError(f"case {case_id} is the fallback case and cannot be deleted")
        if len(self.cases) == 1:
            raise CaseError("the last case cannot be deleted")
        return CaseDatabase(
            cases=[c for c in self.cases if c.id != case_id],
            history=trim_history([*self.history, old], bounds),
        )

    # -------------------------------------------------------------------- files
    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CaseDatabase:
        """Read and validate a database file; :class:`CaseError` says what is wrong with it."""
        p = Path(path)
        try:
            return cls.model_validate_json(p.read_bytes())
        except FileNotFoundError:
            raise CaseError(f"{p}: no such case database") from None
        except ValueError as exc:
            raise CaseError(f"{p}: {first_error(exc)}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically: a temporary file beside ``path``, flushed, then renamed over it."""
        text = json.dumps(self.model_dump(mode="json"), indent=1, ensure_ascii=False) + "\n"
        return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def trim_history(history: list[Case], bounds: Bounds) -> list[Case]:
    """The newest ``bounds.history_per_case`` revisions of each case in ``history`` (oldest
    first), and of those the newest ``bounds.history_total``."""
    kept: list[Case] = []
    seen: Counter[str] = Counter()
    for case in reversed(history):
        if len(kept) >= bounds.history_total:
            break
        if seen[case.id] < bounds.history_per_case:
            seen[case.id] += 1
            kept.append(case)
    kept.reverse()
    return kept


def first_error(exc: ValueError) -> str:
    """The first of a validation error's messages, with where it is (``loc: msg``)."""
    errors = getattr(exc, "errors", None)
    if callable(errors):
        items = errors()
        if items:
            first = items[0]
            where = ".".join(str(x) for x in first.get("loc", ()))
            msg = str(first.get("msg", exc)).removeprefix("Value error, ")
            return f"{where}: {msg}" if where else msg
    return str(exc)


def _now() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


def default_cases_path() -> Path:
    """The case database shipped with the project."""
    return Path(__file__).resolve().parent / "data" / "cases.json"


# The layouts of docs/DESIGN.md (IV-VI are this project's reading), with a title and where each
# layout comes from; the parameters are the project's one Table I (shared/params.py)
LAYOUTS: dict[str, tuple[str, Layout, Literal["paper", "project"]]] = {
    "I": ("one tall and one short obstacle", Layout(tall=(1, 1), short=(1, 1)), "paper"),
    "II": ("two tall obstacles and one short", Layout(tall=(2, 2), short=(1, 1)), "paper"),
    "III": (
        "one tall obstacle and two short, static",
        Layout(tall=(1, 1), short=(2, 2)),
        "paper",
    ),
    "IV": (
        "case III's layout with a moving short obstacle",
        Layout(tall=(1, 1), short=(2, 2), moving="some"),
        "project",
    ),
    "V": (
        "three or more tall obstacles leaving narrow passages, at most one short",
        Layout(tall=(3, MAX_STORED_COUNT), short=(0, 1)),
        "project",
    ),
    "VI": (
        "at most one tall obstacle and three or more short",
        Layout(tall=(0, 1), short=(3, MAX_STORED_COUNT)),
        "project",
    ),
}


def table_i_params(case_id: str) -> Params:
    """Table I's row ``case_id`` (``shared.params.TABLE_I``) as the database's ``Params``."""
    row = TABLE_I[case_id]
    return Params(m=row.m, k=row.k, d=row.d, f_coeff=row.f_coeff)


def default_database() -> CaseDatabase:
    """The database the project ships, built from Table I and the template."""
    cases = []
    for cid, (title, layout, source) in LAYOUTS.items():
        descriptions = template_descriptions(layout)
        cases.append(
            Case(
                id=cid,
                title=title,
                params=table_i_params(cid),
                layout=layout,
                layout_source=source,
                descriptions=descriptions,
            )
        )
    return CaseDatabase(cases=cases)
