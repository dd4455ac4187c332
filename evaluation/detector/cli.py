"""Command-line entry points: train the detector, and measure perception on unseen frames.

    swarmvlm train-detector --frames 4800 --epochs 12 --out services/vlm_rag/weights/detector.pt
    swarmvlm perception-eval --frames-per-lighting 300 --backend detector --json

``train_detector`` renders frames of layout seeds >= 1_000_000 (cached under
``~/.cache/swarmvlm/detector``), trains, writes the weights atomically and scores them on
held-out frames of seeds below 1_000_000. ``perception_eval`` renders fresh frames of seeds
``seed_start ..`` (all below 1_000_000, so never seen in training) spread evenly over the six
families and both lightings, and runs each request through the real pipeline
(:class:`services.vlm_rag.pipeline.Perceiver`): a single frame of a ``case4`` layout is scored as
III, and a second request of two frames 1 s of sim time apart (the movers moving) as IV. It
prints, per lighting, the confusion matrix (rows the true case, columns the predicted one), the
case accuracy with its 95 % Wilson interval and the backend's own count accuracy.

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

logger = logging.getLogger(__name__)

CASES: tuple[str, ...] = ("I", "II", "III", "IV", "V", "VI")
# the families, in the order eval frames cycle through them
EVAL_FAMILIES: tuple[str, ...] = ("case1", "case2", "case3", "case4", "case5", "case6")
# the evaluation seeds stay below this (training uses it and above)
EVAL_SEED_LIMIT = 1_000_000
# sim time between the two frames of a motion request [s]
MOTION_GAP_S = 1.0
# a motion pair must show a mover shift at least this far [m] (it pauses near agents)
MOTION_MIN_SHIFT_M = 0.1
# placements tried for a motion pair [count]
MOTION_ATTEMPTS = 5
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


def _true_case(family: str, tall: int, short: int, motion: bool) -> str:
    if family == "case4":
        return "IV" if motion else "III"
    return CASES[EVAL_FAMILIES.index(family)]


def _wilson(k: int, n: int) -> tuple[float, float]:
    from evaluation.stats import wilson_interval

    return wilson_interval(k, n) if n else (math.nan, math.nan)


def run_perception_eval(
    frames_per_lighting: int = 300,
    backend: str = "detector",
    seed_start: int = 0,
    workers: int = 2,
    progress: bool = True,
    encoding: str = "raw",
) -> dict[str, Any]:
    """Score the pipeline with ``backend`` on fresh frames; returns the report as a dict.

    ``encoding`` is what each frame goes through before it is perceived: ``raw`` (the pixels as
    rendered; a PNG upload decodes to exactly these), or ``jpeg`` (quality 90, what the camera
    process publishes on the bus and the bridge sends in the stack).
    """
    from tqdm import tqdm

    from services.vlm_rag.pipeline import Perceiver

    n_seeds = math.ceil(frames_per_lighting / len(EVAL_FAMILIES)) * len(EVAL_FAMILIES)
    if seed_start < 0 or seed_start + n_seeds > EVAL_SEED_LIMIT:
        raise ValueError(
            f"evaluation seeds must lie in [0, {EVAL_SEED_LIMIT}) (training uses the rest); "
            f"got {seed_start} .. {seed_start + n_seeds - 1}"
        )
    if encoding not in ("raw", "jpeg"):
        raise ValueError(f"encoding must be raw or jpeg, got {encoding!r}")
    recode = _jpeg_round_trip if encoding == "jpeg" else None
    perceiver = Perceiver.create(backend=backend)
    tasks = [(i, seed_start + i, light) for light in ("good", "poor") for i in range(n_seeds)]
    report: dict[str, Any] = {
        "backend": backend,
        "seed_start": seed_start,
        "encoding": encoding,
        "lighting": {},
    }
    acc: dict[str, dict[str, Any]] = {
        light: {
            "confusion": [[0] * len(CASES) for _ in CASES],
            "requests": 0,
            "correct": 0,
            "count_ok": 0,
            "count_frames": 0,
            "model_ms": [],
            "errors": [],
        }
        for light in ("good", "poor")
    }

    def score(res: dict[str, Any]) -> None:
        a = acc[res["lighting"]]
        requests = [([res["frame"]], False)]
        if "pair" in res:
            requests.append((res["pair"], True))
        for frames, motion in requests:
            if recode is not None:
                frames = [recode(f) for f in frames]
            ans = perceiver.perceive(frames)
            truth = _true_case(res["family"], res["tall"], res["short"], motion)
            a["confusion"][CASES.index(truth)][CASES.index(ans.case_id)] += 1
            a["requests"] += 1
            a["correct"] += ans.case_id == truth
            a["model_ms"].append(ans.timings_ms.get("model", math.nan))
            if not motion:
                a["count_frames"] += 1
                ok = (ans.scene.tall, ans.scene.short) == (res["tall"], res["short"])
                a["count_ok"] += ok
            if ans.case_id != truth and len(a["errors"]) < 20:
                a["errors"].append(
                    {
                        "seed": res["seed"],
                        "family": res["family"],
                        "frames": len(frames),
                        "true": truth,
                        "predicted": ans.case_id,
                        "true_counts": [res["tall"], res["short"]],
                        "seen": [ans.scene.tall, ans.scene.short, ans.scene.moving],
                        "mover_shift_m": round(res.get("mover_shift_m", 0.0), 3),
                    }
                )

    bar = tqdm(total=len(tasks), desc="perception-eval", unit="layout", disable=not progress)
    if workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(workers, 2)) as pool:
            for res in pool.imap(_eval_world, tasks, chunksize=2):
                score(res)
                bar.update(1)
    else:
        for t in tasks:
            score(_eval_world(t))
            bar.update(1)
    bar.close()
    perceiver.close()
    import numpy as np

    for light, a in acc.items():
        lo, hi = _wilson(a["correct"], a["requests"])
        clo, chi = _wilson(a["count_ok"], a["count_frames"])
        report["lighting"][light] = {
            "requests": a["requests"],
            "accuracy": a["correct"] / max(a["requests"], 1),
            "wilson95": [lo, hi],
            "confusion": a["confusion"],
            "count_accuracy": a["count_ok"] / max(a["count_frames"], 1),
            "count_wilson95": [clo, chi],
            "count_frames": a["count_frames"],
            "model_ms_p50": float(np.nanmedian(a["model_ms"])) if a["model_ms"] else math.nan,
            "errors": a["errors"],
        }
    return report


def format_report(report: dict[str, Any]) -> str:
    """The report as text: per lighting, the confusion matrix and the accuracies."""
    lines = [
        f"perception-eval: backend {report['backend']}, seeds from {report['seed_start']}, "
        f"frames {report['encoding']}"
    ]
    for light, r in report["lighting"].items():
        lines.append("")
        lines.append(f"lighting {light}: {r['requests']} requests")
        lines.append("true \\ pred " + "".join(f"{c:>6}" for c in CASES))
        for c, row in zip(CASES, r["confusion"], strict=True):
            lines.append(f"{c:>11} " + "".join(f"{v:>6}" for v in row))
        lo, hi = r["wilson95"]
        lines.append(f"case accuracy  {r['accuracy']:.3f}  (95% Wilson {lo:.3f} - {hi:.3f})")
        clo, chi = r["count_wilson95"]
        lines.append(
            f"count accuracy {r['count_accuracy']:.3f}  (95% Wilson {clo:.3f} - {chi:.3f}, "
            f"{r['count_frames']} single frames; backend p50 {r['model_ms_p50']:.1f} ms)"
        )
    return "\n".join(lines)


def perception_eval(
    frames_per_lighting: Annotated[
        int, typer.Option("--frames-per-lighting", help="Frames per lighting condition.")
    ] = 300,
    backend: Annotated[str, typer.Option("--backend", help="Perception backend.")] = "detector",
    seed_start: Annotated[
        int, typer.Option("--seed-start", help="First layout seed (< 1000000).")
    ] = 0,
    workers: Annotated[int, typer.Option("--workers", help="Rendering processes (<= 2).")] = 2,
    encoding: Annotated[
        str,
        typer.Option(
            "--encoding",
            help="raw (as rendered; what a PNG carries) or jpeg (what the bus carries).",
        ),
    ] = "raw",
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Case accuracy of the perception pipeline on fresh frames of unseen seeds, per lighting."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        report = run_perception_eval(
            frames_per_lighting, backend, seed_start, workers, encoding=encoding
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(json.dumps(report, indent=2) if as_json else format_report(report))
