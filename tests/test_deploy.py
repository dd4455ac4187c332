"""Static checks of the container deployment: docker-compose.yml, docker/*, .dockerignore.

No Docker engine runs here, so nothing is built or started: ``docker-compose config`` validates
the compose file (and resolves its anchors and variables), and every command, flag and
environment variable in it is checked against what the project really has: the sub-commands'
``--help``, the bus's environment fields (shared/bus/config.py), the command-line options'
``envvar`` and the perception service's settings (services/vlm_rag/settings.py).
"""

from __future__ import annotations

import ast
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKER = ROOT / "docker"
DOCKERFILES = sorted(DOCKER.glob("*.Dockerfile"))
# the command line of the environment running the tests (.venv/bin/swarmvlm under make test)
_SCRIPT = Path(sys.executable).parent / "swarmvlm"
SWARMVLM = [str(_SCRIPT)] if _SCRIPT.is_file() else [sys.executable, "-m", "swarmvlm.cli"]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
EXTRAS: dict[str, list[str]] = PYPROJECT["project"]["optional-dependencies"]
# the project's packages (where the code that reads the environment lives)
PACKAGES = ("shared", "agents", "sim", "services", "evaluation", "swarmvlm")
# variables that libraries the project uses read, not the project itself
THIRD_PARTY_ENV = {
    # huggingface_hub: the cache the vlm backend loads its model from (local files only)
    "HF_HOME",
    # huggingface_hub: never reach the hub (the embedder and the vlm backend set it by default)
    "HF_HUB_OFFLINE",
}
# the role each service plays: service -> (sub-command, Dockerfile of its image)
ROLES = {
    "perception": ("serve", "perception.Dockerfile"),
    "perception-gpu": ("serve", "perception-gpu.Dockerfile"),
    "bridge": ("perception-bridge", "perception.Dockerfile"),
    "world": ("world", "sim.Dockerfile"),
    "camera": ("camera", "sim.Dockerfile"),
    "drone": ("drone", "agents.Dockerfile"),
    "robot": ("robot", "agents.Dockerfile"),
}
# sub-commands that join the bus (the service does not)
BUS_COMMANDS = {"perception-bridge", "world", "camera", "drone", "robot"}


def _compose_env() -> dict[str, str]:
    """Our environment without the variables the compose file reads, so its defaults show."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("SWARMVLM_", "COMPOSE_"))}


def _docker_compose(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("the docker-compose binary is not installed (apt-get install docker-compose)")
    return subprocess.run(
        [exe, "-f", str(COMPOSE), *args],
        cwd=ROOT,
        env=_compose_env(),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


@pytest.fixture(scope="module")
def services() -> dict[str, dict[str, Any]]:
    """The compose file's services as ``docker-compose config`` resolves them."""
    r = _docker_compose("config")
    assert r.returncode == 0, r.stderr
    resolved: dict[str, Any] = yaml.safe_load(r.stdout)
    return dict(resolved["services"])


def _command(service: dict[str, Any]) -> list[str]:
    command = service.get("command")
    assert isinstance(command, list), f"command must be a list, got {command!r}"
    return [str(x) for x in command]


def _env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    assert isinstance(env, dict), env
    return {k: "" if v is None else str(v) for k, v in env.items()}


@pytest.fixture(scope="module")
def helps(services: dict[str, dict[str, Any]]) -> dict[str, subprocess.CompletedProcess[str]]:
    """``swarmvlm <sub> --help`` of every sub-command the compose file runs."""
    subs = sorted({_command(s)[1] for s in services.values() if _command(s)[0] == "swarmvlm"})

    def run(sub: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*SWARMVLM, sub, "--help"],
            env={**os.environ, "COLUMNS": "200", "TERM": "dumb", "NO_COLOR": "1"},
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(subs, pool.map(run, subs), strict=True))


# ------------------------------------------------------------------- the compose file
def test_compose_file_is_valid() -> None:
    """``docker-compose config -q`` accepts the file, with and without the gpu profile."""
    for args in (("config", "-q"), ("--profile", "gpu", "config", "-q")):
        r = _docker_compose(*args)
        assert r.returncode == 0, (args, r.stderr)


def test_compose_has_every_role(services: dict[str, dict[str, Any]]) -> None:
    assert set(services) == {"router", *ROLES}
    assert services["perception-gpu"].get("profiles") == ["gpu"]
    # everything but the GPU service starts with a plain `docker compose up`
    assert all(not s.get("profiles") for n, s in services.items() if n != "perception-gpu")


def test_commands_are_real_subcommands_with_real_flags(
    services: dict[str, dict[str, Any]], helps: dict[str, subprocess.CompletedProcess[str]]
) -> None:
    """Each service runs the sub-command of its role, and every flag it passes is in that
    sub-command's ``--help``."""
    for name, (sub, _) in ROLES.items():
        command = _command(services[name])
        assert command[:2] == ["swarmvlm", sub], (name, command)
        help_run = helps[sub]
        assert help_run.returncode == 0, (sub, help_run.stderr)
        for flag in (a.split("=", 1)[0] for a in command[2:] if a.startswith("--")):
            assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_run.stdout), (
                f"{name}: `swarmvlm {sub}` has no {flag}"
            )


@lru_cache(maxsize=1)
def _bus_env_names() -> set[str]:
    """``SWARMVLM_ZENOH_<FIELD>`` for each field that shared/bus/config.py reads from the
    environment (the names ``_env_fields`` asks its ``get`` for)."""
    from shared.bus import ENV_PREFIX

    tree = ast.parse((ROOT / "shared" / "bus" / "config.py").read_text())
    func = next(
        n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "_env_fields"
    )
    names = {
        call.args[0].value
        for call in ast.walk(func)
        if isinstance(call, ast.Call)
        and isinstance(call.func, ast.Name)
        and call.func.id == "get"
        and call.args
        and isinstance(call.args[0], ast.Constant)
        and isinstance(call.args[0].value, str)
    }
    assert {"MODE", "CONNECT", "LISTEN", "CONFIG", "MULTICAST", "LEASE_MS"} <= names, names
    return {ENV_PREFIX + n for n in names}


@lru_cache(maxsize=1)
def _cli_env_names() -> set[str]:
    """The ``envvar`` of every option of every sub-command (SWARMVLM_FLEET, SWARMVLM_TIMING...)."""
    import typer.main

    from swarmvlm.cli import app

    group: Any = typer.main.get_command(app)
    names: set[str] = set()
    for command in group.commands.values():
        for param in command.params:
            envvar = getattr(param, "envvar", None)
            if isinstance(envvar, str):
                names.add(envvar)
            elif envvar:
                names.update(envvar)
    return names


@lru_cache(maxsize=1)
def _settings_env_prefixes() -> tuple[str, set[str]]:
    """The perception service's settings: its nested delimiter and ``<prefix><FIELD>`` names."""
    from services.vlm_rag.settings import Settings

    prefix = str(Settings.model_config.get("env_prefix", ""))
    delimiter = str(Settings.model_config.get("env_nested_delimiter") or "")
    return delimiter, {(prefix + f).upper() for f in Settings.model_fields}


@lru_cache(maxsize=1)
def _named_in_source() -> set[str]:
    """``SWARMVLM_*`` names that the code spells out whole (``os.environ.get("SWARMVLM_...")``,
    or a constant such as the vlm backend's ``MODEL_ENV``)."""
    names: set[str] = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    if re.fullmatch(r"SWARMVLM_[A-Z0-9]+(?:_[A-Z0-9]+)*", node.value):
                        names.add(node.value)
    return names


def _project_reads(name: str) -> bool:
    delimiter, settings = _settings_env_prefixes()
    top = name.split(delimiter, 1)[0] if delimiter else name
    return (
        name in _bus_env_names()
        or name in _cli_env_names()
        or top in settings
        or name in _named_in_source()
        or name in THIRD_PARTY_ENV
    )


def test_environment_variables_are_read_by_the_project(
    services: dict[str, dict[str, Any]],
) -> None:
    """No variable in the compose file or the images is a typo the code never reads."""
    unread = {
        (name, var) for name, s in services.items() for var in _env(s) if not _project_reads(var)
    }
    for dockerfile in DOCKERFILES:
        for instruction, args in _instructions(dockerfile):
            if instruction == "ENV":
                for var in re.findall(r"(?:^|\s)(SWARMVLM_[A-Z0-9_]+)=", args):
                    if not _project_reads(var):
                        unread.add((dockerfile.name, var))
    assert not unread, sorted(unread)


def test_bus_clients_connect_to_the_router(services: dict[str, dict[str, Any]]) -> None:
    """Every bus process is a Zenoh client of tcp/router:7447 and starts once the router is
    healthy; the service itself is not on the bus."""
    for name, (sub, _) in ROLES.items():
        env = _env(services[name])
        depends = services[name].get("depends_on") or {}
        if sub not in BUS_COMMANDS:
            assert not any(v.startswith("SWARMVLM_ZENOH_") for v in env), name
            continue
        assert env.get("SWARMVLM_ZENOH_MODE") == "client", name
        assert env.get("SWARMVLM_ZENOH_CONNECT") == "tcp/router:7447", name
        assert env.get("SWARMVLM_ZENOH_LEASE_MS") == "2000", name
        assert env.get("SWARMVLM_ZENOH_MULTICAST") == "0", name
        assert depends.get("router", {}).get("condition") == "service_healthy", name
        # every process of the stack on the same fleet and timing
        assert env.get("SWARMVLM_FLEET") == "default", name
        assert env.get("SWARMVLM_TIMING") == "lockstep", name


def test_startup_is_gated_on_health(services: dict[str, dict[str, Any]]) -> None:
    """The router and the services have health checks; the bridge waits for the service."""
    for name in ("router", "perception", "perception-gpu"):
        test = services[name].get("healthcheck", {}).get("test")
        assert isinstance(test, list) and test[0] == "CMD", (name, test)
    assert "/readyz" in " ".join(services["perception"]["healthcheck"]["test"])
    assert "/readyz" in " ".join(services["perception-gpu"]["healthcheck"]["test"])
    # busybox wget: the eclipse/zenoh image is Alpine, with no curl and no Python
    assert services["router"]["healthcheck"]["test"][1] == "wget"
    bridge = services["bridge"]["depends_on"]
    assert bridge["perception"]["condition"] == "service_healthy"
    assert _env(services["bridge"])["SWARMVLM_PERCEPTION_URL"] == "http://perception:8080"
    # in lockstep the world waits for these four, then runs once
    world = _command(services["world"])
    assert world[world.index("--wait-for") + 1] == "drone,robot,camera,perception"
    assert int(world[world.index("--camera-hz") + 1]) > 0
    assert services["world"].get("restart") == "no"


def test_router_is_the_zenoh_of_the_python_package(services: dict[str, dict[str, Any]]) -> None:
    """The router image's tag is the eclipse-zenoh version installed here (and pinned)."""
    version = importlib.metadata.version("eclipse-zenoh")
    router = services["router"]
    assert router["image"] == f"eclipse/zenoh:{version}"
    assert f"eclipse-zenoh=={version}" in EXTRAS["agents"]
    command = [str(x) for x in router["command"]]
    config = command[command.index("-c") + 1]
    mounts = [str(v).split(":") for v in router.get("volumes", [])]
    inside = [(Path(host), Path(target)) for host, target, *_ in mounts]
    found = [
        host / Path(config).relative_to(target)
        for host, target in inside
        if Path(config).is_relative_to(target)
    ]
    assert found, f"{config} is not on a volume of the router"
    assert found[0].resolve() == (ROOT / "deploy" / "zenoh" / "router.json5").resolve()
    ports = {
        str(p.get("target") if isinstance(p, dict) else p.split(":")[-1].split("/")[0])
        for p in router["ports"]
    }
    assert {"7447", "8000"} <= ports, ports


def test_router_config_enables_the_rest_api() -> None:
    """The health check talks to the REST API on 8000, which router.json5 must switch on."""
    config = ROOT / "deploy" / "zenoh" / "router.json5"
    text = config.read_text()
    assert re.search(r"http_port\s*:\s*\"?8000\"?", text), "router.json5 has no REST on 8000"
    assert 'mode: "router"' in text or "mode: 'router'" in text or '"mode": "router"' in text


def test_gpu_service(services: dict[str, dict[str, Any]]) -> None:
    """perception-gpu: the VLM backend, one NVIDIA GPU reserved, the HF cache on a volume."""
    gpu = services["perception-gpu"]
    command = _command(gpu)
    assert command[command.index("--backend") + 1] == "vlm"
    devices = gpu["deploy"]["resources"]["reservations"]["devices"]
    assert any("gpu" in d.get("capabilities", []) for d in devices), devices
    hf_home = _env(gpu)["HF_HOME"]
    volumes = {str(v).split(":")[1]: str(v).split(":")[0] for v in gpu["volumes"]}
    assert hf_home in volumes, (hf_home, volumes)
    assert "/" not in volumes[hf_home], "the model cache must be a named volume"
    r = _docker_compose("config", "--volumes")
    assert r.returncode == 0 and volumes[hf_home] in r.stdout.split(), r.stdout


def test_perception_is_published_for_curl(services: dict[str, dict[str, Any]]) -> None:
    ports = [str(p) for p in services["perception"]["ports"]]
    assert any(p.split("/")[0].endswith(":8080") for p in ports), ports
    command = _command(services["perception"])
    assert command[command.index("--host") + 1] == "0.0.0.0"
    assert command[command.index("--port") + 1] == "8080"


def test_services_use_the_image_of_their_role(services: dict[str, dict[str, Any]]) -> None:
    for name, (_, dockerfile) in ROLES.items():
        build = services[name].get("build")
        assert build is not None, f"{name} has no build section"
        assert Path(build["dockerfile"]) == Path("docker") / dockerfile, (name, build)
        assert (ROOT / build["dockerfile"]).is_file()


# ------------------------------------------------------------------- the Dockerfiles
def _instructions(dockerfile: Path) -> list[tuple[str, str]]:
    """``(INSTRUCTION, arguments)`` of a Dockerfile, continuation lines joined, comments out."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in dockerfile.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line, pending = pending + line, ""
        instruction, _, args = line.partition(" ")
        out.append((instruction.upper(), args.strip()))
    return out


def _stages(dockerfile: Path) -> list[list[tuple[str, str]]]:
    stages: list[list[tuple[str, str]]] = []
    for instruction, args in _instructions(dockerfile):
        if instruction == "FROM":
            stages.append([])
        if stages:
            stages[-1].append((instruction, args))
    return stages


def _pip_extras(dockerfile: Path) -> list[str]:
    extras: list[str] = []
    for instruction, args in _instructions(dockerfile):
        if instruction == "RUN" and "pip install" in args:
            for group in re.findall(r"\.\[([^\]]+)\]", args):
                extras += [e.strip() for e in group.split(",")]
    return extras


def test_the_four_images_exist() -> None:
    names = {d.name for d in DOCKERFILES}
    assert names == {
        "agents.Dockerfile",
        "sim.Dockerfile",
        "perception.Dockerfile",
        "perception-gpu.Dockerfile",
    }


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_base_images_are_pinned(dockerfile: Path) -> None:
    """Every FROM names an exact tag (a version, never ``latest``) or an earlier stage."""
    stages: set[str] = set()
    for instruction, args in _instructions(dockerfile):
        if instruction != "FROM":
            continue
        words = [w for w in args.split() if not w.startswith("--")]
        image = words[0]
        if len(words) >= 3 and words[1].upper() == "AS":
            stages.add(words[2].lower())
        if image.lower() in stages:
            continue
        name, _, tag = image.partition("@")[0].rpartition(":")
        assert name and tag, f"{image}: no tag"
        assert tag != "latest" and re.search(r"\d+\.\d+", tag), f"{image}: not an exact tag"
    assert len(_stages(dockerfile)) >= 2, "multi-stage: a build stage and a runtime stage"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_images_run_as_a_user(dockerfile: Path) -> None:
    users = [args for instruction, args in _stages(dockerfile)[-1] if instruction == "USER"]
    assert users, "the final stage sets no USER"
    user = users[-1].split(":")[0]
    assert user not in ("root", "0"), users[-1]


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_images_install_real_extras(dockerfile: Path) -> None:
    extras = _pip_extras(dockerfile)
    assert extras, "no pip install .[extras]"
    assert set(extras) <= set(EXTRAS), set(extras) - set(EXTRAS)


def test_agents_image_is_lean() -> None:
    """The agents image installs the agents extra alone: no PyTorch, no PyBullet."""
    dockerfile = DOCKER / "agents.Dockerfile"
    assert _pip_extras(dockerfile) == ["agents"]
    requirements = [r for extra in _pip_extras(dockerfile) for r in EXTRAS[extra]]
    requirements += PYPROJECT["project"]["dependencies"]
    heavy = ("torch", "pybullet", "transformers", "faiss", "pymavlink")
    assert not [r for r in requirements if r.lower().startswith(heavy)], requirements
    runs = " ".join(args for instruction, args in _instructions(dockerfile) if instruction == "RUN")
    assert not any(word in runs for word in heavy), runs


def test_perception_image_takes_the_cpu_build_of_the_pinned_torch() -> None:
    torch_pin = next(r for r in EXTRAS["perception"] if r.startswith("torch=="))
    runs = [
        args
        for instruction, args in _instructions(DOCKER / "perception.Dockerfile")
        if instruction == "RUN"
    ]
    torch_runs = [r for r in runs if torch_pin in r.split()]
    assert torch_runs, f"no RUN installs {torch_pin}"
    assert "--index-url https://download.pytorch.org/whl/cpu" in torch_runs[0]
    # torch before the project, so the project's install finds it satisfied
    assert runs.index(torch_runs[0]) < next(i for i, r in enumerate(runs) if ".[perception]" in r)


def test_build_context_holds_what_the_images_copy() -> None:
    """.dockerignore keeps the context small (no .venv, .git, runs) yet passes every path a
    Dockerfile copies."""
    lines = [
        ln.strip()
        for ln in (ROOT / ".dockerignore").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    assert lines[0] == "*", "the context is an allow-list"
    allowed = {ln[1:].rstrip("/") for ln in lines if ln.startswith("!")}
    for dockerfile in DOCKERFILES:
        for instruction, args in _instructions(dockerfile):
            if instruction != "COPY" or "--from=" in args:
                continue
            sources = [w for w in args.split() if not w.startswith("--")][:-1]
            for source in sources:
                top = Path(source).parts[0]
                assert top in allowed, f"{dockerfile.name} copies {source}, .dockerignore drops it"
                assert (ROOT / source).exists(), f"{dockerfile.name}: {source} does not exist"
