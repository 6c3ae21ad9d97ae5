"""The RCOM registry: a WebSocket server mapping topics to ``HOST:PORT`` addresses, and its client.

Messages (JSON text frames, ``reference/robotics.md`` §6.2)::

    -> {"request": "register", "topic": "cnc", "address": "127.0.0.1:45175"}
    <- {"success": true}
    -> {"request": "get", "topic": "cnc"}
    <- {"success": true, "topic": "cnc", "address": "127.0.0.1:45175"}
    <- {"success": true}                        (unknown topic: no "address")
    -> {"request": "unregister", "topic": "cnc"}
    <- {"success": true}
    <- {"success": false, "message": "..."}     (failures)

Like librcom's registry there are no heartbeats: a node unregisters when it stops, and a client
that finds nothing answering at a registered address says so. Several requests may be sent on one
connection.

Discovery (librcom 2023, optional here: ``discovery=True``): the registry answers a UDP datagram
``who-has-the-registry-ip`` sent to its port (10101) with its ``ip:port`` as text;
:func:`discover_registry` broadcasts the question. It needs one broadcast domain (Wi-Fi client
isolation breaks it), so an explicit registry address always works too, and tests use that.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from typing import Any

from leafprobe.rcom._errors import LINK_CLOSED, RECEIVE_TIMEOUT, RcomConnectionError, RcomTimeoutError
from leafprobe.rcom._loop import LoopThread, close_server, parse_address

logger = logging.getLogger(__name__)

__all__ = ["RegistryServer", "RegistryClient", "lookup", "discover_registry", "DEFAULT_REGISTRY_PORT",
           "DISCOVERY_QUESTION"]

#: librcom's registry port.
DEFAULT_REGISTRY_PORT = 10101
#: The UDP datagram a client broadcasts to find the registry (librcom).
DISCOVERY_QUESTION = b"who-has-the-registry-ip"


def _route_ip(peer: tuple[str, int]) -> str:
    """This host's IP on the route to ``peer`` (a UDP "connect" sends nothing)."""
    import socket

    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(peer)
            return s.getsockname()[0]
    except OSError:
        return "127.0.0.1"


class _DiscoveryProtocol(asyncio.DatagramProtocol):
    def __init__(self, registry: "RegistryServer") -> None:
        self.registry = registry
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        if data.strip() != DISCOVERY_QUESTION or self.registry.address is None:
            return
        host, port = parse_address(self.registry.address)
        if host in ("0.0.0.0", "::", ""):
            host = _route_ip(addr[:2])
        self.transport.sendto(f"{host}:{port}".encode(), addr)


class RegistryServer:
    """The registry, served in a background thread.

    Parameters
    ----------
    host : str
        Interface to bind.
    port : int
        TCP port (librcom: 10101); 0 picks a free one.
    discovery : bool
        Also answer librcom's UDP discovery question on the same port number (UDP).
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_REGISTRY_PORT,
                 discovery: bool = False) -> None:
        self.host = host
        self.port = port
        self.discovery = discovery
        self.address: str | None = None
        self._udp: Any = None
        self._topics: dict[str, str] = {}
        self._topics_lock = threading.Lock()
        self._loop: LoopThread | None = None
        self._server: Any = None

    @property
    def topics(self) -> dict[str, str]:
        """A copy of the current ``topic -> address`` table."""
        with self._topics_lock:
            return dict(self._topics)

    def start(self) -> str:
        """Bind and serve; returns ``HOST:PORT``."""
        if self._loop is not None:
            assert self.address is not None
            return self.address
        from websockets.asyncio.server import serve

        self._loop = LoopThread("rcom-registry")

        async def _bind() -> Any:
            return await serve(self._connection, self.host, self.port, compression=None,
                               ping_interval=None, server_header=None, max_size=1 << 20)

        try:
            self._server = self._loop.run(_bind(), timeout=10)
        except BaseException:
            self._loop.stop()
            self._loop = None
            raise
        host, port = next(iter(self._server.sockets)).getsockname()[:2]
        self.port = port
        self.address = f"{host}:{port}"
        if self.discovery:
            async def _udp() -> Any:
                loop = asyncio.get_running_loop()
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _DiscoveryProtocol(self), local_addr=(self.host, port), allow_broadcast=True)
                return transport

            try:
                self._udp = self._loop.run(_udp(), timeout=5)
            except BaseException:
                self.stop()
                raise
        logger.info("registry: serving on ws://%s%s", self.address, " (UDP discovery on)" if self.discovery else "")
        return self.address

    def stop(self) -> None:
        """Stop serving (idempotent)."""
        if self._loop is None:
            return
        server, udp, self._udp = self._server, self._udp, None
        close_server(self._loop, server, before=udp.close if udp is not None else None)
        self._loop = None

    def __enter__(self) -> "RegistryServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def _connection(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            async for frame in ws:
                await ws.send(json.dumps(self.handle(frame)))
        except ConnectionClosed:
            pass

    def handle(self, frame: str | bytes) -> dict:
        """Answer one registry request (a JSON text) with the reply object."""
        try:
            req = json.loads(frame)
        except (ValueError, UnicodeDecodeError):
            return {"success": False, "message": "Invalid JSON"}
        if not isinstance(req, dict):
            return {"success": False, "message": "Invalid request"}
        kind = req.get("request")
        topic = req.get("topic")
        if kind not in ("register", "get", "unregister"):
            return {"success": False, "message": "Unknown request"}
        if not isinstance(topic, str) or not topic:
            return {"success": False, "message": "Missing topic"}
        with self._topics_lock:
            if kind == "register":
                address = req.get("address")
                try:
                    if not isinstance(address, str):
                        raise ValueError("missing")
                    parse_address(address)
                except ValueError:
                    return {"success": False, "message": f"Invalid address {address!r}; expected HOST:PORT"}
                old = self._topics.get(topic)
                self._topics[topic] = address
                logger.info("registry: %s -> %s%s", topic, address, f" (was {old})" if old and old != address else "")
                return {"success": True}
            if kind == "unregister":
                self._topics.pop(topic, None)
                logger.info("registry: %s unregistered", topic)
                return {"success": True}
            address = self._topics.get(topic)
        if address is None:
            return {"success": True}
        return {"success": True, "topic": topic, "address": address}


async def _registry_request(registry: str, message: dict, timeout_s: float) -> dict:
    from leafprobe.rcom._client import connect_ws

    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    try:
        ws = await connect_ws(registry, timeout_s)
    except RcomConnectionError as err:
        raise RcomConnectionError(f"registry at {registry} is not reachable ({err}); start it with "
                                  "`leafprobe node registry` or pass --registry HOST:PORT",
                                  code=LINK_CLOSED) from None
    try:
        await ws.send(json.dumps(message))
        frame = await asyncio.wait_for(ws.recv(), max(0.05, deadline - loop.time()))
    except asyncio.TimeoutError:
        raise RcomTimeoutError(f"registry at {registry} did not answer {message['request']!r} within "
                               f"{timeout_s:.1f} s", code=RECEIVE_TIMEOUT) from None
    except Exception as err:  # noqa: BLE001 - ConnectionClosed and friends
        raise RcomConnectionError(f"registry at {registry} closed the link: {err}", code=LINK_CLOSED) from None
    finally:
        try:
            await asyncio.wait_for(ws.close(), 1.0)
        except Exception:  # noqa: BLE001
            pass
    try:
        reply = json.loads(frame)
    except (ValueError, TypeError):
        raise RcomConnectionError(f"registry at {registry} sent invalid JSON: {frame!r:.80}",
                                  code=LINK_CLOSED) from None
    if not isinstance(reply, dict) or not reply.get("success", False):
        msg = reply.get("message") if isinstance(reply, dict) else reply
        raise RcomConnectionError(f"registry at {registry} refused {message['request']!r}: {msg}",
                                  code=LINK_CLOSED)
    return reply


async def lookup(topic: str, registry: str, timeout_s: float) -> str:
    """The address registered for ``topic`` (raises RcomConnectionError if there is none)."""
    reply = await _registry_request(registry, {"request": "get", "topic": topic}, timeout_s)
    address = reply.get("address")
    if not isinstance(address, str):
        raise RcomConnectionError(f"no node registered under topic '{topic}' at registry {registry}; "
                                  f"start it (e.g. `leafprobe node {topic}`)", code=LINK_CLOSED)
    return address


class RegistryClient:
    """Synchronous client of a registry (``register``, ``get``, ``unregister``).

    Parameters
    ----------
    registry : str
        ``HOST:PORT`` of the registry.
    timeout_s : float
        Timeout of each request, seconds.
    """

    def __init__(self, registry: str = f"127.0.0.1:{DEFAULT_REGISTRY_PORT}", *, timeout_s: float = 5.0) -> None:
        parse_address(registry)
        self.registry = registry
        self.timeout_s = timeout_s

    def _run(self, coro: Any) -> Any:
        return asyncio.run(coro)

    def register(self, topic: str, address: str) -> None:
        """Register ``topic`` at ``address`` (``HOST:PORT``), replacing any previous entry."""
        self._run(_registry_request(self.registry, {"request": "register", "topic": topic, "address": address},
                                    self.timeout_s))

    def unregister(self, topic: str) -> None:
        """Remove ``topic`` (no error if it was not registered)."""
        self._run(_registry_request(self.registry, {"request": "unregister", "topic": topic}, self.timeout_s))

    def get(self, topic: str) -> str | None:
        """The address of ``topic``, or None when nothing is registered under it."""
        reply = self._run(_registry_request(self.registry, {"request": "get", "topic": topic}, self.timeout_s))
        address = reply.get("address")
        return address if isinstance(address, str) else None


def discover_registry(*, timeout_s: float = 10.0, port: int = DEFAULT_REGISTRY_PORT,
                      target: str = "255.255.255.255", retry_s: float = 0.5) -> str:
    """Find the registry by librcom's UDP discovery; returns its ``HOST:PORT``.

    Parameters
    ----------
    timeout_s : float
        Give up after this long, seconds.
    port : int
        UDP port the registry listens on (librcom: 10101).
    target : str
        Where to send the question: the broadcast address, or one host (``127.0.0.1``).
    retry_s : float
        Ask again this often, seconds.

    Raises
    ------
    RcomTimeoutError
        No registry answered within ``timeout_s``.
    """
    import socket
    import time

    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RcomTimeoutError(f"no RCOM registry answered the discovery broadcast on UDP port {port} "
                                       f"within {timeout_s:.1f} s; pass the registry address explicitly",
                                       code=RECEIVE_TIMEOUT)
            try:
                s.sendto(DISCOVERY_QUESTION, (target, port))
            except OSError as err:
                raise RcomConnectionError(f"cannot send the discovery question to {target}:{port}: {err}",
                                          code=LINK_CLOSED) from None
            s.settimeout(min(retry_s, remaining))
            try:
                data, _ = s.recvfrom(256)
            except (socket.timeout, TimeoutError):
                continue
            text = data.decode("ascii", "replace").strip()
            try:
                parse_address(text)
            except ValueError:
                logger.warning("discovery: ignoring a malformed answer %r", text)
                continue
            return text
