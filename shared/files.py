"""Writing a file so that no reader ever sees it half-written.

    atomic_write("runs/fig.png", lambda fh: fig.savefig(fh, format="png"))

The content goes to a temporary file in the target's own folder (so the rename never crosses a
file system), is flushed and fsynced, gets ``mode`` (mkstemp's files are 0600), and is renamed
over the target with ``os.replace``. If writing fails, the temporary file is removed and the old
target, if any, stays whole.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def atomic_write(
    path: str | os.PathLike[str], write: Callable[[BinaryIO], object], mode: int = 0o644
) -> Path:
    """Write ``path`` atomically: ``write(fh)`` fills a binary file object. Returns the path."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target
