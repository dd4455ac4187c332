"""What a lockstep world does while its router is gone: it holds its clock.

An agent's answer cannot come while the router is away, and its liveliness token is gone with
the router, so the barrier alone would let the world tick on without its agents and run out
the scenario's time. :func:`hold_while_router_lost` keeps the tick until the router is back and
the agents have reappeared (docs/DEPLOY.md, "What the failsafes do when a link drops").
"""

from __future__ import annotations

import logging
import threading
import time

from shared.bus.holders import AliveSet
from shared.bus.watch import RouterWatch

logger = logging.getLogger(__name__)

# how often a paused lockstep world asks whether its router is back [s]
ROUTER_POLL_S = 0.1


def hold_while_router_lost(
    router: RouterWatch | None,
    alive: AliveSet,
    wanted: set[str],
    stop: threading.Event,
    agents_timeout_s: float,
) -> None:
    """Return at once while the ``wanted`` agents are present, or when one is absent with the
    router there (it has left: the run goes on, as the barrier does for it). With the router
    gone, wait for it, then up to ``agents_timeout_s`` for the agents; ``stop`` ends the wait."""
    if router is None or alive.wait_for(wanted, timeout=0.0) or router.has_router():
        return
    while not stop.is_set() and not router.has_router():
        stop.wait(ROUTER_POLL_S)
    deadline = time.monotonic() + agents_timeout_s
    while not stop.is_set() and not alive.wait_for(wanted, timeout=0.25):
        if time.monotonic() > deadline:
            logger.error(
                "agents %s did not come back within %.0f s of the router",
                sorted(wanted - alive.present()),
                agents_timeout_s,
            )
            return
