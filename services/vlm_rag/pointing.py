"""Pointing replies of Molmo-family VLMs, parsed into pixel points; the prompts that ask for them.

    points = parse_points('<points coords="1 1 500 250 2 125 750">box</points>', 640, 480)
    # [PixelPoint(u=320.0, v=120.0, label='box'), PixelPoint(u=80.0, v=360.0, label='box')]

Formats understood (``width`` x ``height`` is the size of the image the model saw [px]; every
result is in pixels, origin top-left, v downward):

- **Molmo 2** (``allenai/Molmo2-*``, native in transformers 5.x): one tag per answer,
  ``<points coords="1 1 555 169 2 649 154" alt="boxes">boxes</points>`` (``<tracks ...>`` for
  video). ``coords`` holds groups separated by ``;`` (also tab, ``,`` or ``:``); each group is an
  image index (1-based; a timestamp for video) followed by ``point-id x y`` triples, with x and y
  scaled 0-1000 of the image's width and height (``x / 1000 * width``). This is the format of the
  Molmo2 model card's decoding regexes and of the Molmo2 technical report; transformers' own
  ``models/molmo2`` code contains no pointing decoder (the model just writes text).
- **Molmo 1** (``allenai/Molmo-7B-D-0924`` and siblings): ``<point x="61.5" y="40.6"
  alt="box">box</point>`` and ``<points x1="10.0" y1="20.0" x2="30.5" y2="40.5"
  alt="boxes">boxes</points>``, coordinates in percent (0-100) of width and height.
- **JSON fallback** (other VLMs told to answer in JSON), used only when no Molmo tag is present:
  a list of ``{"x": .., "y": ..}`` objects (also ``"u"/"v"``, ``"point": [x, y]`` or
  ``"point_2d": [x, y]``) or of ``[x, y]`` pairs, anywhere in the text (markdown fences are fine),
  or an object holding such a list under ``"points"``. A list whose coordinates all lie in
  [0, 1] is normalised (fractions of width and height); otherwise it is in pixels.

Text that matches none of these yields no points, never an exception; points outside the image
(or not finite) are dropped. With several images in one Molmo 2 answer, ``image`` picks one.

Pure: the standard library and numpy only (no torch, no transformers), so the remote backend,
the tests and the evaluation can use it without a model.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterable, Sequence
from typing import Any, Literal, NamedTuple

import numpy as np

logger = logging.getLogger(__name__)

PromptKind = Literal["tall", "short"]
PromptStyle = Literal["molmo", "json"]

# Molmo 2 coordinates are written in thousandths of the image's width and height
MOLMO2_SCALE = 1000.0
# Molmo 1 coordinates are written in percent of the image's width and height
MOLMO1_SCALE = 100.0

# an opening tag <point ...>, <points ...> or <tracks ...> with its attributes
_TAG = re.compile(r"<\s*(points?|tracks)\b([^<>]*?)/?\s*>", re.IGNORECASE)
# one attribute name="value" (single quotes accepted too)
_ATTR = re.compile(r"([A-Za-z_][\w-]*)\s*=\s*(?:\"([^\"]*)\"|'([^']*)')")
# the text a tag wraps, up to its closing tag (its label when alt is missing)
_INNER = re.compile(r"\s*([^<]*?)\s*<\s*/\s*(?:points?|tracks)\s*>", re.IGNORECASE)
# the separators between the image (or frame) groups of a Molmo 2 coords attribute
_GROUP_SEP = re.compile(r"[;\t,:]")
_NUMBER = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)$")
# Molmo 1 attribute names: x, y, x1, y1, ...
_XY_NAME = re.compile(r"^([xy])(\d*)$", re.IGNORECASE)


class PixelPoint(NamedTuple):
    """One point a model pointed at."""

    # horizontal image coordinate [px; origin top-left, to the right]
    u: float
    # vertical image coordinate [px; origin top-left, downward]
    v: float
    # what the model said it pointed at (its alt text or the tag's text); may be empty
    label: str = ""


# -- prompts ----------------------------------------------------------------------------------

_SUBJECT: dict[PromptKind, str] = {
    "tall": (
        "the tall obstacles, taller than a drone flying at 1 m: storage racks, shelves, "
        "pillars and columns"
    ),
    "short": ("the short obstacles on the floor, at most 0.5 m high: boxes, crates and pallets"),
}
_EXCLUDE: dict[PromptKind, str] = {
    "tall": "Do not point at the drone, the ground robot or the boxes on the floor.",
    "short": "Do not point at the drone, the ground robot, racks, shelves or pillars.",
}


def pointing_prompt(
    kind: PromptKind, style: PromptStyle = "molmo", width: int = 640, height: int = 480
) -> str:
    """The question that asks a VLM to point at the obstacles of one ``kind`` in a top-down
    warehouse frame. ``"molmo"`` uses the "Point to ..." phrasing Molmo models are trained on;
    ``"json"`` asks any other VLM for a JSON list of pixel coordinates (see the module docstring).
    """
    scene = "This is a top-down camera view of a warehouse floor."
    if style == "molmo":
        return f"{scene} Point to all {_SUBJECT[kind]}. {_EXCLUDE[kind]}"
    return (
        f"{scene} Find all {_SUBJECT[kind]}. {_EXCLUDE[kind]} Answer only with a JSON list of "
        f'objects {{"x": u, "y": v}}, the centre of each obstacle in pixels of this {width}x'
        f"{height} image (origin top-left, y downward); answer [] when there is none."
    )


# -- parsing ----------------------------------------------------------------------------------


def parse_points(
    text: object, width: float, height: float, image: int | None = None
) -> list[PixelPoint]:
    """The points in a model's reply ``text``, in pixels of a ``width`` x ``height`` image.

    Molmo 2 and Molmo 1 tags are read first (all of them, in order); the JSON fallback is tried
    only when the text has none. ``image`` keeps only that image's points (1-based, Molmo 2
    answers about several images); None keeps all. Never raises on bad text: junk gives [].
    """
    if not isinstance(text, str) or not text:
        return []
    if not (_finite_positive(width) and _finite_positive(height)):
        raise ValueError(f"image size must be positive, got {width} x {height}")
    try:
        points = _parse_tags(text, float(width), float(height), image)
        if points is None:
            points = _parse_json(text, float(width), float(height))
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:  # pragma: no cover
        logger.debug("unparseable pointing reply (%s): %.200r", exc, text)
        return []
    return points


def _finite_positive(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def _inside(u: float, v: float, width: float, height: float) -> bool:
    return math.isfinite(u) and math.isfinite(v) and 0.0 <= u <= width and 0.0 <= v <= height


def _parse_tags(
    text: str, width: float, height: float, image: int | None
) -> list[PixelPoint] | None:
    """Points of every Molmo tag in ``text``; None when there is no tag at all."""
    found_tag = False
    points: list[PixelPoint] = []
    for tag in _TAG.finditer(text):
        attrs = {m.group(1).lower(): m.group(2) or m.group(3) or "" for m in _ATTR.finditer(tag[2])}
        if "coords" not in attrs and not any(_XY_NAME.match(k) for k in attrs):
            continue
        found_tag = True
        label = attrs.get("alt", "").strip()
        if not label and not tag[0].rstrip().endswith("/>"):
            inner = _INNER.match(text, tag.end())
            label = inner.group(1).strip() if inner else ""
        if "coords" in attrs:
            points += _molmo2_coords(attrs["coords"], width, height, image, label)
        else:
            points += _molmo1_attrs(attrs, width, height, label)
    return points if found_tag else None


def _molmo2_coords(
    coords: str, width: float, height: float, image: int | None, label: str
) -> list[PixelPoint]:
    """``"1 1 555 169 2 649 154;2 1 ..."``: per group an image index, then ``id x y`` triples."""
    points: list[PixelPoint] = []
    for group in _GROUP_SEP.split(coords):
        tokens = group.split()
        if len(tokens) < 4 or not all(_NUMBER.match(t) for t in tokens):
            continue
        if image is not None and float(tokens[0]) != image:
            continue
        triples = tokens[1:]
        if len(triples) % 3:
            logger.debug("Molmo 2 coords group with a partial point: %r", group)
        for i in range(0, len(triples) - 2, 3):
            x, y = float(triples[i + 1]), float(triples[i + 2])
            if not (0.0 <= x <= MOLMO2_SCALE and 0.0 <= y <= MOLMO2_SCALE):
                continue
            u, v = x / MOLMO2_SCALE * width, y / MOLMO2_SCALE * height
            if _inside(u, v, width, height):
                points.append(PixelPoint(u, v, label))
    return points


def _molmo1_attrs(
    attrs: dict[str, str], width: float, height: float, label: str
) -> list[PixelPoint]:
    """``x="61.5" y="40.6"`` or ``x1=.. y1=.. x2=.. y2=..``, in percent of width and height."""
    xs: dict[str, str] = {}
    ys: dict[str, str] = {}
    for name, value in attrs.items():
        m = _XY_NAME.match(name)
        if m:
            (xs if m.group(1).lower() == "x" else ys)[m.group(2)] = value.strip()
    points: list[PixelPoint] = []
    for key in sorted(xs, key=lambda k: int(k) if k else 0):
        if key not in ys or not (_NUMBER.match(xs[key]) and _NUMBER.match(ys[key])):
            continue
        x, y = float(xs[key]), float(ys[key])
        if not (0.0 <= x <= MOLMO1_SCALE and 0.0 <= y <= MOLMO1_SCALE):
            continue
        u, v = x / MOLMO1_SCALE * width, y / MOLMO1_SCALE * height
        if _inside(u, v, width, height):
            points.append(PixelPoint(u, v, label))
    return points


def _parse_json(text: str, width: float, height: float) -> list[PixelPoint]:
    """The first JSON value in ``text`` that holds a list of points (see the module docstring)."""
    decoder = json.JSONDecoder()
    start = 0
    while (start := _next_open(text, start)) >= 0:
        try:
            value, end = decoder.raw_decode(text, start)
        except ValueError:
            start += 1
            continue
        if isinstance(value, dict):
            value = value.get("points")
        pairs = _json_pairs(value)
        if pairs is not None:
            return _scale_pairs(pairs, width, height)
        start = end  # a JSON value that holds no points: not searched inside
    return []


def _next_open(text: str, start: int) -> int:
    """The index of the next ``[`` or ``{`` at or after ``start``; -1 when there is none."""
    hits = [i for i in (text.find("[", start), text.find("{", start)) if i >= 0]
    return min(hits) if hits else -1


def _json_pairs(value: Any) -> list[tuple[float, float, str]] | None:
    """``(x, y, label)`` of each point in a JSON list; None unless it is a non-empty point list
    (an empty list ``[]`` is a valid answer meaning "none" and gives [])."""
    if not isinstance(value, list):
        return None
    if len(value) == 2 and all(_is_number(c) for c in value):
        value = [value]  # one bare [x, y]
    pairs: list[tuple[float, float, str]] = []
    for item in value:
        label = ""
        if isinstance(item, dict):
            label = str(item.get("label", item.get("alt", "")))
            if "x" in item and "y" in item:
                xy: Any = (item["x"], item["y"])
            elif "u" in item and "v" in item:
                xy = (item["u"], item["v"])
            else:
                xy = item.get("point", item.get("point_2d"))
        else:
            xy = item
        if isinstance(xy, list | tuple) and len(xy) == 2 and all(_is_number(c) for c in xy):
            pairs.append((float(xy[0]), float(xy[1]), label))
        else:
            return None
    return pairs


def _is_number(c: object) -> bool:
    return isinstance(c, int | float) and not isinstance(c, bool)


def _scale_pairs(
    pairs: Sequence[tuple[float, float, str]], width: float, height: float
) -> list[PixelPoint]:
    coords = np.array([(x, y) for x, y, _ in pairs], dtype=np.float64).reshape(-1, 2)
    normalised = (
        bool(len(coords))
        and bool(np.all(np.isfinite(coords)))
        and bool(np.all((coords >= 0.0) & (coords <= 1.0)))
    )
    if normalised:
        coords = coords * np.array([width, height])
    return [
        PixelPoint(float(u), float(v), label)
        for (u, v), (_, _, label) in zip(coords, pairs, strict=True)
        if _inside(float(u), float(v), width, height)
    ]


# -- helpers ----------------------------------------------------------------------------------


def dedupe(points: Iterable[PixelPoint], min_separation_px: float) -> list[PixelPoint]:
    """``points`` without those closer than ``min_separation_px`` [px] to an earlier one
    (a model that names one obstacle twice)."""
    kept: list[PixelPoint] = []
    for p in points:
        if all(math.hypot(p.u - q.u, p.v - q.v) >= min_separation_px for q in kept):
            kept.append(p)
    return kept


def to_molmo2(points: Iterable[tuple[float, float]], width: float, height: float, alt: str) -> str:
    """The Molmo 2 answer that points at ``points`` (u, v) [px] of one image: the inverse of
    :func:`parse_points` up to the 0-1000 rounding (for tests and fake servers)."""
    triples = " ".join(
        f"{i} {round(u / width * MOLMO2_SCALE):03d} {round(v / height * MOLMO2_SCALE):03d}"
        for i, (u, v) in enumerate(points, start=1)
    )
    if not triples:
        return "There are none."
    return f'<points coords="1 {triples}" alt="{alt}">{alt}</points>'
