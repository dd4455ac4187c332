"""Field types that bound what a message may carry: the impedance parameters inside their one
envelope (``shared.params``), and the sizes of a message's lists and free text.

    from shared.fields import bounded, inside_envelope
    class Answer(BaseModel):
        m: float = bounded("m")
        ...
        check = model_validator(mode="after")(inside_envelope)
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from shared.params import ENVELOPE, PARAM_BOUNDS

# Sizes of a message's parts, far above what the stack sends and far below what would cost a
# receiver real time: points of a path, lidar beams, obstacles, characters of free text.
MAX_POINTS = 4096
MAX_BEAMS = 4096
MAX_OBSTACLES = 256
MAX_TEXT = 256


def bounded(name: str) -> Any:
    """A required field inside ``shared.params.PARAM_BOUNDS[name]``: the one envelope of the
    impedance parameters, so a set outside it is a malformed payload, dropped on receipt."""
    b = PARAM_BOUNDS[name]
    if b.low_open:
        return Field(gt=b.low, le=b.high)
    return Field(ge=b.low, le=b.high)


def inside_envelope(msg: Any) -> Any:
    """A model validator: the message's (m, k, d, f_coeff) inside ``shared.params.ENVELOPE``."""
    why = ENVELOPE.violation(msg.m, msg.k, msg.d, msg.f_coeff)
    if why is not None:
        raise ValueError(f"params outside the envelope: {why}")
    return msg
