"""Timestamps of the bus's events, to see where a round trip's time goes.

    SWARMVLM_TRACE_DIR=/tmp/trace swarmvlm up --scenario case4   # one file per process

Off unless ``SWARMVLM_TRACE_DIR`` is set when the process starts; :func:`mark` then costs one
function call. When on, the bus marks each publish (``put`` before encoding, ``sent`` once
Zenoh has it), each receipt (``rx`` as the payload is taken, ``stored`` once it is decoded and
handed over) with the key's last segment, the drone and robot agents mark their control
law's start and end (``control in``, ``control out``), and each process writes its marks to
``DIR/<process>-<pid>.tsv`` at exit: one ``time_ns<TAB>event`` line each. Times are
``time.perf_counter_ns()``, CLOCK_MONOTONIC on Linux, so the files of one machine's
processes share a time base.
"""

from __future__ import annotations

import atexit
import os
import time
from pathlib import Path

ENV = "SWARMVLM_TRACE_DIR"
_DIR = os.environ.get(ENV) or None
_NAME = ["process"]
_EVENTS: list[tuple[int, str]] = []


def enabled() -> bool:
    return _DIR is not None


def name_process(name: str) -> None:
    """The name the process's trace file starts with (the bus's name: world, drone, ...)."""
    _NAME[0] = name


def mark(event: str) -> None:
    """Record ``event`` now, if tracing is on."""
    if _DIR is not None:
        _EVENTS.append((time.perf_counter_ns(), event))


def events() -> list[tuple[int, str]]:
    """This process's marks so far, oldest first."""
    return list(_EVENTS)


def discard() -> None:
    """Stop marking and forget this process's marks, so that nothing is written at exit: for a
    process that reads its own marks and removes the folder itself."""
    global _DIR
    _DIR = None
    _EVENTS.clear()


def read_dir(path: str | Path) -> dict[str, list[tuple[int, str]]]:
    """Every trace file in ``path``, by process name (the part of the file name before the pid)."""
    out: dict[str, list[tuple[int, str]]] = {}
    for f in sorted(Path(path).glob("*.tsv")):
        name = f.stem.rsplit("-", 1)[0]
        rows = out.setdefault(name, [])
        for line in f.read_text().splitlines():
            t, _, event = line.partition("\t")
            rows.append((int(t), event))
    return out


def _write() -> None:
    if _DIR is None or not _EVENTS:
        return
    Path(_DIR).mkdir(parents=True, exist_ok=True)
    path = Path(_DIR) / f"{_NAME[0]}-{os.getpid()}.tsv"
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(f"{t}\t{e}\n" for t, e in _EVENTS))
    tmp.replace(path)


atexit.register(_write)
