"""RCOM RPC client: a synchronous facade over an asyncio WebSocket connection.

:class:`RcomClient` owns one connection and one event loop running in a background thread, so it
can be used from ordinary blocking code. Calls on one client are serialised (one request in flight,
as librcom's ``RemoteStub``); every call has a timeout. Each request carries a fresh ``id``
(``"<client>-<n>"``); a late answer to an earlier, timed-out request is recognised by its id and
discarded, and after a timeout the connection is dropped and re-opened on the next call (a late
binary frame has no id to check). With a ``topic`` and a registry the address is looked up again on
every reconnection, so a node that restarted on another port is found: on a *re*-connection the
client waits (up to the call's timeout) for the topic to be registered again.

A client holding the rig's token (``token``, see :mod:`leafprobe.rcom._auth`) sends it on every
handshake, to the registry and to the node.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import threading
from typing import Any

from leafprobe.rcom._errors import (
    INVALID_PARAMS,
    INVALID_RESPONSE,
    LINK_CLOSED,
    RECEIVE_TIMEOUT,
    RcomAuthError,
    RcomConnectionError,
    RcomError,
    RcomInvalidParamsError,
    RcomTimeoutError,
    error_from_response,
)
from leafprobe.rcom._connect import connect_ws
from leafprobe.rcom._loop import LoopThread
from leafprobe.rcom._registry import lookup
from leafprobe.rcom._server import MAX_FRAME_BYTES

logger = logging.getLogger(__name__)

__all__ = ["RcomClient"]


class RcomClient:
    """A synchronous RCOM client for one server end-point.

    Parameters
    ----------
    address : str, optional
        ``HOST:PORT`` of the end-point. Give either this or ``topic``.
    topic : str, optional
        Look the address up in the registry (``registry``) under this topic.
    registry : str
        Registry ``HOST:PORT`` used with ``topic``.
    timeout_s : float
        Default per-call timeout, seconds (connecting included).
    client_id : str
        Prefix of the request ids (librcom peers use the id to name the caller).
    token : str, optional
        The rig's RCOM token (:func:`leafprobe.rcom._auth.client_token` reads it from its file).

    Raises
    ------
    ValueError
        Neither or both of ``address`` and ``topic`` are given.

    Examples
    --------
    >>> with RcomClient(topic="cnc") as cnc:            # doctest: +SKIP
    ...     cnc.call("cnc-get-position")
    {'x': 0.0, 'y': 0.0, 'z': 0.0}
    """

    def __init__(self, address: str | None = None, *, topic: str | None = None,
                 registry: str = "127.0.0.1:10101", timeout_s: float = 10.0,
                 client_id: str = "leafprobe", token: str | None = None) -> None:
        if (address is None) == (topic is None):
            raise ValueError("give exactly one of address (HOST:PORT) or topic (looked up in the registry)")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self._fixed_address = address
        self.topic = topic
        self.registry = registry
        self.timeout_s = float(timeout_s)
        self.client_id = client_id
        self.token = token
        self.address: str | None = address
        self._was_connected = False
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._loop: LoopThread | None = None
        self._ws: Any = None
        self._closed = False

    @property
    def name(self) -> str:
        return self.topic or self.address or "rcom"

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        """Open the connection now (otherwise the first call opens it)."""
        with self._lock:
            self._closed = False
            self._ensure_loop()
            self._loop.run(self._open(self.timeout_s), timeout=self.timeout_s + 5)

    def close(self) -> None:
        """Close the connection and stop the loop thread (idempotent)."""
        with self._lock:
            self._closed = True
            if self._loop is not None:
                try:
                    self._loop.run(self._drop(), timeout=5)
                except Exception:  # noqa: BLE001
                    pass
                self._loop.stop()
                self._loop = None

    def __enter__(self) -> "RcomClient":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ calls
    def call(self, method: str, params: dict | None = None, *, timeout_s: float | None = None) -> Any:
        """Call ``method`` with ``params`` and return its ``result`` (None when the node sends none).

        Raises
        ------
        RcomTimeoutError
            No answer within ``timeout_s`` (default: the client's).
        RcomConnectionError
            The end-point cannot be reached or closed the link.
        RcomError
            The node answered with an error (subclass by code, e.g. RcomInvalidParamsError).
        """
        return self._call(method, params, timeout_s, binary=False)

    def call_binary(self, method: str, params: dict | None = None, *,
                    timeout_s: float | None = None) -> bytes:
        """Binary call: send the request as a binary frame, return the binary payload (e.g. a JPEG)."""
        return self._call(method, params, timeout_s, binary=True)

    def _call(self, method: str, params: dict | None, timeout_s: float | None, *, binary: bool) -> Any:
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        with self._lock:
            if self._closed:
                raise RcomConnectionError(f"{self.name}: client is closed", code=LINK_CLOSED, method=method)
            self._ensure_loop()
            try:
                return self._loop.run(self._request(method, params, timeout, binary), timeout=timeout + 5)
            except RcomTimeoutError:
                self._drop_quietly()
                raise
            except RcomError:  # an answer (error reply) or a link already dropped: the link is in sync
                raise
            except TimeoutError:  # the loop itself did not answer
                self._drop_quietly()
                raise RcomTimeoutError(f"{method}: no answer from {self.name} within {timeout:.1f} s",
                                       code=RECEIVE_TIMEOUT, method=method) from None
            except BaseException:  # interrupted mid-call (Ctrl-C): a late answer must not be mistaken
                self._drop_quietly()
                raise

    def _drop_quietly(self) -> None:
        try:
            self._loop.run(self._drop(), timeout=5)
        except Exception:  # noqa: BLE001 - the link is abandoned anyway
            self._ws = None

    # ------------------------------------------------------------------ internals (loop thread)
    def _ensure_loop(self) -> None:
        if self._loop is None or not self._loop.alive:
            self._loop = LoopThread(f"rcom-client-{self.name}")

    async def _open(self, timeout: float) -> None:
        if self._ws is not None:
            return
        if self._fixed_address is None:
            self._ws = await self._open_topic(timeout)
        else:
            self._ws = await connect_ws(self.address, timeout, token=self.token)
        self._was_connected = True
        logger.debug("%s: connected to ws://%s", self.name, self.address)

    async def _open_topic(self, timeout: float) -> Any:
        """Look the topic up and connect; on a re-connection, keep looking until ``timeout`` (the
        node may be restarting: its old entry gone, its new one not there yet)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            remaining = max(0.1, deadline - loop.time())
            try:
                self.address = await lookup(self.topic, self.registry, remaining, token=self.token,
                                            wait=self._was_connected)
                return await connect_ws(self.address, remaining, token=self.token)
            except RcomAuthError:
                raise
            except RcomConnectionError:
                if not self._was_connected or loop.time() + 0.25 >= deadline:
                    raise
                logger.info("%s: node at %s not reachable; looking the topic up again", self.name, self.address)
                await asyncio.sleep(0.25)

    async def _drop(self) -> None:
        ws, self._ws = self._ws, None
        if ws is not None:
            try:
                await asyncio.wait_for(ws.close(), 1.0)
            except Exception:  # noqa: BLE001
                pass

    async def _request(self, method: str, params: dict | None, timeout: float, binary: bool) -> Any:
        from websockets.exceptions import ConnectionClosed

        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        rid = f"{self.client_id}-{next(self._ids)}"
        msg: dict[str, Any] = {"id": rid, "method": method}
        if params is not None:
            msg["params"] = params
        try:
            text = json.dumps(msg, separators=(",", ":"), allow_nan=False)
        except (TypeError, ValueError) as err:  # NaN, infinity, numpy scalars...: nothing is sent
            raise RcomInvalidParamsError(f"{method}: parameters cannot be sent as JSON ({err})",
                                         code=INVALID_PARAMS, method=method) from None
        if len(text) > MAX_FRAME_BYTES:  # a node would close the link (1009): refuse here, nothing sent
            raise RcomInvalidParamsError(f"{method}: request of {len(text)} bytes exceeds the RCOM limit of "
                                         f"{MAX_FRAME_BYTES} bytes", code=INVALID_PARAMS, method=method)
        for attempt in (0, 1):
            await self._open(max(0.1, deadline - loop.time()))
            try:
                await self._ws.send(text.encode() if binary else text)
                break
            except ConnectionClosed:
                # a connection the peer closed while idle: reconnect once (nothing was sent)
                await self._drop()
                if attempt:
                    raise RcomConnectionError(f"{method}: link to {self.name} closed", code=LINK_CLOSED,
                                              method=method) from None
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise RcomTimeoutError(f"{method}: no answer from {self.name} ({self.address}) within "
                                       f"{timeout:.1f} s", code=RECEIVE_TIMEOUT, method=method)
            try:
                frame = await asyncio.wait_for(self._ws.recv(), remaining)
            except asyncio.TimeoutError:
                continue
            except ConnectionClosed:
                await self._drop()
                raise RcomConnectionError(f"{method}: {self.name} ({self.address}) closed the link "
                                          "before answering", code=LINK_CLOSED, method=method) from None
            if isinstance(frame, bytes):
                if binary:
                    return frame
                logger.warning("%s: unexpected binary frame (%d bytes) ignored", self.name, len(frame))
                continue
            try:
                reply = json.loads(frame)
            except ValueError:
                raise RcomError(f"{method}: invalid JSON from {self.name}: {frame[:80]!r}",
                                code=INVALID_RESPONSE, method=method) from None
            if not isinstance(reply, dict):
                raise RcomError(f"{method}: invalid response from {self.name}: {frame[:80]!r}",
                                code=INVALID_RESPONSE, method=method)
            reply_id = reply.get("id")
            if reply_id is not None and reply_id != rid:
                logger.warning("%s: discarding stale answer %r (waiting for %r)", self.name, reply_id, rid)
                continue
            if "error" in reply and reply["error"] is not None:
                raise error_from_response(method, reply["error"])
            if binary:
                raise RcomError(f"{method}: expected a binary frame, got text {frame[:80]!r}",
                                code=INVALID_RESPONSE, method=method)
            return reply.get("result")
