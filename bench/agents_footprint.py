"""What the agents cost a board: the lean install's size on disk and each agent's resident memory.

    .venv/bin/python bench/agents_footprint.py [--venv PATH] [--scenario case4] [--keep DIR]

Without ``--venv`` it builds the install a board gets: a fresh virtual environment
(``python -m venv``) holding this checkout with the ``agents`` extra alone
(``pip install <checkout>[agents]``, not editable; the checkout's metadata and packages are
copied first so that the wheel build writes nothing into the working tree). Its installed size
is that of ``site-packages`` and ``bin``, counted as ``du`` does (allocated blocks, a hard link
once).

Then one run of the scenario in lockstep, to the end: a router
(``swarmvlm router --listen tcp/127.0.0.1:PORT``) and the world from this checkout's ``.venv``
(the lean one has no PyBullet), and the drone and robot agents from the lean venv, clients of
that router, each its own process. Every process's resident memory (``VmRSS`` in
``/proc/<pid>/status``) is sampled every 20 ms and its peak over the run reported, with the
kernel's own high-water mark (``VmHWM``) beside it for the agents.

Budgets: under 200 MB installed, under 80 MB resident per agent. MB here are 10^6 bytes.
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.nodes.launcher import Stack, StackSpec  # noqa: E402

# what a wheel of the project is built from
SOURCES = (
    "pyproject.toml",
    "README.md",
    "shared",
    "agents",
    "sim",
    "services",
    "evaluation",
    "swarmvlm",
)
# budgets [MB]
SIZE_TARGET_MB = 200.0
RSS_TARGET_MB = 80.0
# resident memory is sampled this often [s]
SAMPLE_PERIOD_S = 0.02
MB = 1e6


def build_lean_venv(
    dest: Path, env: dict[str, str] | None = None, timeout: float | None = None
) -> Path:
    """A fresh venv under ``dest`` with this checkout installed with the agents extra only
    (``tests/test_lean_install.py`` builds its venv with this too). The checkout's metadata and
    packages are copied first, so that the wheel build writes nothing into the working tree.
    Raises ``RuntimeError`` with the tool's output when ``venv`` or ``pip`` fails."""
    src = dest / "src"
    src.mkdir(parents=True)
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    venv = dest / "venv"
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", f"{src}[agents]"],
    ]
    for argv in steps:
        done = subprocess.run(
            argv, cwd=dest, env=env, capture_output=True, text=True, timeout=timeout, check=False
        )
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} failed:\n{done.stdout}\n{done.stderr}")
    return venv


def disk_usage(paths: list[Path]) -> tuple[int, dict[str, int]]:
    """Bytes allocated under ``paths`` (``du``: blocks, each inode once), and per top entry."""
    seen: set[tuple[int, int]] = set()
    per_entry: dict[str, int] = {}
    total = 0
    for base in paths:
        for entry in base.iterdir():
            size = 0
            stack = [entry]
            while stack:
                path = stack.pop()
                st = path.lstat()
                if (st.st_dev, st.st_ino) in seen:
                    continue
                seen.add((st.st_dev, st.st_ino))
                size += st.st_blocks * 512
                if path.is_dir() and not path.is_symlink():
                    stack.extend(path.iterdir())
            per_entry[f"{base.name}/{entry.name}"] = size
            total += size
    return total, per_entry


def site_packages(venv: Path) -> Path:
    found = sorted((venv / "lib").glob("python*/site-packages"))
    if not found:
        raise SystemExit(f"{venv}: no lib/python*/site-packages (not a virtual environment?)")
    return found[0]


def _status_kb(pid: int, field: str) -> int | None:
    """A ``kB`` field of ``/proc/<pid>/status`` (VmRSS, VmHWM), None once the process is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


class RssSampler:
    """The peak VmRSS of some processes, sampled on a thread until stopped [kB]."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.peak_kb = dict.fromkeys(pids, 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            for role, pid in self.pids.items():
                kb = _status_kb(pid, "VmRSS")
                if kb is not None and kb > self.peak_kb[role]:
                    self.peak_kb[role] = kb
            self._stop.wait(SAMPLE_PERIOD_S)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def run_once(venv: Path, scenario: str, log_dir: Path, timeout_s: float) -> dict[str, Any]:
    """One lockstep run with the agents from ``venv``: the outcome and the memory figures."""
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from shared.messages import RunOutcome

    main_cli = str(Path(sys.executable).parent / "swarmvlm")
    lean_cli = str(venv / "bin" / "swarmvlm")
    spec = StackSpec(scenario=scenario, timing="lockstep", log_dir=log_dir)
    common = ["--connect", "", "--timing", "lockstep", "--fleet", spec.fleet]
    result: dict[str, Any] = {"summary": None}
    with Stack(spec) as stack:
        common[1] = spec.endpoint
        stack.start("router", [main_cli, "router", "--listen", spec.endpoint])
        stack.start("world", [main_cli, "world", "--scenario", scenario, *common])
        stack.start("drone", [lean_cli, "drone", *common])
        stack.start("robot", [lean_cli, "robot", *common])
        pids = {role: proc.pid for role, proc in stack.procs.items()}
        wall0 = time.perf_counter()
        with RssSampler(pids) as sampler:
            with Bus(
                bus_config("client", [spec.endpoint], None, None), Keys(spec.fleet), "fp"
            ) as bus:
                outcome = bus.latest(bus.keys.outcome, RunOutcome)
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline:
                    msg = outcome.wait(timeout=0.2)
                    if msg is not None:
                        result["summary"] = dict(msg.summary)
                        break
                    if stack.procs["world"].poll() is not None:
                        break
            # the agents outlive the run: their high-water marks cover all of it
            result["hwm_kb"] = {r: _status_kb(pids[r], "VmHWM") for r in ("drone", "robot")}
        result["peak_kb"] = dict(sampler.peak_kb)
        result["stack_wall_s"] = time.perf_counter() - wall0
        result["agents_cmdline"] = {
            r: Path(f"/proc/{pids[r]}/cmdline").read_bytes().split(b"\0")[0].decode()
            for r in ("drone", "robot")
        }
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--venv", type=Path, help="an existing lean venv (default: build one)")
    ap.add_argument("--scenario", default="case4")
    ap.add_argument("--keep", type=Path, help="build the venv here and keep it (with the logs)")
    ap.add_argument("--timeout-s", type=float, default=600.0, help="the run's wall-time limit")
    args = ap.parse_args()
    os.environ.pop("PYTHONPATH", None)  # the agents run on the lean venv's packages alone

    with tempfile.TemporaryDirectory(prefix="swarmvlm-footprint-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.venv is not None:
            venv = args.venv.resolve()
            how = "given"
        else:
            t0 = time.perf_counter()
            venv = build_lean_venv(work)
            how = f"built in {time.perf_counter() - t0:.0f} s: pip install <checkout>[agents]"
        size, per_entry = disk_usage([site_packages(venv), venv / "bin"])
        run = run_once(venv, args.scenario, work / "logs", args.timeout_s)
        if run["summary"] is None:  # say why before the logs go with the temporary folder
            for log in sorted((work / "logs").glob("*.log")):
                tail = log.read_text(errors="replace").splitlines()[-5:]
                print(f"--- {log.name}\n" + "\n".join(tail), file=sys.stderr)

    s = run["summary"]
    peak = {r: kb * 1024 / MB for r, kb in run["peak_kb"].items()}
    hwm = {r: (kb or 0) * 1024 / MB for r, kb in run["hwm_kb"].items()}
    size_mb = size / MB

    def ok(value: float, target: float) -> str:
        return "yes" if value < target else "**no**"

    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print(f"lean venv: {venv} ({how})")
    for role, argv0 in run["agents_cmdline"].items():
        print(f"{role} agent ran as: {argv0}")
    print()
    print("| what | measured | target | within |")
    print("|---|---|---|---|")
    print(
        f"| lean install (agents extra), site-packages + bin | {size_mb:.1f} MB | "
        f"< {SIZE_TARGET_MB:.0f} MB | {ok(size_mb, SIZE_TARGET_MB)} |"
    )
    for role in ("drone", "robot"):
        print(
            f"| {role} agent, peak resident (VmRSS sampled; VmHWM) | {peak[role]:.1f} MB "
            f"(VmHWM {hwm[role]:.1f} MB) | < {RSS_TARGET_MB:.0f} MB | "
            f"{ok(max(peak[role], hwm[role]), RSS_TARGET_MB)} |"
        )
    print()
    print(
        f"context, not targets (main .venv): world peak resident {peak['world']:.1f} MB, "
        f"router (swarmvlm router) {peak['router']:.1f} MB"
    )
    biggest = sorted(per_entry.items(), key=lambda kv: -kv[1])[:6]
    print("largest entries: " + ", ".join(f"{k} {v / MB:.1f} MB" for k, v in biggest))
    if s is None:
        print(f"run: NO OUTCOME within {args.timeout_s:.0f} s (see the logs)")
        raise SystemExit(1)
    print(
        f"run: {s['scenario']}, lockstep, {'SUCCESS' if s['success'] else 'FAILURE'} "
        f"({s['reason']}), {s['sim_time_s']:.2f} s simulated in {s['wall_time_s']:.2f} s "
        f"(stack {run['stack_wall_s']:.1f} s with start-up)"
    )


if __name__ == "__main__":
    main()
