"""Shared fixtures: expensive headless runs happen once per session and serve many tests."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

REPLICAS = ("case1", "case2", "case3", "case4")


@pytest.fixture(scope="session")
def replica_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Each replica run once with its oracle parameters; case4 also recorded to MCAP."""
    from sim.runner import run_scenario
    from sim.scenarios import load_scenario

    out: dict[str, dict[str, Any]] = {}
    folder = tmp_path_factory.mktemp("replicas")
    for name in REPLICAS:
        record = folder / f"{name}.mcap"
        summary = run_scenario(load_scenario(name), record=record).as_dict()
        summary["_record"] = str(record)
        out[name] = summary
    return out


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return Path(__file__).resolve().parents[1]


@contextmanager
def _router_thread(cfg: Any) -> Iterator[None]:
    """:func:`shared.bus.run_router` with ``cfg`` in a thread until the block ends."""
    from shared.bus import run_router

    stop, ready = threading.Event(), threading.Event()
    failure: list[BaseException] = []

    def target() -> None:
        try:
            run_router(cfg, stop, ready)
        except BaseException as exc:  # surfaced below
            failure.append(exc)
            ready.set()

    thread = threading.Thread(target=target, name="zenoh-router", daemon=True)
    thread.start()
    try:
        assert ready.wait(120.0), "router did not start"
        assert not failure, failure
        yield
    finally:
        stop.set()
        thread.join(10.0)
        assert not thread.is_alive(), "router thread did not stop"


@pytest.fixture
def router_thread() -> Callable[[Any], AbstractContextManager[None]]:
    """A Zenoh router of the test's own ``BusConfig`` for a ``with`` block, in a thread."""
    return _router_thread


@pytest.fixture
def router() -> Iterator[str]:
    """A Zenoh router on a free loopback port, in a thread; yields its endpoint, always stops
    it (clients connect with multicast scouting off, the BusConfig default)."""
    from shared.bus import BusConfig
    from sim.nodes.launcher import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _router_thread(BusConfig(mode="router", listen=(endpoint,), lease_ms=1000)):
        yield endpoint
