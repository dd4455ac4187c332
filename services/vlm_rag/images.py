"""Image bytes to RGB arrays, refusing what is not a whole PNG or JPEG of a sane size.

    w, h = probe_image(data, "image/png", max_pixels=16_777_216)     # the header only
    frame = decode_image(data, "image/png", max_pixels=16_777_216)   # (H, W, 3) uint8

Every failure is an :class:`ImageError` with an HTTP status and a short code: 400 for bytes that
are not an image of the declared kind, or a truncated one; 413 for an image with more pixels than
allowed (checked from the header, before any pixel is decoded: a decompression bomb never
expands); 415 for a type other than PNG or JPEG. :func:`probe_image` reads the size the header
declares (PNG's IHDR, JPEG's SOF) without decoding a pixel, so the service refuses a frame of
the wrong size before it spends anything on it.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

SUPPORTED = {"image/png": "PNG", "image/jpeg": "JPEG", "image/jpg": "JPEG"}
_MAGIC = {"PNG": b"\x89PNG\r\n\x1a\n", "JPEG": b"\xff\xd8\xff"}


class ImageError(ValueError):
    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.code = code


def media_type(content_type: str | None) -> str:
    """The bare media type of a Content-Type header, lower case ("" if none)."""
    return (content_type or "").split(";")[0].strip().lower()


def _open(
    data: bytes, content_type: str | None, max_pixels: int, name: str
) -> tuple[Image.Image, str]:
    """The lazily opened image (its header read, no pixel decoded) and its format."""
    kind = media_type(content_type)
    if not data:
        raise ImageError(400, "empty_image", f"{name}: the image is empty")
    fmt = SUPPORTED.get(kind)
    if fmt is None:
        if kind not in ("", "application/octet-stream"):
            raise ImageError(
                415, "unsupported_media_type", f"{name}: {kind!r} is not image/png or image/jpeg"
            )
        fmt = next((f for f, magic in _MAGIC.items() if data.startswith(magic)), None)
        if fmt is None:
            raise ImageError(400, "not_an_image", f"{name}: the bytes are not a PNG or a JPEG")
    if not data.startswith(_MAGIC[fmt]):
        raise ImageError(400, "not_an_image", f"{name}: the bytes are not a {fmt} image")
    with _pil_errors(name, fmt):
        img: Image.Image = Image.open(io.BytesIO(data), formats=[fmt])
    w, h = img.size
    if w * h > max_pixels:
        raise ImageError(
            413,
            "too_many_pixels",
            f"{name}: {w}x{h} is {w * h} pixels, over the limit of {max_pixels}",
        )
    return img, fmt


@contextlib.contextmanager
def _pil_errors(name: str, fmt: str) -> Iterator[None]:
    """PIL's failures as the service's :class:`ImageError`s; a decompression bomb's warning
    counts as the error it warns of."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            yield
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ImageError(413, "too_many_pixels", f"{name}: {exc}") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ImageError(
            400, "bad_image", f"{name}: cannot decode the {fmt} image ({exc})"
        ) from None


def probe_image(
    data: bytes, content_type: str | None, max_pixels: int, name: str = "image"
) -> tuple[int, int]:
    """The ``(width, height)`` a PNG's or JPEG's header declares, no pixel decoded; the same
    :class:`ImageError` as :func:`decode_image` for what is not an image of a sane size."""
    img, _ = _open(data, content_type, max_pixels, name)
    size = img.size
    img.close()
    return size


def decode_image(
    data: bytes, content_type: str | None, max_pixels: int, name: str = "image"
) -> NDArray[np.uint8]:
    """The RGB pixels (H, W, 3) uint8 of a PNG or JPEG; :class:`ImageError` otherwise.

    ``content_type`` may be None or ``application/octet-stream`` (a multipart part sent without
    a type): the format is then told from the magic bytes.
    """
    img, fmt = _open(data, content_type, max_pixels, name)
    with _pil_errors(name, fmt):
        img.load()
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.asarray(img, dtype=np.uint8)
