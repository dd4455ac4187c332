"""How a process joins the Zenoh network: :class:`BusConfig`, from flags (:func:`bus_config`),
the environment (``SWARMVLM_ZENOH_*``, :meth:`BusConfig.from_env`) or a Zenoh config file.

    cfg = bus_config(mode=None, connect=None, listen=None, config_file=None)  # flags over env
    cfg = BusConfig.from_env()  # SWARMVLM_ZENOH_MODE, _CONNECT, _LISTEN, _CONFIG, ...

Pure parsing and checking: nothing here opens a session (that is :mod:`shared.bus.session`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

Mode = Literal["client", "peer", "router"]
MODES: tuple[Mode, ...] = ("client", "peer", "router")
# where a client looks for its router, and where a router listens, unless told otherwise
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"
ENV_PREFIX = "SWARMVLM_ZENOH_"

# proto/host:port, host a name, an IPv4 address or a bracketed IPv6 address; Zenoh's
# ?metadata or #config may follow
_ENDPOINT = re.compile(
    r"(?P<proto>[a-z][a-z0-9+.-]*)/"
    r"(?P<host>\[[0-9A-Za-z:.%]+\]|[A-Za-z0-9_.-]+)"
    r":(?P<port>[0-9]{1,5})"
    r"(?P<rest>[?#].*)?"
)


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """The endpoint itself if it looks like ``proto/host:port``; ValueError otherwise."""
    match = _ENDPOINT.fullmatch(endpoint.strip()) if isinstance(endpoint, str) else None
    if match is None:
        raise ValueError(
            f"{what} {endpoint!r} does not look like proto/host:port "
            f"(for example {DEFAULT_CONNECT!r} or 'tcp/[::1]:7447')"
        )
    if int(match["port"]) > 65535:
        raise ValueError(f"{what} {endpoint!r}: port {match['port']} is above 65535")
    return endpoint.strip()


def _split_endpoints(values: Iterable[str]) -> tuple[str, ...]:
    """Endpoints from a list whose items may themselves be comma-separated."""
    return tuple(part.strip() for value in values for part in value.split(",") if part.strip())


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh network; the same for every process of the project."""

    # Zenoh's role for this process
    mode: Mode = "client"
    # endpoints to connect to (a client's router); when non-empty they replace config_file's
    connect: tuple[str, ...] = (DEFAULT_CONNECT,)
    # endpoints to listen on; when non-empty they replace config_file's
    listen: tuple[str, ...] = ()
    # a Zenoh JSON5 config file, applied first; the fields here go on top
    config_file: str | None = None
    # multicast scouting (off unless asked: the project names its endpoints)
    multicast: bool = False
    # transport lease [ms]: a frozen process is noticed about this long after it froze
    lease_ms: int = 2000
    # how many times a client tries to reach its router before giving up
    connect_retries: int = 40
    # pause between two attempts [s]
    retry_period_s: float = 0.25
    # how long one attempt may take [ms] ("connect/timeout_ms" of a client)
    connect_timeout_ms: int = 500
    # Zenoh's shared-memory transport between processes of one host. Off unless asked: the
    # project's messages are small, and with it on every process that meets a peer maps a
    # shared pool, about 40 MB of resident memory per agent (bench/agents_footprint.py)
    shared_memory: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for what, endpoints in (("connect", self.connect), ("listen", self.listen)):
            if isinstance(endpoints, str) or not isinstance(endpoints, tuple):
                raise ValueError(f"{what} must be a tuple of endpoints, got {endpoints!r}")
            for endpoint in endpoints:
                check_endpoint(endpoint, f"{what} endpoint")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ValueError(f"Zenoh config file {self.config_file!r} does not exist")
        if (
            self.mode == "client"
            and not self.connect
            and not self.multicast
            and self.config_file is None
        ):
            raise ValueError(
                "a client needs a router: give a connect endpoint, a config file, "
                "or turn multicast scouting on"
            )
        if self.lease_ms <= 0:
            raise ValueError(f"lease_ms must be positive, got {self.lease_ms}")
        if self.connect_retries < 1:
            raise ValueError(f"connect_retries must be at least 1, got {self.connect_retries}")
        if self.retry_period_s < 0:
            raise ValueError(f"retry_period_s must not be negative, got {self.retry_period_s}")
        if self.connect_timeout_ms <= 0:
            raise ValueError(f"connect_timeout_ms must be positive, got {self.connect_timeout_ms}")

    @classmethod
    def from_env(
        cls, prefix: str = ENV_PREFIX, environ: Mapping[str, str] | None = None
    ) -> BusConfig:
        """The config from ``<prefix>MODE``, ``CONNECT``, ``LISTEN`` (comma-separated),
        ``CONFIG`` (file), ``MULTICAST`` (0/1), ``SHM`` (0/1) and ``LEASE_MS``; the defaults
        for the rest.

        Empty variables count as unset. With ``CONFIG`` and no ``CONNECT``, the file's connect
        endpoints stand.
        """
        return _build(_env_fields(prefix, os.environ if environ is None else environ))

    def describe(self) -> str:
        """One line for the start-up log."""
        return (
            f"mode={self.mode} connect={','.join(self.connect) or '-'} "
            f"listen={','.join(self.listen) or '-'} config={self.config_file or '-'} "
            f"multicast={int(self.multicast)} shm={int(self.shared_memory)} "
            f"lease_ms={self.lease_ms}"
        )


def _parse_bool(name: str, value: str) -> bool:
    lowered = value.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{name} must be 0 or 1, got {value!r}")


def _env_fields(prefix: str, environ: Mapping[str, str]) -> dict[str, Any]:
    """The BusConfig fields the environment sets (and only those)."""
    fields: dict[str, Any] = {}

    def get(name: str) -> str | None:
        value = environ.get(prefix + name, "").strip()
        return value or None

    if (mode := get("MODE")) is not None:
        fields["mode"] = mode
    if (connect := get("CONNECT")) is not None:
        fields["connect"] = _split_endpoints([connect])
    if (listen := get("LISTEN")) is not None:
        fields["listen"] = _split_endpoints([listen])
    if (config := get("CONFIG")) is not None:
        fields["config_file"] = config
    if (multicast := get("MULTICAST")) is not None:
        fields["multicast"] = _parse_bool(prefix + "MULTICAST", multicast)
    if (shm := get("SHM")) is not None:
        fields["shared_memory"] = _parse_bool(prefix + "SHM", shm)
    if (lease := get("LEASE_MS")) is not None:
        try:
            fields["lease_ms"] = int(lease)
        except ValueError:
            raise ValueError(
                f"{prefix}LEASE_MS must be a whole number of milliseconds, got {lease!r}"
            ) from None
    return fields


def _build(fields: dict[str, Any]) -> BusConfig:
    # a config file's own connect endpoints stand unless some are given explicitly
    if fields.get("config_file") is not None and "connect" not in fields:
        fields = {**fields, "connect": ()}
    return BusConfig(**fields)


def bus_config(
    mode: str | None,
    connect: list[str] | None,
    listen: list[str] | None,
    config_file: str | None,
) -> BusConfig:
    """The config from a process's ``--mode/--connect/--listen/--zenoh-config`` flags, over
    :meth:`BusConfig.from_env`; ``None`` leaves the environment's value (or the default).

    Each ``connect``/``listen`` item may hold several comma-separated endpoints.
    """
    fields = _env_fields(ENV_PREFIX, os.environ)
    if mode is not None:
        fields["mode"] = mode
    if connect is not None:
        fields["connect"] = _split_endpoints(connect)
    if listen is not None:
        fields["listen"] = _split_endpoints(listen)
    if config_file is not None:
        fields["config_file"] = config_file
    return _build(fields)
