"""Silence what the Bullet C library writes to standard output.

PyBullet prints its build time at import and ``b3Warning`` lines while loading
URDFs straight to file descriptor 1, which would corrupt ``--json`` output. The
context manager points fd 1 at /dev/null for the duration and restores it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator
from types import ModuleType


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    fd = 1  # the C library writes to the process's fd 1, whatever sys.stdout is now
    try:
        sys.stdout.flush()
    except (AttributeError, OSError, ValueError):
        pass
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        try:
            sys.stdout.flush()
        except (AttributeError, OSError, ValueError):
            pass
        _flush_c_stdio()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def _flush_c_stdio() -> None:
    """Flush the C library's stdio buffers, so buffered text lands in /dev/null."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def import_pybullet() -> ModuleType:
    with quiet_c_stdout():
        import pybullet

    module: ModuleType = pybullet
    return module
