"""The vlm backend in 4-bit on a CUDA GPU, on the tiny random model of the CPU tests.

    PYTHONPATH=. python bench/gpu_vlm_check.py --site wheels/ [--quantization 4bit]

For a GPU machine with torch and CUDA but no internet and no package index: bitsandbytes (and
accelerate, which transformers needs for a 4-bit load) come from ``--site`` directories carried
in the working tree. A directory is put on ``sys.path`` as it is (a ``pip install --target DIR``
tree); the ``*.whl`` files in it are first unpacked into a temporary directory, which is put on
``sys.path`` instead (bitsandbytes ships native libraries, which cannot load from a zip).

It builds the tiny LLaVA of ``services/vlm_rag/backends/tiny_vlm.py`` (the same as
``tests/test_vlm_backend.py``), loads it through the ``vlm`` backend with ``quantization`` 4bit
on ``cuda``, checks that the decoder's linear layers are bitsandbytes ``Linear4bit`` and that
``describe()`` of a 640x480 frame returns a Scene, times the load and the describes, and prints
one JSON report on stdout. Exit status 0 when every check holds, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
import traceback
import zipfile
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def add_site(dirs: list[Path], scratch: Path) -> list[str]:
    """Put ``dirs`` (and their unpacked wheels) first on ``sys.path``; the entries added."""
    added: list[str] = []
    for d in dirs:
        if not d.is_dir():
            raise SystemExit(f"--site {d}: not a directory")
        wheels = sorted(d.glob("*.whl"))
        for wheel in wheels:
            target = scratch / wheel.stem
            with zipfile.ZipFile(wheel) as zf:
                zf.extractall(target)
            added.append(str(target))
        added.append(str(d.resolve()))
    sys.path[:0] = added
    return added


def check(args: argparse.Namespace, scratch: Path) -> dict[str, Any]:
    """Every check of the module docstring; the report (``ok`` says whether all held)."""
    import numpy as np
    import torch
    import transformers

    from services.vlm_rag.backends import vlm
    from services.vlm_rag.backends.tiny_vlm import build_tiny_vlm
    from services.vlm_rag.scene import Scene
    from shared.camera_model import CameraCalibration

    report: dict[str, Any] = {
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "cuda": torch.version.cuda,
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "quantization": args.quantization,
        "checks": {},
    }
    checks: dict[str, bool] = report["checks"]
    checks["cuda_available"] = torch.cuda.is_available()
    try:
        import bitsandbytes as bnb

        report["bitsandbytes"] = bnb.__version__
        checks["bitsandbytes_importable"] = True
    except ImportError as exc:
        report["bitsandbytes"] = f"not importable: {exc}"
        checks["bitsandbytes_importable"] = False
        bnb = None

    start = time.perf_counter()
    model_dir = build_tiny_vlm(scratch / "tiny-vlm")
    report["build_s"] = round(time.perf_counter() - start, 3)

    backend = vlm.build(
        CameraCalibration(),
        {
            "model": str(model_dir),
            "device": "cuda",
            "quantization": args.quantization,
            "dtype": args.dtype,
            "max_new_tokens": args.max_new_tokens,
        },
    )
    start = time.perf_counter()
    backend.load()
    report["load_s"] = round(time.perf_counter() - start, 3)
    report["device"] = str(backend.model.device)
    report["dtype"] = str(backend.dtype)

    linear = [n for n, m in backend.model.named_modules() if isinstance(m, torch.nn.Linear)]
    four_bit = (
        [n for n, m in backend.model.named_modules() if isinstance(m, bnb.nn.Linear4bit)]
        if bnb is not None
        else []
    )
    decoder = [n for n in linear if ".layers." in n and "language_model" in n]
    report["linear_layers"] = len(linear)
    report["linear4bit_layers"] = len(four_bit)
    report["not_4bit"] = sorted(set(linear) - set(four_bit))
    if args.quantization == "4bit":
        checks["decoder_linears_are_linear4bit"] = bool(decoder) and set(decoder) <= set(four_bit)
    report["memory_footprint_bytes"] = int(backend.model.get_memory_footprint())

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    times = []
    scene = None
    for _ in range(args.repeats):
        torch.cuda.synchronize()
        start = time.perf_counter()
        scene = backend.describe([frame])
        torch.cuda.synchronize()
        times.append(round(time.perf_counter() - start, 4))
    report["describe_s"] = times
    report["scene"] = scene.model_dump() if scene is not None else None
    checks["describe_returns_scene"] = isinstance(scene, Scene)
    known = backend.parse('<points coords="1 1 500 500">rack</points>', "There are none.", 640, 480)
    checks["parse_known_reply"] = (known.tall, known.short) == (1, 0)
    report["reply_sample"] = backend.generate(frame, "short")[:200]
    report["max_memory_allocated_bytes"] = int(torch.cuda.max_memory_allocated())
    backend.close()
    report["ok"] = all(checks.values())
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--site",
        type=Path,
        action="append",
        default=[],
        help="a directory with bitsandbytes/accelerate (installed tree or *.whl files); repeatable",
    )
    parser.add_argument("--quantization", default="4bit", choices=("4bit", "none", "auto"))
    parser.add_argument("--dtype", default="float16", choices=("auto", "float16", "bfloat16"))
    parser.add_argument("--max-new-tokens", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout, as PYTHONPATH=.
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="gpu-vlm-check-") as tmp:
        scratch = Path(tmp)
        report: dict[str, Any] = {"site": add_site(args.site, scratch)}
        logger.info("gpu_vlm_check: %s", vars(args))
        try:
            report.update(check(args, scratch))
        except Exception as exc:  # the report must say what failed, whatever it was
            report["ok"] = False
            report["error"] = f"{type(exc).__name__}: {exc}"
            report["traceback"] = traceback.format_exc()
    print(json.dumps(report, indent=2, default=str))
    sys.exit(0 if report.get("ok") else 1)


if __name__ == "__main__":
    main()
