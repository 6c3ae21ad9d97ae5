"""RCOM RPC server end-point: a method table served over WebSocket (librcom wire format).

Wire format (``reference/robotics.md`` §6.3): a request is a JSON text frame
``{"id": ..., "method": ..., "params": {...}}``; the answer echoes ``id`` and ``method`` and adds
``result`` (only when not null) or ``error`` ``{code, message}``. A request sent as a *binary*
frame is a binary call: the answer is a binary frame with the raw payload (a JPEG image) on
success, or a JSON text frame with the error.

Who may connect is decided at the opening handshake by an :class:`~leafprobe.rcom._auth.AccessPolicy`
(Origin check, token, connection cap); a frame larger than :data:`MAX_FRAME_BYTES` closes the
connection (WebSocket code 1009) before it is parsed; integers beyond 64 bits, ``NaN`` and nesting
deeper than :data:`~leafprobe.rcom._json.MAX_DEPTH` are answered with -32700.

Requests on one connection are answered in order; connections are served concurrently. Handlers
are ordinary (blocking) functions; *exclusive* handlers (the default: everything that touches the
device) run one at a time on a single worker thread, while non-exclusive ones (an e-stop, a
status read) run on a separate pool so they are never queued behind a long motion.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from leafprobe.errors import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    FirmwareError,
    LeafprobeError,
    PositionLostError,
    ProtocolError,
    WorkspaceLimitError,
)
from leafprobe.rcom._errors import (
    DEVICE_ERROR,
    DEVICE_LOST,
    DEVICE_TIMEOUT,
    INTERNAL_ERROR,
    INVALID_PARAMS,
    INVALID_REQUEST,
    METHOD_NOT_FOUND,
    NULL_METHOD,
    PARSE_ERROR,
    POSITION_LOST,
    RcomError,
)
from leafprobe.rcom._auth import AccessPolicy
from leafprobe.rcom._json import FrameError, loads_frame
from leafprobe.rcom._loop import LoopThread, close_server

logger = logging.getLogger(__name__)

__all__ = ["Method", "RcomServer", "InvalidParams", "Params"]

#: Largest frame accepted per message on a connection (a full-resolution Pi Camera 3 JPEG fits easily).
MAX_FRAME_BYTES = 16 * 1024 * 1024


class InvalidParams(RcomError, ValueError):
    """Raised by a handler to refuse its parameters (-32602) before doing anything.

    Parameters
    ----------
    message : str
        What is wrong with the parameters.
    data : object, optional
        Sent as the error's ``data``.
    """

    def __init__(self, message: str, *, data: Any = None) -> None:
        super().__init__(message, code=INVALID_PARAMS, data=data)


@dataclass(frozen=True)
class Method:
    """One entry of a server's method table.

    Parameters
    ----------
    name : str
        The RCOM method name (``"cnc-moveto"``).
    handler : callable
        ``handler(params: dict) -> result`` (JSON-serialisable, or ``bytes`` for a binary method).
        It raises :class:`InvalidParams` to refuse a request, a leafprobe error on failure.
    binary : bool
        The result is sent as a binary frame (a binary call).
    timeout_s : float or callable
        How long the node waits for the handler, seconds; a callable gets the params (e.g. a motion
        time estimate). On expiry the caller gets :data:`DEVICE_TIMEOUT`.
    exclusive : bool
        Run on the node's single device worker (serialised with the other exclusive methods).
    validate : callable, optional
        ``validate(params) -> None`` run on the event loop *before* the handler is queued, so a
        refused request (-32602) is answered at once even while the device is busy.
    """

    name: str
    handler: Callable[[dict], Any]
    binary: bool = False
    timeout_s: float | Callable[[dict], float] = 10.0
    exclusive: bool = True
    validate: Callable[[dict], None] | None = None


class Params:
    """Typed accessors for a request's ``params`` that raise :class:`InvalidParams` naming the key."""

    def __init__(self, method: str, params: Mapping[str, Any]) -> None:
        self.method = method
        self.params = params

    def has(self, key: str) -> bool:
        return key in self.params and self.params[key] is not None

    def number(self, key: str, *, default: float | None = None, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False) -> float:
        """A finite number; ``lo``/``hi`` bound it (``lo_open``: strictly above ``lo``)."""
        if not self.has(key):
            if default is None:
                raise InvalidParams(f"{self.method}: missing parameter '{key}'")
            return default
        v = self.params[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InvalidParams(f"{self.method}: parameter '{key}' must be a finite number, got {v!r}")
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise InvalidParams(f"{self.method}: parameter '{key}' = {v} must be {'>' if lo_open else '>='} {lo}")
        if hi is not None and v > hi:
            raise InvalidParams(f"{self.method}: parameter '{key}' = {v} must be <= {hi}")
        return v

    def integer(self, key: str, *, default: int | None = None, lo: int | None = None,
                hi: int | None = None) -> int:
        if not self.has(key):
            if default is None:
                raise InvalidParams(f"{self.method}: missing parameter '{key}'")
            return default
        v = self.params[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise InvalidParams(f"{self.method}: parameter '{key}' must be an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise InvalidParams(f"{self.method}: parameter '{key}' = {v} must be in [{lo}, {hi}]")
        return v

    def get(self, key: str, default: Any = None) -> Any:
        return self.params.get(key, default)


def error_payload(err: BaseException) -> dict:
    """The RCOM ``error`` object for an exception raised by a handler."""
    if isinstance(err, RcomError):
        out: dict[str, Any] = {"code": err.code, "message": str(err)}
        if err.data is not None:
            out["data"] = err.data
        return out
    name = type(err).__name__
    if isinstance(err, (WorkspaceLimitError, ProtocolError)):
        code = INVALID_PARAMS
    elif isinstance(err, PositionLostError):
        code = POSITION_LOST
    elif isinstance(err, DeviceNotConnectedError):
        code = DEVICE_LOST
    elif isinstance(err, DeviceTimeoutError):
        code = DEVICE_TIMEOUT
    elif isinstance(err, DeviceError):
        code = DEVICE_ERROR
    elif isinstance(err, LeafprobeError):
        code = DEVICE_ERROR
    else:
        code = INTERNAL_ERROR
    data: dict[str, Any] = {"type": name}
    if isinstance(err, FirmwareError) and err.code is not None:
        data["firmware_code"] = err.code
    message = str(err) if code != INTERNAL_ERROR else f"internal error: {name}: {err}"
    return {"code": code, "message": message, "data": data}


class RcomServer:
    """Serve a method table on ``ws://HOST:PORT`` in a background thread.

    Parameters
    ----------
    methods : iterable of Method
        The method table; names must be unique.
    host : str
        Interface to bind (``127.0.0.1`` unless told otherwise).
    port : int
        TCP port; 0 picks a free one (read :attr:`address` after :meth:`start`).
    name : str
        Name used in logs and thread names (the topic).
    policy : AccessPolicy
        Who may connect (default: no token, no browser origin, at most 32 connections).

    Examples
    --------
    >>> srv = RcomServer([Method("echo", lambda p: p)], name="demo")
    >>> address = srv.start()
    >>> address.startswith("127.0.0.1:")
    True
    >>> srv.stop()
    """

    def __init__(self, methods: Iterable[Method], *, host: str = "127.0.0.1", port: int = 0,
                 name: str = "rcom", policy: AccessPolicy | None = None) -> None:
        table: dict[str, Method] = {}
        for m in methods:
            if m.name in table:
                raise ValueError(f"method {m.name!r} is defined twice")
            table[m.name] = m
        self.methods = table
        self.host = host
        self.port = port
        self.name = name
        self.policy = policy or AccessPolicy()
        self._open_connections = 0
        self._loop: LoopThread | None = None
        self._server: Any = None
        self._device_pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._side_pool: concurrent.futures.ThreadPoolExecutor | None = None
        self.address: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> str:
        """Bind and start serving; returns the ``HOST:PORT`` address."""
        if self._loop is not None:
            assert self.address is not None
            return self.address
        from websockets.asyncio.server import serve

        self._device_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-device")
        self._side_pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix=f"{self.name}-side")
        self._loop = LoopThread(f"rcom-server-{self.name}")

        async def _bind() -> Any:
            return await serve(
                self._connection, self.host, self.port,
                compression=None, ping_interval=None, max_size=MAX_FRAME_BYTES,
                server_header=None, logger=logging.getLogger("websockets.server"),
                process_request=self._check_handshake,
            )

        try:
            self._server = self._loop.run(_bind(), timeout=10)
        except BaseException:
            self._loop.stop()
            self._loop = None
            raise
        sock = next(iter(self._server.sockets))
        host, port = sock.getsockname()[:2]
        self.port = port
        self.address = f"{host}:{port}"
        logger.info("%s: serving %d methods on ws://%s", self.name, len(self.methods), self.address)
        return self.address

    def stop(self) -> None:
        """Close every connection and stop serving (idempotent)."""
        if self._loop is None:
            return
        close_server(self._loop, self._server)
        self._loop = None
        for pool in (self._device_pool, self._side_pool):
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
        self._device_pool = self._side_pool = None

    def __enter__(self) -> "RcomServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ serving
    def _check_handshake(self, connection: Any, request: Any) -> Any:
        """websockets' ``process_request``: refuse a handshake the policy does not allow."""
        refusal = self.policy.refusal(request.headers, self._open_connections)
        if refusal is None:
            return None
        status, reason = refusal
        logger.warning("%s: refused a connection from %s (HTTP %d): %s", self.name, connection.remote_address,
                       status, reason)
        return connection.respond(status, reason + "\n")

    async def _connection(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        peer = ws.remote_address
        self._open_connections += 1
        logger.debug("%s: connection from %s", self.name, peer)
        try:
            async for frame in ws:
                binary = isinstance(frame, (bytes, bytearray, memoryview))
                try:
                    reply = await self._dispatch(bytes(frame) if binary else frame, binary)
                except Exception as err:  # noqa: BLE001 - never drop a connection over one request
                    logger.exception("%s: request failed", self.name)
                    reply = _dumps({"error": {"code": INTERNAL_ERROR, "message": f"internal error: {err}"}})
                await ws.send(reply)
        except ConnectionClosed as err:
            if any(frame is not None and frame.code == 1009 for frame in (err.rcvd, err.sent)):
                logger.warning("%s: closed the connection from %s: a message exceeded %d bytes", self.name, peer,
                               MAX_FRAME_BYTES)
        finally:
            self._open_connections -= 1
            logger.debug("%s: connection from %s closed", self.name, peer)

    async def _dispatch(self, frame: str | bytes, binary: bool) -> str | bytes:
        try:
            request = loads_frame(frame)
        except FrameError as err:
            return _dumps({"error": {"code": PARSE_ERROR, "message": f"parse error: {err}"}})
        if not isinstance(request, dict):
            return _dumps({"error": {"code": INVALID_REQUEST, "message": "a request must be a JSON object"}})
        rid = request.get("id")
        method_name = request.get("method")
        head: dict[str, Any] = {}
        if rid is not None:
            head["id"] = rid
        if method_name is None or method_name == "":
            return _dumps({**head, "error": {"code": NULL_METHOD, "message": "the request has no method"}})
        if not isinstance(method_name, str):
            return _dumps({**head, "error": {"code": INVALID_REQUEST, "message": "'method' must be a string"}})
        head["method"] = method_name
        method = self.methods.get(method_name)
        if method is None:
            return _dumps({**head, "error": {"code": METHOD_NOT_FOUND,
                                             "message": f"unknown method '{method_name}' on '{self.name}'"}})
        params = request.get("params")
        if params is None:
            params = {}
        if not isinstance(params, dict):
            return _dumps({**head, "error": {"code": INVALID_PARAMS, "message": "'params' must be a JSON object"}})
        t0 = time.perf_counter()
        try:
            if method.validate is not None:
                method.validate(params)
            timeout = method.timeout_s(params) if callable(method.timeout_s) else method.timeout_s
            pool = self._device_pool if method.exclusive else self._side_pool
            loop = asyncio.get_running_loop()
            fut = loop.run_in_executor(pool, method.handler, params)
            try:
                result = await asyncio.wait_for(asyncio.shield(fut), timeout)
            except asyncio.TimeoutError:
                raise RcomError(
                    f"{method_name} did not finish within {timeout:.1f} s on '{self.name}'",
                    code=DEVICE_TIMEOUT, data={"type": "DeviceTimeoutError"},
                ) from None
        except Exception as err:  # noqa: BLE001 - every failure becomes an RCOM error
            payload = error_payload(err)
            if payload["code"] == INTERNAL_ERROR:
                logger.exception("%s: %s failed", self.name, method_name)
            else:
                logger.info("%s: %s refused/failed: %s", self.name, method_name, err)
            return _dumps({**head, "error": payload})
        logger.debug("%s: %s done in %.2f ms", self.name, method_name, 1e3 * (time.perf_counter() - t0))
        if isinstance(result, (bytes, bytearray, memoryview)) and not binary:
            # a binary method called with a text frame: say how to call it
            return _dumps({**head, "error": {"code": INVALID_REQUEST,
                                             "message": f"{method_name} is a binary call; send the request "
                                                        "as a binary frame"}})
        if binary and isinstance(result, (bytes, bytearray, memoryview)):
            return bytes(result)
        out = dict(head)
        if result is not None:
            out["result"] = result
        try:
            return _dumps(out)
        except (TypeError, ValueError) as err:
            logger.exception("%s: %s returned a result that is not JSON", self.name, method_name)
            return _dumps({**head, "error": {"code": INTERNAL_ERROR, "message": f"result not JSON: {err}"}})


def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)
