"""The Zenoh bus: the project's one Zenoh config helper and the session wrapper every process
uses to publish, receive and announce itself alive.

    swarmvlm router --listen tcp/0.0.0.0:7447                 # the machine that routes
    SWARMVLM_ZENOH_CONNECT=tcp/192.168.1.10:7447 swarmvlm robot

    cfg = bus_config(mode=None, connect=None, listen=None, config_file=None)  # flags over env
    with Bus(cfg, Keys(), "robot") as bus:
        bus.token("robot")
        clock = bus.latest(bus.keys.clock, Clock)
        tick = clock.wait(lambda c: c.tick > last, timeout=1.0)
        bus.publish(bus.keys.robot_cmd, command)

Its modules, each importing only those above it:

- :mod:`~shared.bus.config`: :class:`BusConfig` from flags, the environment or a config file;
- :mod:`~shared.bus.holders`: :class:`Latest`, :class:`MessageQueue`, :class:`AliveSet`, which
  Zenoh callbacks fill and the caller's own loop reads;
- :mod:`~shared.bus.lockstep`: :class:`DirectChannel`, what a lockstep loop waits for each tick
  taken off Zenoh's channel by the waiting thread, and :class:`WorldInputs`, the world's tick
  unpacked into holders;
- :mod:`~shared.bus.session`: :class:`Bus`, the Zenoh session and all it declares;
  :func:`run_router`.
"""

from shared.bus.config import (
    DEFAULT_CONNECT,
    DEFAULT_ROUTER_LISTEN,
    ENV_PREFIX,
    MODES,
    BusConfig,
    Mode,
    bus_config,
    check_endpoint,
)
from shared.bus.holders import AliveSet, Latest, MessageQueue
from shared.bus.lockstep import DirectChannel, WorldInputs
from shared.bus.session import (
    CALLBACK_ERROR_PERIOD_S,
    Bus,
    BusError,
    open_session,
    run_router,
    zenoh_config,
)

__all__ = [
    "CALLBACK_ERROR_PERIOD_S",
    "DEFAULT_CONNECT",
    "DEFAULT_ROUTER_LISTEN",
    "ENV_PREFIX",
    "MODES",
    "AliveSet",
    "Bus",
    "BusConfig",
    "BusError",
    "DirectChannel",
    "Latest",
    "MessageQueue",
    "Mode",
    "WorldInputs",
    "bus_config",
    "check_endpoint",
    "open_session",
    "run_router",
    "zenoh_config",
]
