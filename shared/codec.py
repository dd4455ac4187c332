"""Wire encoding: a message to bytes (compact UTF-8 JSON) and bytes back to a message of one
model, never raising: a payload that is not one (malformed, out of range, of an unknown
schema version) is dropped, counted by key expression and logged at most once per key every
few seconds, without its content.

    from shared.codec import Decoder, encode
    decode = Decoder(Pose, "swarmvlm/default/robot/1/pose")
    decode(encode(pose)) == pose

Every process decodes what it receives here, so a message is checked where it enters.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

from pydantic import BaseModel, ValidationError

logger = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

# drops of bad payloads, by key expression; read it through drop_counts()
DROPS: collections.Counter[str] = collections.Counter()
# at most one warning per key in this many seconds [s]
WARN_PERIOD_S = 5.0
# the largest payload a receiver parses, unless its model says otherwise [bytes]
DEFAULT_MAX_BYTES = 1_000_000
# how much of a failure's reason a warning shows [characters]
REASON_CHARS = 80

# the clock of the rate limit [s]; a test may replace it
_monotonic: Callable[[], float] = time.monotonic
_lock = threading.Lock()
# key -> (monotonic time of the last warning [s], drops since then)
_last_warning: dict[str, tuple[float, int]] = {}


def encode(msg: BaseModel) -> bytes:
    """The message as compact UTF-8 JSON."""
    return msg.model_dump_json().encode("utf-8")


def drop_counts() -> dict[str, int]:
    """A copy of the drop counts, by key expression."""
    with _lock:
        return dict(DROPS)


def _reason(exc: Exception) -> str:
    """A short account of why a payload was rejected, never the payload itself."""
    if isinstance(exc, ValidationError):
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        if errors:
            first = errors[0]
            loc = ".".join(str(part) for part in first["loc"]) or "<root>"
            text = f"{len(errors)} error(s), first {first['type']} at {loc}: {first['msg']}"
        else:
            text = f"invalid: {exc.title}"
    else:
        text = f"{type(exc).__name__}: {exc}"
    return text[:REASON_CHARS]


def _record_drop(key: str, model: str, exc: Exception) -> None:
    now = _monotonic()
    with _lock:
        DROPS[key] += 1
        last, since = _last_warning.get(key, (-float("inf"), 0))
        if now - last < WARN_PERIOD_S:
            _last_warning[key] = (last, since + 1)
            return
        _last_warning[key] = (now, 0)
        total = DROPS[key]
    logger.warning(
        "dropped a bad %s on %s (%d dropped on this key, %d since the last warning): %s",
        model,
        key,
        total,
        since,
        _reason(exc),
    )


class Decoder(Generic[M]):
    """Bytes to a message of one model, or ``None`` (counted and logged) when they are not one.

    Safe to call from a Zenoh callback thread: it never raises.
    """

    def __init__(self, model: type[M], key: str) -> None:
        self.model = model
        self.key = key
        # a payload larger than this is dropped unread (a model may allow more: MAX_BYTES)
        self.max_bytes = int(getattr(model, "MAX_BYTES", DEFAULT_MAX_BYTES))

    def __call__(self, payload: bytes) -> M | None:
        try:
            if len(payload) > self.max_bytes:
                raise ValueError(f"{len(payload)} bytes, above the limit of {self.max_bytes}")
            return self.model.model_validate_json(payload)
        except Exception as exc:  # a bad payload must never raise into the caller's thread
            _record_drop(self.key, self.model.__name__, exc)
            return None

    def __repr__(self) -> str:
        return f"Decoder({self.model.__name__}, {self.key!r})"
