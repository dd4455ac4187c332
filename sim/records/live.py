"""Live view: a run's record channels, streamed to Foxglove while the run goes on.

    swarmvlm sim --scenario case4 --live            # then open ws://127.0.0.1:8765 in Foxglove
    swarmvlm up --scenario case4 --live --live-port 8765

:class:`LiveView` starts a Foxglove WebSocket server (the Foxglove SDK) and offers the same
``write(topic, t_sim, message)`` as :class:`sim.records.record.RunRecorder`, on the same
channels with the same JSON schemas (``sim.records.record.CHANNELS``), so a live session and a
record show the same thing; camera frames go out on ``/camera/image`` as
``foxglove.CompressedImage``. Messages are stamped with sim time. :class:`Tee` hands each
message to a recorder and a live view alike.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from typing import Any, Protocol

logger = logging.getLogger(__name__)

CAMERA_TOPIC = "/camera/image"
DEFAULT_PORT = 8765
_NS_PER_S = 1_000_000_000


class RecordSink(Protocol):
    def write(self, topic: str, t_sim: float, message: Mapping[str, Any]) -> None: ...

    def close(self) -> None: ...


class LiveView:
    """A Foxglove WebSocket server carrying the record's channels and the camera.

    ``port`` 0 picks a free one (see :attr:`port`). Raises ``RuntimeError`` when the server
    cannot start (the port is taken, the SDK is missing)."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        try:
            import foxglove
            from foxglove.channels import CompressedImageChannel
        except ImportError:
            raise RuntimeError(
                "the live view needs the Foxglove SDK: pip install 'swarmvlm[live]'"
            ) from None
        from sim.records.record import CHANNELS

        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="swarmvlm", host=host, port=port, context=self._ctx
            )
        except Exception as exc:  # the SDK raises RuntimeError for a taken port, among others
            raise RuntimeError(f"cannot start the live view on {host}:{port}: {exc}") from exc
        self._channels = {
            topic: foxglove.Channel(topic, schema=dict(schema), context=self._ctx)
            for topic, schema in CHANNELS.items()
        }
        self._camera = CompressedImageChannel(CAMERA_TOPIC, context=self._ctx)
        self._closed = False
        logger.info("live view: open ws://%s:%d in Foxglove", host, self.port)

    @property
    def port(self) -> int:
        return int(self._server.port)

    def write(self, topic: str, t_sim: float, message: Mapping[str, Any]) -> None:
        """Send one message of a record channel, stamped ``t_sim`` [s]."""
        from sim.records.record import _to_jsonable

        if self._closed:
            return
        channel = self._channels.get(topic)
        if channel is None:
            raise ValueError(f"unknown topic {topic!r}")
        data = json.dumps(_to_jsonable(message), separators=(",", ":"), allow_nan=False)
        channel.log(data.encode("utf-8"), log_time=_ns(t_sim))

    def frame(self, t_sim: float, data: bytes, encoding: str) -> None:
        """Send one camera frame (JPEG or PNG bytes)."""
        from foxglove.messages import CompressedImage, Timestamp

        if self._closed:
            return
        ns = _ns(t_sim)
        stamp = Timestamp(sec=ns // _NS_PER_S, nsec=ns % _NS_PER_S)
        self._camera.log(
            CompressedImage(timestamp=stamp, frame_id="camera", data=data, format=encoding),
            log_time=ns,
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for channel in self._channels.values():
            channel.close()
        self._camera.close()
        self._server.stop()


def _ns(t_sim: float) -> int:
    return round(t_sim * _NS_PER_S) if math.isfinite(t_sim) and t_sim >= 0 else 0


class Tee:
    """One sink for a recorder and a live view (either may be None)."""

    def __init__(self, *sinks: RecordSink | None) -> None:
        self.sinks = [s for s in sinks if s is not None]

    def write(self, topic: str, t_sim: float, message: Mapping[str, Any]) -> None:
        for sink in self.sinks:
            sink.write(topic, t_sim, message)

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()
