"""A client written only from the RCOM wire format (reference/robotics.md §6): plain ``websockets``
and ``json``, no leafprobe import. It finds the nodes through the registry and drives them.

(The nodes themselves are started as subprocesses by the ``robot_nodes`` fixture.)
"""

from __future__ import annotations

import asyncio
import json

import pytest
from websockets.asyncio.client import connect


async def _exchange(address: str, frames: list, *, binary: bool = False) -> list:
    async with connect(f"ws://{address}", compression=None, proxy=None, max_size=None) as ws:
        answers = []
        for frame in frames:
            text = frame if isinstance(frame, str) else json.dumps(frame)
            await ws.send(text.encode() if binary else text)
            answers.append(await asyncio.wait_for(ws.recv(), 20))
        return answers


def exchange(address: str, frames: list, *, binary: bool = False) -> list:
    return asyncio.run(_exchange(address, frames, binary=binary))


def lookup(registry: str, topic: str) -> str:
    (answer,) = exchange(registry, [{"request": "get", "topic": topic}])
    reply = json.loads(answer)
    assert reply["success"] is True and reply["topic"] == topic
    return reply["address"]


def call(address: str, method: str, params: dict | None = None, rid: str = "wire-test") -> dict:
    msg = {"id": rid, "method": method}
    if params is not None:
        msg["params"] = params
    (answer,) = exchange(address, [msg])
    return json.loads(answer)


def test_registry_by_wire(robot_nodes):
    registry = robot_nodes.registry
    assert json.loads(exchange(registry, [{"request": "get", "topic": "no-such-topic"}])[0]) == {"success": True}
    assert json.loads(exchange(registry, [{"request": "hello"}])[0])["success"] is False


def test_cnc_node_by_wire(robot_nodes):
    cnc = lookup(robot_nodes.registry, "cnc")
    assert call(cnc, "cnc-homing") == {"id": "wire-test", "method": "cnc-homing"}
    reply = call(cnc, "cnc-moveto", {"x": 0.30, "y": 0.40, "z": -0.01, "speed": 0.5}, rid="scanner")
    assert reply == {"id": "scanner", "method": "cnc-moveto"}
    reply = call(cnc, "cnc-get-position", rid="scanner")
    assert reply["id"] == "scanner" and reply["method"] == "cnc-get-position"
    assert reply["result"] == pytest.approx({"x": 0.30, "y": 0.40, "z": -0.01})
    assert call(cnc, "cnc-get-range")["result"] == [[0.0, 0.75], [0.0, 0.75], [-0.315, 0.0]]
    reply = call(cnc, "cnc-travel", {"path": [[0.3, 0.4, -0.01], [0.3, 0.4, -0.5]], "speed": 0.1})
    assert reply["error"]["code"] == -32602 and isinstance(reply["error"]["message"], str)
    assert call(cnc, "cnc-get-position")["result"] == pytest.approx({"x": 0.30, "y": 0.40, "z": -0.01})
    assert call(cnc, "cnc-fly")["error"]["code"] == -32601
    (answer,) = exchange(cnc, ["{this is not json"])
    assert json.loads(answer)["error"]["code"] == -32700
    # several requests on one connection, answered in order
    answers = exchange(cnc, [{"id": str(i), "method": "cnc-get-position"} for i in range(5)])
    assert [json.loads(a)["id"] for a in answers] == ["0", "1", "2", "3", "4"]


def test_gimbal_node_binary_jpeg_by_wire(robot_nodes):
    gimbal = lookup(robot_nodes.registry, "gimbal")
    assert "error" not in call(gimbal, "gimbal-moveto", {"pan": 30.0, "tilt": -25.0})
    assert call(gimbal, "gimbal-get-position")["result"] == pytest.approx({"pan": 30.0, "tilt": -25.0})
    assert call(gimbal, "gimbal-moveto", {"pan": 30.0, "tilt": 999.0})["error"]["code"] == -32602
    # binary call: the request as a binary frame, the JPEG back as a binary frame
    (jpeg,) = exchange(gimbal, [{"id": "cam", "method": "camera:grab-jpeg-binary"}], binary=True)
    assert isinstance(jpeg, bytes) and jpeg[:2] == b"\xff\xd8" and jpeg[-2:] == b"\xff\xd9"
    # ... and an error of a binary call comes back as a JSON text frame
    (err,) = exchange(gimbal, [{"id": "cam", "method": "camera:grab-jpeg-binary", "params": {"quality": 500}}],
                      binary=True)
    assert isinstance(err, str) and json.loads(err)["error"]["code"] == -32602
