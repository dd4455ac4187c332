"""The deployment's Zenoh configs (deploy/zenoh/) over real Zenoh on loopback.

The secured router (router-tls.json5: TLS only, mutual TLS, access control) and the plain one
(router.json5) each run as the real ``swarmvlm router --zenoh-config FILE --listen ...``; the
clients are the project's :class:`~shared.bus.Bus` with client-tls.json5. The certificates (a
fleet CA, the router's, the agents', and one of another CA) are made with ``cryptography``
(tls_certs.py); the configs are copies of the deploy files with the placeholder paths replaced
by the real ones.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import pytest
import zenoh
from cryptography.hazmat.primitives import serialization
from pydantic import BaseModel
from tls_certs import Identity, Pki, _issue, _new_ca

from shared.bus import (
    Bus,
    BusConfig,
    BusError,
    Latest,
    MessageQueue,
    check_endpoint,
    zenoh_config,
)
from shared.keys import Keys
from shared.messages import DroneSetpoint, Pose, RobotCommand
from sim.nodes.launcher import free_port

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy" / "zenoh"
# where the deploy files expect the certificates; the tests replace these paths
PLACEHOLDER_DIR = "/etc/swarmvlm/certs/"
# every bounded wait for a message [s]
WAIT_S = 3.0
# how long a router process may take to listen [s]
START_S = 20.0
# the refused clients: few, short attempts
REFUSED: dict[str, Any] = {"connect_retries": 2, "retry_period_s": 0.1, "connect_timeout_ms": 500}
_fleets = itertools.count()

M = TypeVar("M", bound=BaseModel)


# --- certificates ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    folder = tmp_path_factory.mktemp("pki")
    fleet_ca = _new_ca("swarmvlm-test-ca")
    ca = folder / "ca.pem"
    ca.write_bytes(fleet_ca[1].public_bytes(serialization.Encoding.PEM))
    clients = {cn: _issue(fleet_ca, cn, folder, cn) for cn in ("drone-1", "robot-1", "world")}
    clients["rogue"] = _issue(_new_ca("another-ca"), "drone-1", folder, "rogue")
    return Pki(
        folder=folder,
        ca=ca,
        router=_issue(fleet_ca, "router", folder, "router", ("localhost", "127.0.0.1")),
        misnamed_router=_issue(fleet_ca, "router", folder, "misnamed", ("elsewhere.invalid",)),
        clients=clients,
    )


# --- configs ---------------------------------------------------------------------------------


def _fill(
    template: str, out: Path, files: dict[str, Path], edits: dict[str, str] | None = None
) -> Path:
    """A copy of deploy/zenoh/``template`` at ``out``, each placeholder path
    ``/etc/swarmvlm/certs/<name>`` replaced by ``files[name]`` and each of ``edits`` made."""
    text = (DEPLOY / template).read_text()
    for name, real in files.items():
        placeholder = json.dumps(PLACEHOLDER_DIR + name)
        assert placeholder in text, f"{template} no longer holds the placeholder {placeholder}"
        text = text.replace(placeholder, json.dumps(str(real)))
    for old, new in (edits or {}).items():
        assert old in text, f"{template} no longer holds {old!r}"
        text = text.replace(old, new)
    assert f'"{PLACEHOLDER_DIR}' not in text, f"{template}: a placeholder path is left"
    out.write_text(text)
    return out


def _router_file(pki: Pki, identity: Identity, out: Path) -> Path:
    files = {"ca.pem": pki.ca, "router.pem": identity.cert, "router-key.pem": identity.key}
    return _fill("router-tls.json5", out, files)


def _client_file(pki: Pki, who: str, out: Path, verify_name: bool = True) -> Path:
    identity = pki.clients[who]
    files = {"ca.pem": pki.ca, "client.pem": identity.cert, "client-key.pem": identity.key}
    edits = {} if verify_name else {"verify_name_on_connect: true": "verify_name_on_connect: false"}
    return _fill("client-tls.json5", out, files, edits)


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


# --- routers ---------------------------------------------------------------------------------


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM the process by its pid, SIGKILL it if it has not gone 10 s later."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10.0)


@contextmanager
def router_process(config: Path, listen: str, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``swarmvlm router --zenoh-config config --listen listen`` until the block ends; yields
    once the port accepts connections."""
    exe = Path(sys.executable).with_name("swarmvlm")
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [str(exe), "router", "--zenoh-config", str(config), "--listen", listen],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + START_S
        while True:
            assert proc.poll() is None, f"the router exited:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"the router did not listen:\n{log.read_text()}"
            try:
                with socket.create_connection(("127.0.0.1", _port(listen)), timeout=0.2):
                    break
            except OSError:
                time.sleep(0.05)
        yield proc
    finally:
        _stop(proc)


@dataclass(frozen=True)
class SecureRouter:
    """The secured router process and a client config for each identity."""

    endpoint: str
    log: Path
    clients: dict[str, Path]

    def client(self, who: str, **fields: Any) -> BusConfig:
        return BusConfig(connect=(self.endpoint,), config_file=str(self.clients[who]), **fields)


@pytest.fixture(scope="module")
def secure_router(pki: Pki) -> Iterator[SecureRouter]:
    """The real ``swarmvlm router`` with router-tls.json5, on a free loopback port."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = _router_file(pki, pki.router, pki.folder / "router-tls.json5")
    clients = {
        who: _client_file(pki, who, pki.folder / f"client-{who}.json5") for who in pki.clients
    }
    # no certificate at all: the fleet's CA to check the router, nothing to show it
    bare = pki.folder / "client-bare.json5"
    bare.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(pki.ca)}}}})
    )
    clients["none"] = bare
    log = pki.folder / "router-tls.log"
    with router_process(config, endpoint, log):
        yield SecureRouter(endpoint=endpoint, log=log, clients=clients)


@pytest.fixture
def keys() -> Keys:
    """A fleet of its own for each test."""
    return Keys(fleet=f"sec{os.getpid()}_{next(_fleets)}")


# --- messages --------------------------------------------------------------------------------


def _pose(n: int) -> Pose:
    return Pose(t=n / 48, tick=n, position=(n, 0.0, 1.0), velocity=(0, 0, 0), yaw=0.0)


def _setpoint(n: int) -> DroneSetpoint:
    return DroneSetpoint(t=n / 48, tick=n, position=(n, 0.0, 1.0), velocity=(0, 0, 0), yaw=0.0)


def _command(n: int) -> RobotCommand:
    return RobotCommand(
        t=n / 48,
        tick=n,
        v=0.1,
        omega=0.0,
        wheel_left=1.0,
        wheel_right=1.0,
        x_ref=(0.0, 0.0),
        delta=(0.0, 0.0),
        dx=(0.0, 0.0),
    )


def _until_latest(bus: Bus, key: str, latest: Latest[Pose], n: int) -> bool:
    """Publish ``_pose(n)`` every 50 ms until it is received (declarations propagate
    asynchronously: the first puts after a subscription may reach nobody)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        bus.publish(key, _pose(n))
        if latest.wait(lambda p: p.tick == n, timeout=0.05) is not None:
            return True
    return False


def _until_queued(
    bus: Bus, key: str, queue: MessageQueue[M], make: Callable[[int], M], n: int
) -> bool:
    """Publish ``make(n)`` every 50 ms until it comes out of ``queue``."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        bus.publish(key, make(n))
        got = queue.get(timeout=0.05)
        while got is not None:
            if getattr(got, "tick", None) == n:
                return True
            got = queue.get(timeout=0.0)
    return False


def _wait_matching(session: zenoh.Session, key: str) -> bool:
    """True once ``session`` knows of a subscriber on ``key`` (so its puts there leave it)."""
    probe = session.declare_publisher(key)
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if probe.matching_status:
                return True
            time.sleep(0.02)
        return False
    finally:
        probe.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub lacks "-> None"


def _get(conf: zenoh.Config, key: str) -> Any:
    return json.loads(conf.get_json(key))


# --- the tests -------------------------------------------------------------------------------


def test_check_endpoint_takes_tls_endpoints() -> None:
    for endpoint in (
        "tls/127.0.0.1:7447",
        "tls/localhost:7447",
        "tls/[::]:7447",
        "tls/router:7447",
    ):
        assert check_endpoint(endpoint) == endpoint
    assert BusConfig(connect=("tls/router:7447",)).connect == ("tls/router:7447",)
    assert BusConfig(mode="router", listen=("tls/[::]:7447",)).listen == ("tls/[::]:7447",)
    with pytest.raises(ValueError, match="does not look like proto/host:port"):
        check_endpoint("tls/router")


def test_deploy_configs_say_what_their_comments_say() -> None:
    """The three files load in zenoh 1.10, and the values the docs rely on are there."""
    plain = zenoh.Config.from_file(str(DEPLOY / "router.json5"))
    assert _get(plain, "mode") == "router"
    assert _get(plain, "listen/endpoints") == ["tcp/[::]:7447"]
    assert _get(plain, "scouting/multicast/enabled") is False
    assert _get(plain, "plugins/rest/http_port") == 8000

    secured = zenoh.Config.from_file(str(DEPLOY / "router-tls.json5"))
    assert _get(secured, "listen/endpoints") == ["tls/[::]:7447"]
    assert _get(secured, "transport/link/protocols") == ["tls"]
    assert _get(secured, "transport/link/tls/enable_mtls") is True
    assert _get(secured, "plugins") == {}
    acl = _get(secured, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    subjects = {subject["id"]: subject for subject in acl["subjects"]}
    granted = {
        (rule, subject)
        for policy in acl["policies"]
        for rule in policy["rules"]
        for subject in policy["subjects"]
    }
    assert rules["command-drone"]["key_exprs"] == [
        "swarmvlm/*/drone/*/setpoint",
        "swarmvlm/*/drone/*/plan",
    ]
    assert rules["command-robot"]["key_exprs"] == ["swarmvlm/*/robot/*/cmd"]
    assert subjects["drone-agent"]["cert_common_names"] == ["drone-1"]
    assert subjects["robot-agent"]["cert_common_names"] == ["robot-1"]
    assert {s for r, s in granted if r == "command-drone"} == {"drone-agent"}
    assert {s for r, s in granted if r == "command-robot"} == {"robot-agent"}
    # what any fleet member may put: every key the stack publishes but the vehicles' commands
    open_to_all = [
        zenoh.KeyExpr(key)
        for rule_id, rule in rules.items()
        if (rule_id, "fleet") in granted
        and "ingress" in rule.get("flows", ["ingress", "egress"])
        and "put" in rule["messages"]
        for key in rule["key_exprs"]
    ]
    sample = Keys(fleet="lab", drone_id="7", robot_id="3")
    for command in (sample.drone_setpoint, sample.drone_plan, sample.robot_cmd):
        assert not any(k.intersects(zenoh.KeyExpr(command)) for k in open_to_all), command
    state = (
        sample.drone_pose,
        sample.robot_pose,
        sample.robot_scan,
        sample.clock,
        sample.world_tick,
        sample.tall_map,
        sample.scenario,
        sample.outcome,
        sample.obstacles,
        sample.camera_frame,
        sample.camera_ack,
        sample.perception_ack,
        sample.params_active,
        sample.params_operator,
        sample.params_perception,
        sample.mission,
    )
    for key in state:
        assert any(k.includes(zenoh.KeyExpr(key)) for k in open_to_all), key

    client = zenoh.Config.from_file(str(DEPLOY / "client-tls.json5"))
    assert _get(client, "mode") == "client"
    assert _get(client, "connect/endpoints") == ["tls/router:7447"]
    assert _get(client, "transport/link/tls/enable_mtls") is True
    assert _get(client, "transport/link/tls/verify_name_on_connect") is True


def test_plain_router_config_runs_the_real_router(tmp_path: Path, keys: Keys) -> None:
    """router.json5 (REST plugin section included) is accepted by ``swarmvlm router``, whose
    zenoh-python runtime leaves the plugin section alone: clients meet through it."""
    config = DEPLOY / "router.json5"
    listen = f"tcp/127.0.0.1:{free_port()}"
    # what the router process builds from the file and its flags
    resolved = BusConfig(mode="router", connect=(), listen=(listen,), config_file=str(config))
    conf = zenoh_config(resolved)
    assert _get(conf, "listen/endpoints") == [listen]
    assert _get(conf, "plugins/rest/http_port") == 8000  # kept, for zenohd
    assert _get(conf, "plugins_loading/enabled") is False  # and never loaded here

    log = tmp_path / "router.log"
    with router_process(config, listen, log) as proc:
        client = BusConfig(connect=(listen,))
        with Bus(client, keys, "sub") as sub, Bus(client, keys, "pub") as pub:
            latest = sub.latest(keys.drone_pose, Pose)
            assert _until_latest(pub, keys.drone_pose, latest, 7), log.read_text()
            assert latest.get() == _pose(7)
        _stop(proc)
        assert proc.returncode == 0, log.read_text()


def test_fleet_certificates_exchange_messages(secure_router: SecureRouter, keys: Keys) -> None:
    with (
        Bus(secure_router.client("world"), keys, "world") as world,
        Bus(secure_router.client("drone-1"), keys, "drone") as drone,
    ):
        latest = world.latest(keys.drone_pose, Pose)
        assert _until_latest(drone, keys.drone_pose, latest, 3), secure_router.log.read_text()
        assert latest.get() == _pose(3)
        alive = world.alive()
        drone.token("drone")
        assert alive.wait_for({"drone/1"}, timeout=WAIT_S)


@pytest.mark.parametrize(
    "who",
    [
        "none",  # no client certificate
        "rogue",  # CN drone-1, but signed by another CA
        "tcp",  # plain TCP against the TLS listener
    ],
)
def test_clients_without_a_fleet_certificate_are_refused(
    secure_router: SecureRouter, keys: Keys, who: str
) -> None:
    if who == "tcp":
        cfg = BusConfig(connect=(f"tcp/127.0.0.1:{_port(secure_router.endpoint)}",), **REFUSED)
    else:
        cfg = secure_router.client(who, **REFUSED)
    t0 = time.monotonic()
    with pytest.raises(BusError, match="no Zenoh router answered"):
        with Bus(cfg, keys, who):
            pytest.fail(f"{who}: a session opened")
    assert time.monotonic() - t0 < 5.0
    # and the router still serves the fleet
    with Bus(secure_router.client("drone-1"), keys, "drone") as drone:
        assert not drone.closed


def test_client_checks_the_name_in_the_router_certificate(
    pki: Pki, tmp_path: Path, keys: Keys, router_thread: Callable[[BusConfig], Any]
) -> None:
    """A router whose certificate names another host is refused by verify_name_on_connect
    (and accepted with the check off: the name is what fails). This router runs in-process."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = _router_file(pki, pki.misnamed_router, tmp_path / "router.json5")
    with router_thread(
        BusConfig(mode="router", connect=(), listen=(endpoint,), config_file=str(config))
    ):
        strict = _client_file(pki, "drone-1", tmp_path / "strict.json5")
        lax = _client_file(pki, "drone-1", tmp_path / "lax.json5", verify_name=False)
        with pytest.raises(BusError, match="no Zenoh router answered"):
            with Bus(BusConfig(connect=(endpoint,), config_file=str(strict), **REFUSED), keys, "d"):
                pytest.fail("a session opened to a router of the wrong name")
        with Bus(BusConfig(connect=(endpoint,), config_file=str(lax)), keys, "lax") as bus:
            assert not bus.closed


def test_only_each_agent_commands_its_vehicle(secure_router: SecureRouter, keys: Keys) -> None:
    """drone-1's setpoints and robot-1's commands arrive; robot-1's setpoints and drone-1's
    robot commands are dropped by the router, while both keep getting their poses through."""
    with (
        Bus(secure_router.client("world"), keys, "world") as world,
        Bus(secure_router.client("drone-1"), keys, "drone") as drone,
        Bus(secure_router.client("robot-1"), keys, "robot") as robot,
    ):
        setpoints = world.queue(keys.drone_setpoint, DroneSetpoint)
        commands = world.queue(keys.robot_cmd, RobotCommand)
        drone_pose = world.latest(keys.drone_pose, Pose)
        robot_pose = world.latest(keys.robot_pose, Pose)

        # allowed: state from both, and each agent's own commands
        assert _until_latest(drone, keys.drone_pose, drone_pose, 1)
        assert _until_latest(robot, keys.robot_pose, robot_pose, 1)
        assert _until_queued(drone, keys.drone_setpoint, setpoints, _setpoint, 1)
        assert _until_queued(robot, keys.robot_cmd, commands, _command, 1)

        # the wrong agents' sessions know of the world's subscriptions, so their puts on
        # these keys do leave them: what stops them is the router
        assert _wait_matching(robot.session, keys.drone_setpoint)
        assert _wait_matching(drone.session, keys.robot_cmd)
        for n in range(100, 120):
            robot.publish(keys.drone_setpoint, _setpoint(n))
            drone.publish(keys.robot_cmd, _command(n))
            drone.publish(keys.drone_pose, _pose(n))
            robot.publish(keys.robot_pose, _pose(n))
            time.sleep(0.025)
        # the poses each sent after its forbidden puts arrived: the routes were open all along
        assert drone_pose.wait(lambda p: p.tick == 119, timeout=WAIT_S) is not None
        assert robot_pose.wait(lambda p: p.tick == 119, timeout=WAIT_S) is not None
        time.sleep(0.2)  # anything still in flight lands
        assert [m.tick for m in setpoints.drain() if (m.tick or 0) >= 100] == []
        assert [m.tick for m in commands.drain() if (m.tick or 0) >= 100] == []

        # and the right agents still command their vehicles
        assert _until_queued(drone, keys.drone_setpoint, setpoints, _setpoint, 200)
        assert _until_queued(robot, keys.robot_cmd, commands, _command, 200)
