"""The bus's configuration (shared/bus/config.py), without a network.

``BusConfig``'s fields and their checks, the environment (``SWARMVLM_ZENOH_*``) and the
command line on top of it, endpoints, config files, the Zenoh config built from them, and the
endpoints a router takes.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from shared.bus import BusConfig, bus_config, run_router, zenoh_config
from shared.bus import session as bus_session


def test_zenoh_config_applies_the_fields() -> None:
    cfg = BusConfig(connect=("tcp/10.0.0.2:7447",), listen=("tcp/0.0.0.0:7448",), lease_ms=1500)
    conf = zenoh_config(cfg)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7448"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(conf.get_json("connect/timeout_ms")) == cfg.connect_timeout_ms
    assert json.loads(conf.get_json("connect/exit_on_failure")) is True
    # shared memory is off unless asked (it costs each agent ~40 MB resident)
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    on = zenoh_config(BusConfig(shared_memory=True))
    assert json.loads(on.get_json("transport/shared_memory/enabled")) is True
    assert BusConfig.from_env(environ={"SWARMVLM_ZENOH_SHM": "1"}).shared_memory is True
    with pytest.raises(ValueError, match="SHM"):
        BusConfig.from_env(environ={"SWARMVLM_ZENOH_SHM": "maybe"})


def test_zenoh_config_file_first_then_fields(tmp_path: Path) -> None:
    file = tmp_path / "zenoh.json5"
    file.write_text(
        '{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.9:7447"] },'
        " transport: { link: { tx: { lease: 9000 } } } }"
    )
    cfg = BusConfig(mode="peer", connect=(), config_file=str(file))
    conf = zenoh_config(cfg)
    assert json.loads(conf.get_json("connect/endpoints")) == [
        "tcp/10.0.0.9:7447"
    ]  # the file's stand
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 2000  # the field goes on top


def test_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for name in ("MODE", "CONNECT", "LISTEN", "CONFIG", "MULTICAST", "SHM", "LEASE_MS"):
        monkeypatch.delenv(f"SWARMVLM_ZENOH_{name}", raising=False)
    assert BusConfig.from_env() == BusConfig()

    monkeypatch.setenv("SWARMVLM_ZENOH_MODE", "peer")
    monkeypatch.setenv("SWARMVLM_ZENOH_CONNECT", "tcp/192.168.1.10:7447, tcp/[fe80::1]:7447")
    monkeypatch.setenv("SWARMVLM_ZENOH_LISTEN", "tcp/0.0.0.0:7448")
    monkeypatch.setenv("SWARMVLM_ZENOH_MULTICAST", "1")
    monkeypatch.setenv("SWARMVLM_ZENOH_LEASE_MS", "3000")
    cfg = BusConfig.from_env()
    assert cfg.mode == "peer"
    assert cfg.connect == ("tcp/192.168.1.10:7447", "tcp/[fe80::1]:7447")
    assert cfg.listen == ("tcp/0.0.0.0:7448",)
    assert cfg.multicast is True
    assert cfg.lease_ms == 3000

    # command-line values win over the environment
    merged = bus_config("client", ["tcp/10.0.0.1:7447,tcp/10.0.0.2:7447"], None, None)
    assert merged.mode == "client"
    assert merged.connect == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")
    assert merged.listen == ("tcp/0.0.0.0:7448",)
    assert merged.lease_ms == 3000

    # a config file keeps its own connect endpoints unless some are given
    file = tmp_path / "z.json5"
    file.write_text("{}")
    monkeypatch.delenv("SWARMVLM_ZENOH_CONNECT")
    monkeypatch.setenv("SWARMVLM_ZENOH_CONFIG", str(file))
    assert BusConfig.from_env().connect == ()
    assert BusConfig.from_env().config_file == str(file)
    assert bus_config(None, ["tcp/10.0.0.1:7447"], None, None).connect == ("tcp/10.0.0.1:7447",)

    # a custom prefix
    monkeypatch.setenv("OTHER_MODE", "router")
    assert BusConfig.from_env(prefix="OTHER_").mode == "router"


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"SWARMVLM_ZENOH_MODE": "server"}, "mode must be one of client, peer, router"),
        ({"SWARMVLM_ZENOH_CONNECT": "127.0.0.1:7447"}, "does not look like proto/host:port"),
        ({"SWARMVLM_ZENOH_LISTEN": "tcp/0.0.0.0"}, "does not look like proto/host:port"),
        ({"SWARMVLM_ZENOH_CONNECT": "tcp/host:70000"}, "above 65535"),
        ({"SWARMVLM_ZENOH_MULTICAST": "maybe"}, "MULTICAST must be 0 or 1"),
        ({"SWARMVLM_ZENOH_LEASE_MS": "2s"}, "LEASE_MS must be a whole number"),
        ({"SWARMVLM_ZENOH_LEASE_MS": "0"}, "lease_ms must be positive"),
        ({"SWARMVLM_ZENOH_CONFIG": "/nonexistent/z.json5"}, "does not exist"),
    ],
)
def test_from_env_rejects_bad_values(env: dict[str, str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BusConfig.from_env(environ=env)


def test_bus_config_validation() -> None:
    with pytest.raises(ValueError, match="a client needs a router"):
        BusConfig(connect=())
    with pytest.raises(ValueError, match="tuple of endpoints"):
        BusConfig(connect="tcp/127.0.0.1:7447")  # type: ignore[arg-type]
    assert BusConfig(mode="peer", connect=()).connect == ()
    assert BusConfig(connect=(), multicast=True).multicast


def test_router_never_dials_itself(monkeypatch: pytest.MonkeyPatch) -> None:
    """The clients' default connect endpoint is not a router's: it would dial itself."""
    seen: list[BusConfig] = []
    stop = threading.Event()
    stop.set()

    class FakeSession:
        def zid(self) -> str:
            return "fake"

        def close(self) -> None:
            pass

    def fake_open(cfg: BusConfig, name: str) -> FakeSession:
        seen.append(cfg)
        return FakeSession()

    monkeypatch.setattr(bus_session, "open_session", fake_open)  # run_router's
    run_router(BusConfig(), stop)
    run_router(BusConfig(connect=("tcp/10.0.0.5:7447",), listen=("tcp/0.0.0.0:7447",)), stop)
    assert seen[0].mode == "router"
    assert seen[0].listen == ("tcp/127.0.0.1:7447",) and seen[0].connect == ()
    assert seen[1].listen == ("tcp/0.0.0.0:7447",) and seen[1].connect == ("tcp/10.0.0.5:7447",)
