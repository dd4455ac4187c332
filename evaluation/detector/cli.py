"""Command-line entry points: train the detector, and measure perception on unseen frames.

    swarmvlm train-detector --frames 4800 --epochs 12 --out services/vlm_rag/weights/detector.pt
    swarmvlm perception-eval --frames-per-lighting 300 --backend detector --json
    swarmvlm perception-eval --set ood --frames-per-lighting 300

``train_detector`` renders frames of layout seeds >= 1_000_000 (cached under
``~/.cache/swarmvlm/detector``), trains, writes the weights atomically and scores them on
held-out frames of seeds below 1_000_000. ``perception_eval`` renders fresh frames of seeds
``seed_start ..`` (all below 1_000_000, so never seen in training) spread evenly over the six
families and both lightings, and runs each request through the real pipeline
(:class:`services.vlm_rag.pipeline.Perceiver`): a single frame of a ``case4`` layout is scored as
III, and a second request of two frames 1 s of sim time apart (the movers moving) as IV.

Every answer is scored strictly (docs/DESIGN.md, "Perception"; :mod:`evaluation.scoring`): right
only when confident and the true case, a fallback a miss whatever it names, confident-but-wrong
answers counted on their own. It reports, per lighting and overall, the three rates with their
95 % Wilson intervals, the confusion matrix with its fallback column and the backend's count
accuracy; then the same for the four fixed replicas (``case1`` .. ``case4``), rendered frame by
frame as the camera node renders them during a run, as a row set of their own. ``--set ood``
scores the out-of-distribution set of :mod:`evaluation.ood` instead, ``--set all`` both.

Both functions are typer-annotated; ``swarmvlm.cli.perception`` registers them. torch, pybullet
and the pipeline are imported inside the bodies so that ``swarmvlm --help`` stays fast.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
from pathlib import Path
from typing import Annotated, Any

import typer

from evaluation.seeds import HELD_OUT

logger = logging.getLogger(__name__)

CASES: tuple[str, ...] = ("I", "II", "III", "IV", "V", "VI")
# the families, in the order eval frames cycle through them
EVAL_FAMILIES: tuple[str, ...] = ("case1", "case2", "case3", "case4", "case5", "case6")
# the evaluation seeds stay below this (training uses it and above)
EVAL_SEED_LIMIT = 1_000_000
# the first held-out layout seed: reported figures start there
HELD_OUT_SEED0 = HELD_OUT.start
# sim time between the two frames of a motion request [s]
MOTION_GAP_S = 1.0
# a motion pair must show a mover shift at least this far [m] (it pauses near agents)
MOTION_MIN_SHIFT_M = 0.1
# placements tried for a motion pair [count]
MOTION_ATTEMPTS = 5
# the fixed replicas of the paper's figures, scored as a row set of their own
REPLICAS: tuple[str, ...] = ("case1", "case2", "case3", "case4")
# frames per replica and lighting, one per REPLICA_PERIOD_S of sim time from t = 0 [count]
REPLICA_SECONDS = 5
# the camera node's default frame period [s]
REPLICA_PERIOD_S = 1.0
SCORING_RULE = (
    "strict (docs/DESIGN.md, Perception): right = confident and the true case; "
    "a fallback is a miss whatever it names; confident-but-wrong counted on its own"
)
# the packaged weights
PACKAGED_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "detector.pt"


def train_detector(
    frames: Annotated[int, typer.Option("--frames", help="Training frames to render.")] = 4800,
    epochs: Annotated[int, typer.Option("--epochs", help="Passes over the frames.")] = 12,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Where to write the weights (.pt).")
    ] = PACKAGED_WEIGHTS,
    seed: Annotated[int, typer.Option("--seed", help="Torch/numpy seed of the run.")] = 0,
    seed_start: Annotated[
        int, typer.Option("--seed-start", help="First layout seed (>= 1000000).")
    ] = EVAL_SEED_LIMIT,
    workers: Annotated[
        int, typer.Option("--workers", help="Rendering processes (at most 2 here).")
    ] = 2,
    threads: Annotated[int, typer.Option("--threads", help="Torch threads for training.")] = 2,
    batch: Annotated[int, typer.Option("--batch", help="Frames per optimiser step.")] = 32,
    eval_frames: Annotated[
        int, typer.Option("--eval-frames", help="Held-out frames to score afterwards (0: none).")
    ] = 600,
) -> None:
    """Render training frames, train the detector network and write its weights."""
    from evaluation.detector.data import DataConfig, build_dataset
    from evaluation.detector.train import TrainConfig, evaluate_dataset, train
    from services.vlm_rag.detector.model import load_net

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if seed_start < EVAL_SEED_LIMIT:
        raise typer.BadParameter(
            f"--seed-start must be >= {EVAL_SEED_LIMIT}", param_hint="--seed-start"
        )
    cfg = TrainConfig(
        frames=frames,
        epochs=epochs,
        out=out,
        seed=seed,
        seed_start=seed_start,
        threads=threads,
        batch=batch,
    )
    logger.info("train-detector: %s", cfg)
    meta = train(cfg, workers=workers)
    typer.echo(json.dumps({k: meta[k] for k in ("frames", "render_s", "train_s", "final")}))
    if eval_frames > 0:
        held = build_dataset(DataConfig(frames=eval_frames, seed_start=0), workers=workers)
        net, _ = load_net(out)
        typer.echo(json.dumps(evaluate_dataset(net, held), indent=2))


# -- perception-eval --------------------------------------------------------------------------


def _eval_world(task: tuple[int, int, str]) -> dict[str, Any]:
    """One evaluation request (and for case4 a motion pair) of ``(index, seed, lighting)``."""
    import numpy as np

    from evaluation.detector.data import place_agents
    from sim.physics.world import World
    from sim.scenarios.generate import generate

    index, seed, lighting = task
    family = EVAL_FAMILIES[index % len(EVAL_FAMILIES)]
    rng = np.random.default_rng([seed, 11, 0 if lighting == "good" else 1])
    sc = generate(family, seed)
    out: dict[str, Any] = {"family": family, "seed": seed, "lighting": lighting}
    with World(sc) as world:
        world.set_appearance(seed)
        place_agents(world, rng)
        obs = world.current_obstacles()
        out["tall"] = sum(o.kind == "tall" for o in obs)
        out["short"] = len(obs) - out["tall"]
        out["frame"] = world.render(lighting, rng)
        if family == "case4":
            # a mover pauses near an agent and turns back at its path's ends: re-place the
            # agents until the pair shows it move (a pair that cannot is still scored)
            first = out["frame"]
            for _attempt in range(MOTION_ATTEMPTS):
                before = {n: xy.copy() for n, xy in world.mover_positions()}
                for _ in range(round(MOTION_GAP_S * world.cfg.control_hz)):
                    world.step_control()
                moved = max(float(np.hypot(*(xy - before[n]))) for n, xy in world.mover_positions())
                second = world.render(lighting, rng)
                if moved >= MOTION_MIN_SHIFT_M:
                    break
                place_agents(world, rng)
                first = world.render(lighting, rng)
            out["pair"] = [first, second]
            out["mover_shift_m"] = moved
    return out


def _jpeg_round_trip(frame: Any) -> Any:
    import io

    import numpy as np
    from PIL import Image

    from sim.physics.camera import encode_jpeg

    return np.asarray(Image.open(io.BytesIO(encode_jpeg(frame))).convert("RGB"))


def _true_case(family: str, motion: bool) -> str:
    """The case a request of a ``family`` layout shows: one frame of ``case4`` cannot show its
    motion, so it is III; the two-frame motion request is IV."""
    if family == "case4":
        return "IV" if motion else "III"
    return CASES[EVAL_FAMILIES.index(family)]


class _FramesDoneError(Exception):
    """Raised inside a replica's run once its frames are rendered."""


def _replica_frames(task: tuple[str, int]) -> dict[str, Any]:
    """Frames of the fixed replica ``name`` as the camera node renders them in a run: its
    agents flying and driving under the in-process runner, the default look, a frame per
    second of sim time (ticks 0, 1 s, ... up to ``seconds`` frames), each in both lightings
    with the camera node's noise generator (seeded by the tick)."""
    import numpy as np

    from sim.runner import Runner, active_params_for
    from sim.scenarios import load_scenario

    name, seconds = task
    sc = load_scenario(name)
    runner = Runner(sc, active_params_for(sc, None))
    world = runner.world
    every = round(world.cfg.control_hz * REPLICA_PERIOD_S)
    frames: dict[str, list[Any]] = {"good": [], "poor": []}
    times: list[float] = []
    step = world.step_control

    def step_and_render() -> None:
        if world.tick_count % every == 0:
            tick = world.tick_count
            for light, out in frames.items():
                out.append(world.render(light, np.random.default_rng(tick)))
            times.append(round(world.t, 3))
            if len(times) >= seconds:
                raise _FramesDoneError
        step()

    world.step_control = step_and_render  # type: ignore[method-assign]
    try:
        runner.run()
    except _FramesDoneError:
        pass
    finally:
        world.close()
    obs = sc.obstacles2d()
    tall = sum(o.kind == "tall" for o in obs)
    return {
        "name": name,
        "family": name,
        "times_s": times,
        "frames": frames,
        "tall": tall,
        "short": len(obs) - tall,
    }


def _replica_requests(res: dict[str, Any], light: str) -> list[tuple[list[Any], bool, str]]:
    """A replica's requests in one lighting: every frame alone and, for ``case4``, each pair of
    consecutive frames (1 s apart)."""
    frames = res["frames"][light]
    out = [([f], False, f"t={t:g}s") for f, t in zip(frames, res["times_s"], strict=True)]
    if res["family"] == "case4":
        for i in range(len(frames) - 1):
            t0, t1 = res["times_s"][i], res["times_s"][i + 1]
            out.append(([frames[i], frames[i + 1]], True, f"t={t0:g}s+{t1:g}s"))
    return out


def run_perception_eval(
    frames_per_lighting: int = 300,
    backend: str = "detector",
    seed_start: int = HELD_OUT_SEED0,
    workers: int = 2,
    progress: bool = True,
    encoding: str = "raw",
    replicas: bool = True,
    replica_seconds: int = REPLICA_SECONDS,
) -> dict[str, Any]:
    """Score the pipeline with ``backend`` on fresh frames; returns the report as a dict.

    ``encoding`` is what each frame goes through before it is perceived: ``raw`` (the pixels as
    rendered; a PNG upload decodes to exactly these), or ``jpeg`` (quality 90, what the camera
    process publishes on the bus and the bridge sends in the stack). Every answer is scored
    strictly (:mod:`evaluation.scoring`); the four replicas, when asked for, are a row set of
    their own (``report["replicas"]``), never mixed into the generated layouts' figures.
    """
    from tqdm import tqdm

    from evaluation.scoring import Scorecard
    from services.vlm_rag.pipeline import Perceiver

    n_seeds = math.ceil(frames_per_lighting / len(EVAL_FAMILIES)) * len(EVAL_FAMILIES)
    if seed_start < 0 or seed_start + n_seeds > EVAL_SEED_LIMIT:
        raise ValueError(
            f"evaluation seeds must lie in [0, {EVAL_SEED_LIMIT}) (training uses the rest); "
            f"got {seed_start} .. {seed_start + n_seeds - 1}"
        )
    if encoding not in ("raw", "jpeg"):
        raise ValueError(f"encoding must be raw or jpeg, got {encoding!r}")
    if replica_seconds < 2:
        raise ValueError(f"replica seconds must be at least 2, got {replica_seconds}")
    recode = _jpeg_round_trip if encoding == "jpeg" else None
    perceiver = Perceiver.create(backend=backend)
    tasks = [(i, seed_start + i, light) for light in ("good", "poor") for i in range(n_seeds)]
    card, replica_card = Scorecard(), Scorecard()

    def ask(frames: list[Any]) -> Any:
        return perceiver.perceive([recode(f) for f in frames] if recode else frames)

    def score(res: dict[str, Any]) -> None:
        requests = [([res["frame"]], False)]
        if "pair" in res:
            requests.append((res["pair"], True))
        for frames, motion in requests:
            detail = {
                "seed": res["seed"],
                "family": res["family"],
                "frames": len(frames),
                "true_counts": [res["tall"], res["short"]],
            }
            if motion:
                detail["mover_shift_m"] = round(res.get("mover_shift_m", 0.0), 3)
            counts = None if motion else (res["tall"], res["short"])
            truth = _true_case(res["family"], motion)
            card.add(res["lighting"], ask(frames), truth, counts, detail)

    def score_replica(res: dict[str, Any]) -> None:
        counts = (res["tall"], res["short"])
        for light in ("good", "poor"):
            for frames, motion, when in _replica_requests(res, light):
                detail = {"replica": res["name"], "frames": len(frames), "when": when}
                truth = _true_case(res["family"], motion)
                replica_card.add(light, ask(frames), truth, None if motion else counts, detail)

    replica_tasks = [(n, replica_seconds) for n in REPLICAS] if replicas else []
    bar = tqdm(
        total=len(tasks) + len(replica_tasks),
        desc="perception-eval",
        unit="layout",
        disable=not progress,
    )
    try:
        if workers > 1:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, 2)) as pool:
                for res in pool.imap(_eval_world, tasks, chunksize=2):
                    score(res)
                    bar.update(1)
                for res in pool.imap(_replica_frames, replica_tasks):
                    score_replica(res)
                    bar.update(1)
        else:
            for t in tasks:
                score(_eval_world(t))
                bar.update(1)
            for rt in replica_tasks:
                score_replica(_replica_frames(rt))
                bar.update(1)
    finally:
        bar.close()
        perceiver.close()
    figures = card.report()
    for r in figures["lighting"].values():
        # the keys callers of earlier reports read (now the strict accuracy)
        r["requests"], r["wilson95"] = r["n"], r["accuracy_ci"]
    report: dict[str, Any] = {
        "set": "generated",
        "scoring": SCORING_RULE,
        "backend": backend,
        "seed_start": seed_start,
        "frames_per_lighting": frames_per_lighting,
        "encoding": encoding,
        **figures,
    }
    if replicas:
        report["replicas"] = {
            "scenes": list(REPLICAS),
            "seconds": replica_seconds,
            **replica_card.report(),
        }
    return report


def format_report(report: dict[str, Any]) -> str:
    """The report as text: per lighting and overall, strict right / wrong / miss rates with
    their intervals and the confusion matrix; then the replicas and the OOD set if present."""
    from evaluation.scoring import format_figures

    lines = [f"scoring: {SCORING_RULE}"]
    sections = []
    if "lighting" in report:
        sections.append(
            (
                f"generated layouts: backend {report['backend']}, seeds from "
                f"{report['seed_start']}, frames {report['encoding']}",
                report,
            )
        )
    if "replicas" in report:
        sections.append(
            (f"replicas ({', '.join(report['replicas']['scenes'])})", report["replicas"])
        )
    if "ood" in report:
        sections.append((f"OOD set: seed {report['ood']['seed']}", report["ood"]))
    for title, part in sections:
        lines += ["", f"== {title}"]
        for light, r in part["lighting"].items():
            lines += [""] + format_figures(f"lighting {light}:", r)
        lines += [""] + format_figures("overall:", part["overall"])
    if len(sections) > 1:
        lines += ["", summary_table(report)]
    return "\n".join(lines)


def summary_table(report: dict[str, Any]) -> str:
    """A markdown table of the strict figures of every row set side by side."""

    def cell(r: dict[str, Any], rate: str, ci: str) -> str:
        if r[rate] is None:
            return "n/a"
        return f"{r[rate]:.3f} [{r[ci][0]:.3f}, {r[ci][1]:.3f}]"

    lines = [
        "| set | lighting | n | right | confident-but-wrong | miss |",
        "|---|---|---|---|---|---|",
    ]
    for key, name in (("", "generated"), ("replicas", "replicas"), ("ood", "OOD")):
        part = report if key == "" else report.get(key)
        if part is None or "lighting" not in part:
            continue
        rows = [*part["lighting"].items(), ("overall", part["overall"])]
        for light, r in rows:
            lines.append(
                f"| {name} | {light} | {r['n']} | {cell(r, 'accuracy', 'accuracy_ci')} | "
                f"{cell(r, 'wrong_rate', 'wrong_ci')} | {cell(r, 'miss_rate', 'miss_ci')} |"
            )
    return "\n".join(lines)


def _run_ood(
    frames_per_lighting: int, backend: str, seed: int | None, workers: int, encoding: str
) -> dict[str, Any]:
    """The out-of-distribution set's figures (``evaluation.ood``, imported only here: no
    training, tuning or model-selection path imports it)."""
    from evaluation.ood.run import run_ood_eval

    return run_ood_eval(
        frames_per_lighting=frames_per_lighting,
        backend=backend,
        seed=seed,
        workers=workers,
        encoding=encoding,
    )


def perception_eval(
    frames_per_lighting: Annotated[
        int,
        typer.Option(
            "--frames-per-lighting",
            help="Single frames per lighting (each case4 layout adds a motion pair); OOD: "
            "requests per lighting.",
        ),
    ] = 300,
    backend: Annotated[str, typer.Option("--backend", help="Perception backend.")] = "detector",
    seed_start: Annotated[
        int,
        typer.Option(
            "--seed-start", help="First layout seed (< 1000000; default: the held-out range)."
        ),
    ] = HELD_OUT_SEED0,
    workers: Annotated[int, typer.Option("--workers", help="Rendering processes (<= 2).")] = 2,
    encoding: Annotated[
        str,
        typer.Option(
            "--encoding",
            help="raw (as rendered; what a PNG carries) or jpeg (what the bus carries).",
        ),
    ] = "raw",
    which: Annotated[
        str,
        typer.Option(
            "--set",
            help="generated (generated layouts and the replicas), ood (the out-of-distribution "
            "set) or all (both, side by side).",
        ),
    ] = "generated",
    ood_seed: Annotated[
        int | None,
        typer.Option("--ood-seed", help="Seed of the out-of-distribution set (default: its own)."),
    ] = None,
    replicas: Annotated[
        bool, typer.Option("--replicas/--no-replicas", help="Score the four replica scenes.")
    ] = True,
    replica_seconds: Annotated[
        int, typer.Option("--replica-seconds", help="Frames per replica (one per second).")
    ] = REPLICA_SECONDS,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Strict case accuracy of the perception pipeline (right, confident-but-wrong, miss) on
    fresh frames of unseen seeds, per lighting; the replicas; the out-of-distribution set."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if which not in ("generated", "ood", "all"):
        raise typer.BadParameter("must be generated, ood or all", param_hint="--set")
    try:
        report: dict[str, Any] = {}
        if which in ("generated", "all"):
            report = run_perception_eval(
                frames_per_lighting,
                backend,
                seed_start,
                workers,
                encoding=encoding,
                replicas=replicas,
                replica_seconds=replica_seconds,
            )
        if which in ("ood", "all"):
            report["ood"] = _run_ood(frames_per_lighting, backend, ood_seed, workers, encoding)
            report.setdefault("scoring", SCORING_RULE)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(json.dumps(report, indent=2) if as_json else format_report(report))
