"""The detector's network: a small CenterNet-style fully convolutional net, and its decoding.

    net = DetectorNet()
    out = net(torch.zeros(1, 3, 240, 320))      # (1, 5, 60, 80)
    dets = decode(out[0], score_threshold=0.4)  # [Detection(kind, score, u, v, height_m), ...]

Input: a frame averaged 2x2 to 320x240 (``downsample``), RGB scaled to [0, 1]; the net
appends two CoordConv channels (x and y in [-1, 1]) itself, so it knows where in the image it
looks (the parallax of a tall obstacle grows with its distance from the image centre).

Output: a grid of cells of 8x8 full-resolution pixels (60 x 80 cells for 640x480), 5 channels:

- 0, 1: heatmap logits of the centre of a tall / short obstacle's bounding volume, i.e. the
  pixel of ``(x, y, h/2)``;
- 2, 3: the sub-cell offset of that pixel [cells], in ``[0, 1)`` from the cell's corner;
- 4: the obstacle's height [m] divided by ``HEIGHT_SCALE``.

The floor position then follows from the camera model: the ray through the centre pixel meets
the plane ``z = h/2`` at ``(x, y)``. Backbone: stride-2 convolutions down to 1/16 of the full
resolution, two dilated convolutions and a 1/32 context branch added back, so the receptive
field (about 340 full-resolution pixels) covers the longest parallax smear of a tall obstacle;
then back up to 1/8 with the 1/8 features added (a U-Net step), so that two tall obstacles
standing side by side (centres 0.4 m apart, 2-3 cells) still give two peaks.
About 0.65 GFLOP a frame, 0.30 M parameters (1.2 MB of float32 weights).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from numpy.typing import NDArray
from torch import nn

logger = logging.getLogger(__name__)

# full-resolution pixels per output cell (each side) [px]
STRIDE_PX = 8
# height regression scale: the net predicts h / HEIGHT_SCALE [m]
HEIGHT_SCALE = 2.5
# kinds in heatmap channel order
KINDS: tuple[str, str] = ("tall", "short")


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class DetectorNet(nn.Module):
    """Frames (B, 3, 240, 320) in [0, 1] -> (B, 5, 60, 80) maps (module docstring)."""

    def __init__(self, width: int = 64) -> None:
        super().__init__()
        w = width
        self.stem = nn.Sequential(_conv(5, 16, 2), _conv(16, 32, 2), _conv(32, 32))
        self.down = _conv(32, w, 2)
        self.body = nn.Sequential(_conv(w, w), _conv(w, w, dilation=2))
        self.context = nn.Sequential(_conv(w, 96, 2), _conv(96, 96, dilation=2))
        self.lateral = nn.Conv2d(96, w, 1)
        self.fuse = _conv(w, w)
        self.reduce = nn.Conv2d(w, 32, 1)
        self.refine = _conv(32, 32)
        self.head = nn.Sequential(nn.Conv2d(32, 32, 1), nn.ReLU(inplace=True), nn.Conv2d(32, 5, 1))
        # heatmap prior: about 1 % of the cells hold a centre (CenterNet's bias init)
        last = self.head[-1]
        assert isinstance(last, nn.Conv2d) and last.bias is not None
        with torch.no_grad():
            last.bias[:2].fill_(-4.6)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)
        grid_y = ys.view(1, 1, h, 1).expand(b, 1, h, w)
        grid_x = xs.view(1, 1, 1, w).expand(b, 1, h, w)
        skip = self.stem(torch.cat([x, grid_x, grid_y], dim=1))
        f = self.body(self.down(skip))
        ctx = self.lateral(self.context(f))
        f = self.fuse(f + F.interpolate(ctx, size=f.shape[-2:], mode="nearest"))
        up = F.interpolate(self.reduce(f), size=skip.shape[-2:], mode="nearest")
        out: torch.Tensor = self.head(self.refine(skip + up))
        return out


@dataclass(frozen=True)
class Detection:
    """One decoded obstacle centre."""

    # "tall" or "short"
    kind: str
    # heatmap score [0-1]
    score: float
    # the centre of its bounding volume in the image [px; full resolution, origin top-left]
    u: float
    v: float
    # its height [m]
    height_m: float


# test-time augmentation modes of :func:`predict`
TTA_MODES: tuple[str, ...] = ("flip4", "none")
_FLIPS: tuple[tuple[int, ...], ...] = ((), (-1,), (-2,), (-1, -2))


def predict(net: DetectorNet, x: torch.Tensor, tta: str = "flip4") -> torch.Tensor:
    """The output maps (B, 5, H, W) of inputs ``x`` (B, 3, 240, 320).

    ``flip4`` also runs each input's three mirror images (the principal point is the image
    centre, so a mirrored frame is a frame of the mirrored world, as in training), all in one
    batch, and averages the four heatmaps' logits; offsets and heights come from the input as it
    is. ``none`` is one plain pass.
    """
    if tta == "none":
        out: torch.Tensor = net(x)
        return out
    if tta != "flip4":
        raise ValueError(f"tta must be one of {', '.join(TTA_MODES)}, got {tta!r}")
    b = x.shape[0]
    outs = net(torch.cat([x.flip(d) if d else x for d in _FLIPS]))
    heat = torch.stack(
        [outs[i * b : (i + 1) * b, :2].flip(d) if d else outs[:b, :2] for i, d in enumerate(_FLIPS)]
    ).mean(0)
    merged: torch.Tensor = outs[:b].clone()
    merged[:, :2] = heat
    return merged


def decode(
    out: torch.Tensor,
    score_threshold: float = 0.4,
    cross_kind_cells: float = 3.0,
) -> list[Detection]:
    """Detections of one output map ``out`` (5, H, W): local maxima (3x3) of each heatmap above
    ``score_threshold``; of a tall and a short peak within ``cross_kind_cells`` of each other only
    the stronger is kept (an obstacle is one kind)."""
    heat = torch.sigmoid(out[:2])
    peaks = heat == F.max_pool2d(heat[None], 3, 1, 1)[0]
    keep = (heat >= score_threshold) & peaks
    k, iy, ix = torch.nonzero(keep, as_tuple=True)
    if len(k) == 0:
        return []
    scores = heat[k, iy, ix]
    off = out[2:4, iy, ix]
    hgt = out[4, iy, ix] * HEIGHT_SCALE
    cand = []
    for i in torch.argsort(scores, descending=True).tolist():
        cand.append(
            (
                int(k[i]),
                float(scores[i]),
                (float(ix[i]) + float(off[0, i])) * STRIDE_PX,
                (float(iy[i]) + float(off[1, i])) * STRIDE_PX,
                float(hgt[i]),
                float(ix[i]),
                float(iy[i]),
            )
        )
    kept: list[tuple[int, float, float, float, float, float, float]] = []
    for c in cand:
        if any(
            c[0] != q[0] and (c[5] - q[5]) ** 2 + (c[6] - q[6]) ** 2 <= cross_kind_cells**2
            for q in kept
        ):
            continue
        kept.append(c)
    return [Detection(KINDS[c[0]], c[1], c[2], c[3], max(c[4], 0.05)) for c in kept]


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def downsample(frame: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A (H, W, 3) uint8 frame averaged over 2x2 blocks into (H/2, W/2, 3) uint8 (rounded)."""
    f = frame.astype(np.uint16)
    s = f[0::2, 0::2] + f[1::2, 0::2] + f[0::2, 1::2] + f[1::2, 1::2]
    out: NDArray[np.uint8] = ((s + 2) >> 2).astype(np.uint8)
    return out


def load_net(path: Path | str) -> tuple[DetectorNet, dict[str, object]]:
    """The network stored at ``path`` (eval mode) and its metadata."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    net = DetectorNet()
    net.load_state_dict(blob["state_dict"])
    net.eval()
    return net, dict(blob.get("meta", {}))
