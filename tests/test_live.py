"""The live view: a real Foxglove WebSocket server, read by a real WebSocket client on loopback.

What these tests prove: the server advertises every record channel with its JSON schema and
the camera as ``foxglove.CompressedImage``; a subscriber receives what ``write`` and ``frame``
send, stamped with sim time; a taken port is a clear error; ``swarmvlm sim --live`` streams a
run while it goes on.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from typing import Any

import pytest

pytest.importorskip("foxglove")
from websockets.sync.client import ClientConnection, connect  # noqa: E402

from sim.nodes.launcher import free_port  # noqa: E402
from sim.records.live import CAMERA_TOPIC, LiveView  # noqa: E402
from sim.records.record import CHANNELS  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"
WAIT_S = 10.0


def _advertised(ws: ClientConnection, topics: set[str]) -> dict[str, dict[str, Any]]:
    """Channel descriptions by topic, read until every topic in ``topics`` was advertised."""
    seen: dict[str, dict[str, Any]] = {}
    deadline = time.monotonic() + WAIT_S
    while not topics <= set(seen):
        assert time.monotonic() < deadline, f"not advertised: {topics - set(seen)}"
        msg = ws.recv(timeout=WAIT_S)
        if isinstance(msg, str):
            body = json.loads(msg)
            if body.get("op") == "advertise":
                for ch in body["channels"]:
                    seen[ch["topic"]] = ch
    return seen


def _message(ws: ClientConnection, sub_id: int, wait_s: float = WAIT_S) -> tuple[int, bytes]:
    """The next MessageData frame of subscription ``sub_id``: (log time [ns], payload);
    TimeoutError when none comes within ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no message of subscription {sub_id} within {wait_s} s")
        msg = ws.recv(timeout=left)
        if isinstance(msg, bytes) and msg[0] == 0x01:
            sid, stamp = struct.unpack_from("<IQ", msg, 1)
            if sid == sub_id:
                return stamp, msg[13:]


def test_channels_are_advertised_and_messages_arrive_stamped_with_sim_time() -> None:
    live = LiveView(port=0)
    try:
        with connect(f"ws://127.0.0.1:{live.port}", subprotocols=[SUBPROTOCOL]) as ws:
            channels = _advertised(ws, set(CHANNELS) | {CAMERA_TOPIC})
            pose = channels["/robot/pose"]
            assert pose["encoding"] == "json"
            assert json.loads(pose["schema"]) == CHANNELS["/robot/pose"]
            assert channels[CAMERA_TOPIC]["schemaName"] == "foxglove.CompressedImage"
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": 1, "channelId": pose["id"]},
                            {"id": 2, "channelId": channels[CAMERA_TOPIC]["id"]},
                        ],
                    }
                )
            )
            sent = {"position": [1.0, 2.0, 0.0], "yaw": 0.5, "velocity": [0.1, 0, 0], "speed": 0.1}
            deadline = time.monotonic() + WAIT_S
            got: tuple[int, bytes] | None = None
            while got is None:  # the subscription lands asynchronously: send until it is in
                assert time.monotonic() < deadline, "the subscription never landed"
                live.write("/robot/pose", 2.5, sent)
                try:
                    got = _message(ws, 1, wait_s=0.2)
                except TimeoutError:
                    continue
            stamp, payload = got
            assert stamp == 2_500_000_000
            assert json.loads(payload) == sent
            live.frame(3.0, b"\xff\xd8jpeg-bytes", "jpeg")
            stamp, payload = _message(ws, 2)
            assert stamp == 3_000_000_000
            assert b"jpeg-bytes" in payload
            with pytest.raises(ValueError, match="unknown topic"):
                live.write("/nope", 0.0, {})
    finally:
        live.close()
    live.close()  # idempotent


def test_a_taken_port_is_a_clear_error() -> None:
    live = LiveView(port=0)
    try:
        with pytest.raises(RuntimeError, match="cannot start the live view"):
            LiveView(port=live.port)
    finally:
        live.close()


def test_sim_live_streams_the_run_as_it_goes() -> None:
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarmvlm.cli",
            "sim",
            "--scenario",
            "case1",
            "--live",
            "--live-port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60.0
        ws: ClientConnection | None = None
        while ws is None:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "the live view never opened"
            try:
                ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
            except OSError:
                time.sleep(0.2)
        with ws:
            channels = _advertised(ws, {"/drone/pose"})
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": channels["/drone/pose"]["id"]}],
                    }
                )
            )
            stamps = [_message(ws, 7)[0] for _ in range(5)]
        # sim time goes forward, one control period (1/48 s) at a time
        assert stamps == sorted(stamps) and stamps[-1] > stamps[0]
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
