"""RCOM core: server dispatch and error codes, the sync client, the registry (in-process)."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
from websockets.asyncio.client import connect

from leafprobe.errors import DeviceTimeoutError, PositionLostError, WorkspaceLimitError
from leafprobe.rcom import (
    InvalidParams,
    Method,
    RcomClient,
    RcomConnectionError,
    RcomInvalidParamsError,
    RcomMethodNotFoundError,
    RcomRemoteError,
    RcomServer,
    RcomTimeoutError,
    RegistryClient,
    RegistryServer,
    device_error_from,
)
from leafprobe.rcom._loop import parse_address


def _raw(address: str, frames: list, *, binary: bool = False) -> list:
    """Send raw frames on one connection, return the raw answers."""

    async def go() -> list:
        async with connect(f"ws://{address}", compression=None, proxy=None) as ws:
            out = []
            for f in frames:
                await ws.send(f.encode() if binary and isinstance(f, str) else f)
                out.append(await asyncio.wait_for(ws.recv(), 5))
            return out

    return asyncio.run(go())


@pytest.fixture()
def server():
    gate = threading.Event()

    def refuse(params: dict) -> None:
        raise InvalidParams("refused: x must be small", data={"type": "WorkspaceLimitError"})

    def lost(params: dict) -> None:
        raise PositionLostError("alarm 3: re-home")

    methods = [
        Method("echo", lambda p: p),
        Method("none", lambda p: None),
        Method("jpeg", lambda p: b"\xff\xd8\xff\xe0" + bytes(range(256)) * 4, binary=True),
        Method("refuse", refuse),
        Method("lost", lost),
        Method("boom", lambda p: 1 / 0),
        Method("slow", lambda p: time.sleep(float(p.get("s", 0.5))), timeout_s=lambda p: float(p.get("limit", 5))),
        Method("wait-gate", lambda p: gate.wait(5)),
        Method("side", lambda p: "side", exclusive=False),
    ]
    with RcomServer(methods, name="test") as srv:
        srv.gate = gate  # type: ignore[attr-defined]
        yield srv
        gate.set()


def test_result_echoes_id_and_method(server):
    (reply,) = _raw(server.address, [json.dumps({"id": "scanner", "method": "echo", "params": {"a": 1}})])
    assert json.loads(reply) == {"id": "scanner", "method": "echo", "result": {"a": 1}}
    (reply,) = _raw(server.address, [json.dumps({"id": "s", "method": "none"})])
    assert json.loads(reply) == {"id": "s", "method": "none"}  # no "result" key when null


@pytest.mark.parametrize(
    "frame, code",
    [
        ("{not json", -32700),
        ("[1, 2]", -32600),
        (json.dumps({"id": "a"}), -32000),
        (json.dumps({"id": "a", "method": 3}), -32600),
        (json.dumps({"id": "a", "method": "nope"}), -32601),
        (json.dumps({"id": "a", "method": "echo", "params": [1]}), -32602),
        (json.dumps({"id": "a", "method": "refuse"}), -32602),
        (json.dumps({"id": "a", "method": "lost"}), 2),
        (json.dumps({"id": "a", "method": "boom"}), -32607),
        (json.dumps({"id": "a", "method": "jpeg"}), -32600),  # binary method called as text
        (json.dumps({"id": "a", "method": "slow", "params": {"s": 0.5, "limit": 0.05}}), 4),
    ],
)
def test_error_codes(server, frame, code):
    (reply,) = _raw(server.address, [frame])
    err = json.loads(reply)["error"]
    assert err["code"] == code
    assert isinstance(err["message"], str) and err["message"]


def test_binary_call(server):
    (payload,) = _raw(server.address, [json.dumps({"id": "c", "method": "jpeg"})], binary=True)
    assert isinstance(payload, bytes) and payload.startswith(b"\xff\xd8")
    (err,) = _raw(server.address, [json.dumps({"id": "c", "method": "nope"})], binary=True)
    assert isinstance(err, str) and json.loads(err)["error"]["code"] == -32601


def test_client_calls_and_errors(server):
    with RcomClient(server.address, timeout_s=3) as c:
        assert c.call("echo", {"x": [1.5, 2]}) == {"x": [1.5, 2]}
        assert c.call("none") is None
        assert c.call_binary("jpeg")[:2] == b"\xff\xd8"
        with pytest.raises(RcomMethodNotFoundError):
            c.call("nope")
        with pytest.raises(RcomInvalidParamsError) as info:
            c.call("refuse")
        assert info.value.code == -32602
        assert isinstance(device_error_from(info.value), WorkspaceLimitError)
        with pytest.raises(RcomRemoteError) as info:
            c.call("lost")
        assert info.value.code == 2 and isinstance(device_error_from(info.value), PositionLostError)
        with pytest.raises(RcomRemoteError) as info:
            c.call("slow", {"s": 0.3, "limit": 0.05})
        assert isinstance(device_error_from(info.value), DeviceTimeoutError)


def test_client_timeout_then_recovers(server):
    with RcomClient(server.address, timeout_s=3) as c:
        t0 = time.perf_counter()
        with pytest.raises(RcomTimeoutError) as info:
            c.call("wait-gate", timeout_s=0.2)
        assert info.value.code == -32605 and time.perf_counter() - t0 < 2
        assert isinstance(info.value, TimeoutError)
        # a non-exclusive method is not queued behind the stuck device worker
        assert c.call("side", timeout_s=2) == "side"
        server.gate.set()
        assert c.call("echo", {"after": True}) == {"after": True}


def test_client_connection_errors():
    with RegistryServer(port=0) as reg:
        host, port = parse_address(reg.address)
    # nothing listens there any more
    with pytest.raises(RcomConnectionError):
        RcomClient(f"{host}:{port}", timeout_s=1).call("echo")
    with pytest.raises(ValueError):
        RcomClient()
    with pytest.raises(ValueError):
        parse_address("localhost")


def test_registry_wire_and_client():
    with RegistryServer(port=0) as reg:
        frames = [
            json.dumps({"request": "register", "topic": "cnc", "address": "192.168.1.20:45175"}),
            json.dumps({"request": "get", "topic": "cnc"}),
            json.dumps({"request": "get", "topic": "camera"}),
            json.dumps({"request": "unregister", "topic": "cnc"}),
            json.dumps({"request": "get", "topic": "cnc"}),
            json.dumps({"request": "list"}),
            json.dumps({"request": "register", "topic": "cnc", "address": "no-port"}),
            "garbage",
        ]
        replies = [json.loads(r) for r in _raw(reg.address, frames)]
        assert replies[0] == {"success": True}
        assert replies[1] == {"success": True, "topic": "cnc", "address": "192.168.1.20:45175"}
        assert replies[2] == {"success": True}
        assert replies[3] == {"success": True}
        assert replies[4] == {"success": True}
        assert replies[5] == {"success": False, "message": "Unknown request"}
        assert replies[6]["success"] is False and replies[7]["success"] is False

        rc = RegistryClient(reg.address)
        assert rc.get("gimbal") is None
        rc.register("gimbal", "127.0.0.1:5")
        assert rc.get("gimbal") == "127.0.0.1:5" and reg.topics == {"gimbal": "127.0.0.1:5"}
        rc.unregister("gimbal")
        assert rc.get("gimbal") is None


def test_client_by_topic_follows_reregistration(server):
    with RegistryServer(port=0) as reg:
        rc = RegistryClient(reg.address)
        with pytest.raises(RcomConnectionError, match="no node registered under topic 'test'"):
            RcomClient(topic="test", registry=reg.address, timeout_s=1).call("echo")
        rc.register("test", server.address)
        with RcomClient(topic="test", registry=reg.address, timeout_s=2) as c:
            assert c.call("echo", {"n": 1}) == {"n": 1}
            # the node restarts elsewhere: after the link drops the client looks the topic up again
            with RcomServer([Method("echo", lambda p: {"moved": True})], name="test2") as other:
                rc.register("test", other.address)
                server.stop()
                assert c.call("echo", {}) == {"moved": True}


def test_client_refuses_params_that_are_not_json(server):
    with RcomClient(server.address, timeout_s=3) as c:
        with pytest.raises(RcomInvalidParamsError):
            c.call("echo", {"x": float("nan")})
        assert c.call("echo", {"x": 1.0}) == {"x": 1.0}


def test_udp_discovery():
    from leafprobe.rcom._registry import discover_registry

    with RegistryServer(port=0, discovery=True) as reg:
        port = parse_address(reg.address)[1]
        assert discover_registry(timeout_s=3, port=port, target="127.0.0.1") == reg.address
    with pytest.raises(RcomTimeoutError, match="no RCOM registry answered"):
        discover_registry(timeout_s=0.3, port=port, target="127.0.0.1", retry_s=0.1)
