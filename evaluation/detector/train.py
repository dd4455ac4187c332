"""Training the detector on rendered frames, and scoring it on frames it never saw.

    from evaluation.detector.train import TrainConfig, train
    result = train(TrainConfig(frames=4800, epochs=12, out=Path("detector.pt")), workers=2)

Targets (CenterNet): per kind, a Gaussian (``sigma_cells``) on the 60 x 80 grid around the cell
holding the obstacle's bounding-volume centre pixel, 1 at that cell; the sub-cell offset of the
pixel and the obstacle's height at that cell. Loss: the penalty-reduced focal loss on the
heatmaps plus L1 on offsets and height at the centre cells. Augmentation: horizontal and
vertical flips (the principal point sits at the image centre, so a mirrored frame is a frame of
the mirrored world), brightness, contrast and colour jitter, sensor noise.

Deterministic-ish: one torch and numpy seed, single-process data pipeline; the result still
depends on the CPU's floating-point kernels. Weights are written atomically (a temp file in the
target folder, then ``os.replace``) as a ``state_dict`` plus plain metadata, loadable with
``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from evaluation.detector.data import (
    KIND_TALL,
    TRAIN_SEED_MIN,
    DataConfig,
    Dataset,
    build_dataset,
)
from services.vlm_rag.detector.model import (
    HEIGHT_SCALE,
    STRIDE_PX,
    DetectorNet,
    decode,
    predict,
)
from shared.files import atomic_write

logger = logging.getLogger(__name__)

GRID_H, GRID_W = 480 // STRIDE_PX, 640 // STRIDE_PX


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    # training frames rendered [count]
    frames: int = 4800
    # passes over the training frames [count]
    epochs: int = 12
    # frames per optimiser step [count]
    batch: int = 32
    # peak learning rate of the one-cycle schedule [-]
    lr: float = 3e-3
    # weight decay of AdamW [-]
    weight_decay: float = 1e-4
    # torch and numpy seed [-]
    seed: int = 0
    # first layout seed of the training frames; must be >= TRAIN_SEED_MIN [-]
    seed_start: int = TRAIN_SEED_MIN
    # frames rendered per world [count]
    frames_per_world: int = 4
    # Gaussian radius of a heatmap target [cells]
    sigma_cells: float = 1.2
    # weight of the offset and height L1 terms against the heatmap loss [-]
    reg_weight: float = 1.0
    # torch intra-op threads for training [count]
    threads: int = 2
    # where the weights go
    out: Path = field(default_factory=lambda: Path("services/vlm_rag/weights/detector.pt"))


def make_targets(labels: NDArray[np.float32], sigma: float) -> NDArray[np.float32]:
    """Targets (N, 6, GRID_H, GRID_W) of label rows (N, K, 8): heat tall, heat short, offset u,
    offset v, height / HEIGHT_SCALE, and a mask of the centre cells."""
    n = len(labels)
    t = np.zeros((n, 6, GRID_H, GRID_W), dtype=np.float32)
    gy, gx = np.mgrid[0:GRID_H, 0:GRID_W].astype(np.float32) + 0.5
    for i in range(n):
        for row in labels[i]:
            if row[0] < 0:
                continue
            k = int(row[0])
            cu, cv = row[1] / STRIDE_PX, row[2] / STRIDE_PX
            ix, iy = (
                int(np.clip(math.floor(cu), 0, GRID_W - 1)),
                int(np.clip(math.floor(cv), 0, GRID_H - 1)),
            )
            g = np.exp(-((gx - cu) ** 2 + (gy - cv) ** 2) / (2 * sigma**2))
            t[i, k] = np.maximum(t[i, k], g)
            t[i, k, iy, ix] = 1.0
            t[i, 2, iy, ix] = cu - ix
            t[i, 3, iy, ix] = cv - iy
            t[i, 4, iy, ix] = row[7] / HEIGHT_SCALE
            t[i, 5, iy, ix] = 1.0
    return t


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), normalised by the centres."""
    pred = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1.0).float()
    neg = 1.0 - pos
    pos_loss = torch.log(pred) * (1 - pred) ** 2 * pos
    neg_loss = torch.log(1 - pred) * pred**2 * (1 - target) ** 4 * neg
    n_pos = pos.sum().clamp(min=1.0)
    return -(pos_loss.sum() + neg_loss.sum()) / n_pos


def augment(
    x: torch.Tensor, t: torch.Tensor, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flips and photometric jitter of a batch: images (B, 3, 240, 320) in [0, 1], targets."""
    b = x.shape[0]
    if torch.rand(1, generator=gen).item() < 0.5:
        x, t = x.flip(-1), t.flip(-1).clone()
        m = t[:, 5] > 0
        t[:, 2] = torch.where(m, 1.0 - t[:, 2], t[:, 2])
    if torch.rand(1, generator=gen).item() < 0.5:
        x, t = x.flip(-2), t.flip(-2).clone()
        m = t[:, 5] > 0
        t[:, 3] = torch.where(m, 1.0 - t[:, 3], t[:, 3])
    gain = 0.7 + 0.6 * torch.rand(b, 1, 1, 1, generator=gen)
    cast = 1.0 + 0.1 * (torch.rand(b, 3, 1, 1, generator=gen) - 0.5)
    contrast = 0.7 + 0.5 * torch.rand(b, 1, 1, 1, generator=gen)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * contrast + mean) * gain * cast
    noise = 0.02 * torch.rand(b, 1, 1, 1, generator=gen)
    x = x + noise * torch.randn(x.shape, generator=gen)
    return x.clamp(0.0, 1.0), t


def to_input(images: NDArray[np.uint8]) -> torch.Tensor:
    """Half-resolution frames (B, 240, 320, 3) uint8 -> (B, 3, 240, 320) float in [0, 1]."""
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div_(255.0)


def train(
    cfg: TrainConfig,
    workers: int = 2,
    dataset: Dataset | None = None,
    progress: bool = True,
) -> dict[str, object]:
    """Render (or load) the training frames, train, write the weights; returns a summary."""
    from tqdm import tqdm

    if cfg.seed_start < TRAIN_SEED_MIN:
        raise ValueError(
            f"training seeds must be >= {TRAIN_SEED_MIN} (evaluation uses those below), "
            f"got seed_start={cfg.seed_start}"
        )
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    t0 = time.time()
    ds = dataset or build_dataset(
        DataConfig(
            frames=cfg.frames, seed_start=cfg.seed_start, frames_per_world=cfg.frames_per_world
        ),
        workers=workers,
        progress=progress,
    )
    t_data = time.time() - t0
    targets = torch.from_numpy(make_targets(ds.labels, cfg.sigma_cells))
    net = DetectorNet()
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(ds)
    steps_per_epoch = max(1, math.ceil(n / cfg.batch))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.15
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    net.train()
    bar = tqdm(
        total=cfg.epochs * steps_per_epoch, desc="training", unit="step", disable=not progress
    )
    last = {}
    for epoch in range(cfg.epochs):
        order = torch.randperm(n, generator=gen)
        for s in range(steps_per_epoch):
            idx = order[s * cfg.batch : (s + 1) * cfg.batch]
            x = to_input(ds.images[idx.numpy()])
            x, t = augment(x, targets[idx], gen)
            out = net(x)
            hm = focal_loss(out[:, :2], t[:, :2])
            mask = t[:, 5:6]
            n_c = mask.sum().clamp(min=1.0)
            reg = (torch.abs(out[:, 2:5] - t[:, 2:5]) * mask).sum() / n_c
            loss = hm + cfg.reg_weight * reg
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            last = {"loss": loss.item(), "heat": hm.item(), "reg": reg.item()}
            bar.set_postfix(epoch=epoch, **{k: f"{v:.3f}" for k, v in last.items()})
            bar.update(1)
    bar.close()
    t_train = time.time() - t0 - t_data
    meta = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "frames": n,
        "render_s": round(t_data, 1),
        "train_s": round(t_train, 1),
        "final": last,
    }
    save_weights(net, cfg.out, meta)
    logger.info("wrote %s (%d frames, train %.0f s)", cfg.out, n, t_train)
    return meta


def save_weights(net: DetectorNet, path: Path, meta: dict[str, object]) -> None:
    """Write ``{"state_dict", "meta"}`` to ``path`` atomically (temp file, then os.replace)."""
    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    atomic_write(path, lambda fh: torch.save({"state_dict": state, "meta": _plain(meta)}, fh))


def _plain(obj: object) -> object:
    """Only str/int/float/bool/None/list/dict survive ``weights_only`` loading."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, str | int | float | bool) or obj is None:
        return obj
    return str(obj)


def evaluate_dataset(
    net: DetectorNet,
    ds: Dataset,
    score_threshold: float = 0.4,
    match_m: float = 0.5,
    calibration: object | None = None,
    tta: str = "none",
) -> dict[str, dict[str, float]]:
    """Per lighting: per-kind precision and recall (a detection matches an unclaimed obstacle of
    its kind within ``match_m`` on the floor), exact count accuracy, mean floor error [m]."""
    from services.vlm_rag.motion import match
    from shared.camera_model import CameraCalibration

    cal = calibration if isinstance(calibration, CameraCalibration) else CameraCalibration()
    stats: dict[str, dict[str, float]] = {}
    with torch.inference_mode():
        outs = [predict(net, to_input(ds.images[i : i + 64]), tta) for i in range(0, len(ds), 64)]
    out_all = torch.cat(outs)
    for light, flag in (("good", 0), ("poor", 1)):
        sel = np.nonzero(ds.poor == flag)[0]
        tp = {"tall": 0, "short": 0}
        fp = {"tall": 0, "short": 0}
        fn = {"tall": 0, "short": 0}
        exact = 0
        errs: list[float] = []
        for i in sel:
            dets = decode(out_all[i], score_threshold)
            rows = ds.labels[i][ds.labels[i][:, 0] >= 0]
            ok = True
            for kind, code in (("tall", KIND_TALL), ("short", 1 - KIND_TALL)):
                d = [q for q in dets if q.kind == kind]
                gt = rows[rows[:, 0] == code]
                dxy = (
                    np.array([cal.pixel_to_floor([[q.u, q.v]], z=q.height_m / 2)[0] for q in d])
                    if d
                    else np.zeros((0, 2))
                )
                pairs = match(dxy, gt[:, 5:7], match_m)
                tp[kind] += len(pairs)
                fp[kind] += len(d) - len(pairs)
                fn[kind] += len(gt) - len(pairs)
                errs += [p[2] for p in pairs]
                ok = ok and len(d) == len(gt)
            exact += ok
        nsel = max(len(sel), 1)
        stats[light] = {
            "frames": float(len(sel)),
            "count_accuracy": exact / nsel,
            "floor_err_mean_m": float(np.mean(errs)) if errs else float("nan"),
            "floor_err_p95_m": float(np.percentile(errs, 95)) if errs else float("nan"),
        }
        for kind in ("tall", "short"):
            stats[light][f"{kind}_precision"] = tp[kind] / max(tp[kind] + fp[kind], 1)
            stats[light][f"{kind}_recall"] = tp[kind] / max(tp[kind] + fn[kind], 1)
    return stats
