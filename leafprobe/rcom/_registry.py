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

Several requests may be sent on one connection. leafprobe extensions, ignored by librcom peers:

- **Heartbeat.** ``{"request": "heartbeat"}`` -> ``{"success": true}``. A connection that has sent
  one is a *live session*: the topics it registered are dropped as soon as it closes, or when no
  heartbeat came for ``expiry_s`` (the connection is then closed too). A leafprobe node
  (:class:`RegistrySession`) sends one every second on the connection it registered on, so a node
  that dies is gone from the registry within a few seconds, and re-registers when it comes back.
  Registrations from connections that never sent a heartbeat (librcom registers on a one-shot
  connection) are kept until unregistered or replaced, as librcom's registry does.
- **Who may replace a topic.** A registered topic can be replaced or unregistered by the
  connection that registered it, or by a client holding the rig's token; never by anyone else
  while it belongs to a live session or was registered by a token holder. Only an entry from a
  token-less, heartbeat-less (ROMI) registration can be replaced by anyone, so that a restarted
  ROMI node can register again.
- **Access.** The handshake is checked by an :class:`~leafprobe.rcom._auth.AccessPolicy` (token,
  Origin, connection cap); messages are at most 64 KiB; frames are parsed by
  :func:`~leafprobe.rcom._json.loads_frame`.

Discovery (librcom 2023, optional here: ``discovery=True``): the registry answers a UDP datagram
``who-has-the-registry-ip`` sent to its port (10101) with its ``ip:port`` as text;
:func:`discover_registry` broadcasts the question. It needs one broadcast domain (Wi-Fi client
isolation breaks it), so an explicit registry address always works too, and tests use that.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from leafprobe.rcom._auth import DEFAULT_MAX_CONNECTIONS, AccessPolicy
from leafprobe.rcom._connect import connect_ws
from leafprobe.rcom._errors import (LINK_CLOSED, RECEIVE_TIMEOUT, RcomAuthError, RcomConnectionError, RcomError,
                                   RcomTimeoutError)
from leafprobe.rcom._json import FrameError, loads_frame
from leafprobe.rcom._loop import LoopThread, close_server, parse_address

logger = logging.getLogger(__name__)

__all__ = ["RegistryServer", "RegistryClient", "RegistrySession", "lookup", "discover_registry",
           "DEFAULT_REGISTRY_PORT", "DISCOVERY_QUESTION", "HEARTBEAT_S", "EXPIRY_S"]

#: librcom's registry port.
DEFAULT_REGISTRY_PORT = 10101
#: The UDP datagram a client broadcasts to find the registry (librcom).
DISCOVERY_QUESTION = b"who-has-the-registry-ip"
#: How often a node's session sends a heartbeat, seconds.
HEARTBEAT_S = 1.0
#: A live session without a heartbeat for this long is dropped, seconds (4 missed beats: a loaded
#: machine does not drop a live node).
EXPIRY_S = 4.0
#: Largest registry message accepted, bytes.
MAX_REGISTRY_MESSAGE = 64 * 1024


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


@dataclass(eq=False)
class _Session:
    """One connection to the registry."""

    id: int
    holds_token: bool
    ws: Any = None
    last_beat: float | None = None  #: monotonic time of the last heartbeat (None: never sent one)
    topics: set[str] = field(default_factory=set)


@dataclass
class _Entry:
    address: str
    owner: _Session | None  #: None once the registering connection is gone
    by_token_holder: bool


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
    policy : AccessPolicy, optional
        Who may connect (default: no token, no browser origin, at most 64 connections).
    expiry_s : float
        A live session (one that sent a heartbeat) without a heartbeat for this long is dropped.
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_REGISTRY_PORT,
                 discovery: bool = False, policy: AccessPolicy | None = None, expiry_s: float = EXPIRY_S) -> None:
        if not expiry_s > 0:
            raise ValueError(f"expiry_s must be positive, got {expiry_s}")
        self.host = host
        self.port = port
        self.discovery = discovery
        self.policy = policy or AccessPolicy(max_connections=2 * DEFAULT_MAX_CONNECTIONS)
        self.expiry_s = float(expiry_s)
        self.address: str | None = None
        self._udp: Any = None
        self._entries: dict[str, _Entry] = {}
        self._topics_lock = threading.Lock()
        self._sessions: set[_Session] = set()
        self._ids = itertools.count(1)
        self._loop: LoopThread | None = None
        self._server: Any = None

    @property
    def topics(self) -> dict[str, str]:
        """A copy of the current ``topic -> address`` table."""
        with self._topics_lock:
            return {t: e.address for t, e in self._entries.items()}

    def start(self) -> str:
        """Bind and serve; returns ``HOST:PORT``."""
        if self._loop is not None:
            assert self.address is not None
            return self.address
        from websockets.asyncio.server import serve

        self._loop = LoopThread("rcom-registry")

        async def _bind() -> Any:
            server = await serve(self._connection, self.host, self.port, compression=None,
                                 ping_interval=None, server_header=None, max_size=MAX_REGISTRY_MESSAGE,
                                 process_request=self._check_handshake)
            asyncio.get_running_loop().create_task(self._expire_loop())
            return server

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

    # ------------------------------------------------------------------ connections
    def _check_handshake(self, connection: Any, request: Any) -> Any:
        refusal = self.policy.refusal(request.headers, len(self._sessions))
        if refusal is None:
            return None
        status, reason = refusal
        logger.warning("registry: refused a connection from %s (HTTP %d): %s", connection.remote_address,
                       status, reason)
        return connection.respond(status, reason + "\n")

    async def _connection(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        session = _Session(next(self._ids), self.policy.holds_token(ws.request.headers), ws)
        self._sessions.add(session)
        try:
            async for frame in ws:
                await ws.send(json.dumps(self.handle(frame, session)))
        except ConnectionClosed:
            pass
        finally:
            self._sessions.discard(session)
            self._release(session, "its connection closed")

    def _release(self, session: _Session, why: str) -> None:
        """The session is gone: drop the topics of a live session, orphan the others."""
        with self._topics_lock:
            for topic in sorted(session.topics):
                entry = self._entries.get(topic)
                if entry is None or entry.owner is not session:
                    continue
                if session.last_beat is not None:
                    del self._entries[topic]
                    logger.warning("registry: %s (%s) dropped: %s", topic, entry.address, why)
                else:
                    entry.owner = None
            session.topics.clear()

    async def _expire_loop(self) -> None:
        """Drop the live sessions whose heartbeat stopped (a hung or unplugged node)."""
        period = min(0.25, self.expiry_s / 4)
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            for session in list(self._sessions):
                if session.last_beat is not None and now - session.last_beat > self.expiry_s:
                    self._release(session, f"no heartbeat for {self.expiry_s:g} s")
                    self._sessions.discard(session)
                    asyncio.get_running_loop().create_task(session.ws.close(1008, "no heartbeat"))

    # ------------------------------------------------------------------ requests
    def _may_replace(self, entry: _Entry, session: _Session | None) -> str | None:
        """None if ``session`` may replace/unregister ``entry``, else the refusal message."""
        if session is None or entry.owner is session or session.holds_token:
            return None
        if entry.by_token_holder:
            return "it was registered by a holder of the rig's token; only a client holding the token may replace it"
        if entry.owner is not None and entry.owner.last_beat is not None:
            return (f"a live node holds it; it is dropped {self.expiry_s:g} s after that node stops, or a client "
                    "holding the rig's token may replace it")
        return None

    def handle(self, frame: str | bytes, session: _Session | None = None) -> dict:
        """Answer one registry request (a JSON text) with the reply object.

        ``session`` is the connection it came on (None: an in-process caller, trusted).
        """
        try:
            req = loads_frame(frame)
        except FrameError as err:
            return {"success": False, "message": f"Invalid JSON: {err}"}
        if not isinstance(req, dict):
            return {"success": False, "message": "Invalid request"}
        kind = req.get("request")
        if kind == "heartbeat":
            if session is not None:
                session.last_beat = time.monotonic()
            return {"success": True}
        topic = req.get("topic")
        if kind not in ("register", "get", "unregister"):
            return {"success": False, "message": "Unknown request"}
        if not isinstance(topic, str) or not topic:
            return {"success": False, "message": "Missing topic"}
        with self._topics_lock:
            entry = self._entries.get(topic)
            if kind == "register":
                address = req.get("address")
                try:
                    if not isinstance(address, str):
                        raise ValueError("missing")
                    parse_address(address)
                except ValueError:
                    return {"success": False, "message": f"Invalid address {address!r}; expected HOST:PORT"}
                if entry is not None:
                    refused = self._may_replace(entry, session)
                    if refused:
                        logger.warning("registry: refused to replace %s (%s) by %s: %s", topic, entry.address,
                                       address, refused)
                        return {"success": False, "message": f"topic '{topic}' is registered at {entry.address}: "
                                                             f"{refused}"}
                    if entry.owner is not None and entry.owner is not session:
                        entry.owner.topics.discard(topic)
                self._entries[topic] = _Entry(address, session, session is not None and session.holds_token)
                if session is not None:
                    session.topics.add(topic)
                old = entry.address if entry is not None else None
                logger.info("registry: %s -> %s%s", topic, address, f" (was {old})" if old and old != address else "")
                return {"success": True}
            if kind == "unregister":
                if entry is not None:
                    refused = self._may_replace(entry, session)
                    if refused:
                        return {"success": False, "message": f"topic '{topic}' cannot be unregistered: {refused}"}
                    del self._entries[topic]
                    if entry.owner is not None:
                        entry.owner.topics.discard(topic)
                    logger.info("registry: %s unregistered", topic)
                return {"success": True}
            address = entry.address if entry is not None else None
        if address is None:
            return {"success": True}
        return {"success": True, "topic": topic, "address": address}


async def _ask(ws: Any, message: dict, timeout_s: float) -> dict:
    """Send one registry request on ``ws`` and return the reply object."""
    await ws.send(json.dumps(message))
    frame = await asyncio.wait_for(ws.recv(), timeout_s)
    try:
        reply = json.loads(frame)
    except (ValueError, TypeError):
        raise RcomConnectionError(f"registry sent invalid JSON: {frame!r:.80}", code=LINK_CLOSED) from None
    if not isinstance(reply, dict):
        raise RcomConnectionError(f"registry sent an invalid reply: {frame!r:.80}", code=LINK_CLOSED)
    return reply


async def _connect_registry(registry: str, timeout_s: float, token: str | None) -> Any:
    try:
        return await connect_ws(registry, timeout_s, token=token)
    except RcomAuthError:
        raise
    except RcomConnectionError as err:
        raise RcomConnectionError(f"registry at {registry} is not reachable ({err}); start it with "
                                  "`leafprobe node registry` or pass --registry HOST:PORT",
                                  code=LINK_CLOSED) from None


async def _registry_request(registry: str, message: dict, timeout_s: float, token: str | None = None) -> dict:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    ws = await _connect_registry(registry, timeout_s, token)
    try:
        reply = await _ask(ws, message, max(0.05, deadline - loop.time()))
    except asyncio.TimeoutError:
        raise RcomTimeoutError(f"registry at {registry} did not answer {message['request']!r} within "
                               f"{timeout_s:.1f} s", code=RECEIVE_TIMEOUT) from None
    except RcomError:
        raise
    except Exception as err:  # noqa: BLE001 - ConnectionClosed and friends
        raise RcomConnectionError(f"registry at {registry} closed the link: {err}", code=LINK_CLOSED) from None
    finally:
        try:
            await asyncio.wait_for(ws.close(), 1.0)
        except Exception:  # noqa: BLE001
            pass
    if not reply.get("success", False):
        raise RcomConnectionError(f"registry at {registry} refused {message['request']!r}: {reply.get('message')}",
                                  code=LINK_CLOSED)
    return reply


async def lookup(topic: str, registry: str, timeout_s: float, *, token: str | None = None,
                 wait: bool = False) -> str:
    """The address registered for ``topic``.

    With ``wait``, ask again every 0.2 s until ``timeout_s`` while nothing is registered (a node
    restarting), as librcom's registry client does.

    Raises
    ------
    RcomConnectionError
        Nothing is registered under ``topic`` (within ``timeout_s`` with ``wait``).
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        reply = await _registry_request(registry, {"request": "get", "topic": topic},
                                        max(0.1, deadline - loop.time()), token)
        address = reply.get("address")
        if isinstance(address, str):
            return address
        if not wait or loop.time() + 0.2 >= deadline:
            raise RcomConnectionError(f"no node registered under topic '{topic}' at registry {registry}; "
                                      f"start it (e.g. `leafprobe node {topic}`)", code=LINK_CLOSED)
        await asyncio.sleep(0.2)


class RegistryClient:
    """Synchronous client of a registry (``register``, ``get``, ``unregister``), one connection per
    request (as librcom's): a registration made here is kept until unregistered or replaced.

    Parameters
    ----------
    registry : str
        ``HOST:PORT`` of the registry.
    timeout_s : float
        Timeout of each request, seconds.
    token : str, optional
        The rig's RCOM token.
    """

    def __init__(self, registry: str = f"127.0.0.1:{DEFAULT_REGISTRY_PORT}", *, timeout_s: float = 5.0,
                 token: str | None = None) -> None:
        parse_address(registry)
        self.registry = registry
        self.timeout_s = timeout_s
        self.token = token

    def _run(self, message: dict) -> dict:
        return asyncio.run(_registry_request(self.registry, message, self.timeout_s, self.token))

    def register(self, topic: str, address: str) -> None:
        """Register ``topic`` at ``address`` (``HOST:PORT``), replacing a previous entry if allowed."""
        self._run({"request": "register", "topic": topic, "address": address})

    def unregister(self, topic: str) -> None:
        """Remove ``topic`` (no error if it was not registered)."""
        self._run({"request": "unregister", "topic": topic})

    def get(self, topic: str) -> str | None:
        """The address of ``topic``, or None when nothing is registered under it."""
        address = self._run({"request": "get", "topic": topic}).get("address")
        return address if isinstance(address, str) else None


class RegistrySession:
    """A node's registration, kept alive: one connection that registers ``topic -> address`` and
    sends a heartbeat every ``heartbeat_s``; after a lost connection it reconnects and registers
    again; :meth:`close` unregisters.

    With a registry that does not know heartbeats (librcom's answers "Unknown request") it checks
    its entry every ``heartbeat_s`` instead and registers again when it is gone.

    Parameters
    ----------
    registry : str
        Registry ``HOST:PORT``.
    topic, address : str
        What to register.
    token : str, optional
        The rig's RCOM token.
    heartbeat_s : float
        Heartbeat period, seconds.
    timeout_s : float
        Timeout of each registry request, seconds.
    """

    def __init__(self, registry: str, topic: str, address: str, *, token: str | None = None,
                 heartbeat_s: float = HEARTBEAT_S, timeout_s: float = 2.0) -> None:
        parse_address(registry)
        self.registry = registry
        self.topic = topic
        self.address = address
        self.token = token
        self.heartbeat_s = float(heartbeat_s)
        self.timeout_s = float(timeout_s)
        self.last_error: BaseException | None = None
        self._registered = threading.Event()
        self._loop: LoopThread | None = None
        self._task: Any = None
        self._ws: Any = None

    @property
    def registered(self) -> bool:
        """Whether the entry is in place now."""
        return self._registered.is_set()

    def start(self, *, wait_s: float = 20.0, stop: threading.Event | None = None) -> None:
        """Start the session and wait until the topic is registered.

        Raises
        ------
        RcomConnectionError
            Not registered within ``wait_s`` (the last refusal or connection error is in the message).
        """
        self._loop = LoopThread(f"rcom-session-{self.topic}")

        async def _spawn() -> None:
            self._task = asyncio.get_running_loop().create_task(self._run())

        self._loop.run(_spawn(), timeout=5)
        deadline = time.monotonic() + wait_s
        while not self._registered.wait(0.1):
            if time.monotonic() > deadline or (stop is not None and stop.is_set()):
                err = self.last_error
                self.close(unregister=False)
                if isinstance(err, RcomError):
                    raise err
                raise RcomConnectionError(f"{self.topic}: could not register at the registry {self.registry} within "
                                          f"{wait_s:.0f} s ({err or 'no answer'})", code=LINK_CLOSED)

    def close(self, *, unregister: bool = True) -> None:
        """Stop the heartbeat, unregister (on the session's own connection) and disconnect."""
        loop, self._loop = self._loop, None
        if loop is None:
            return

        async def _finish() -> None:
            if self._task is not None:
                self._task.cancel()
                await asyncio.gather(self._task, return_exceptions=True)
            ws, self._ws = self._ws, None
            if ws is None:
                return
            try:
                if unregister and self._registered.is_set():
                    await _ask(ws, {"request": "unregister", "topic": self.topic}, self.timeout_s)
            except Exception:  # noqa: BLE001 - the registry drops a closed session's topics anyway
                pass
            try:
                await asyncio.wait_for(ws.close(), 1.0)
            except Exception:  # noqa: BLE001
                pass

        try:
            loop.run(_finish(), timeout=self.timeout_s + 2)
        except Exception:  # noqa: BLE001 - shutdown is best effort
            pass
        self._registered.clear()
        loop.stop()

    async def _run(self) -> None:
        announced_loss = False
        while True:
            ws = None
            try:
                ws = await _connect_registry(self.registry, self.timeout_s, self.token)
                beats = bool((await _ask(ws, {"request": "heartbeat"}, self.timeout_s)).get("success"))
                reply = await _ask(ws, {"request": "register", "topic": self.topic, "address": self.address},
                                   self.timeout_s)
                if not reply.get("success"):
                    raise RcomConnectionError(f"registry at {self.registry} refused to register '{self.topic}': "
                                              f"{reply.get('message')}", code=LINK_CLOSED)
                self._ws = ws
                self._registered.set()
                if announced_loss:
                    logger.warning("%s: registered again at %s", self.topic, self.registry)
                announced_loss = False
                while True:
                    await asyncio.sleep(self.heartbeat_s)
                    if beats:
                        await _ask(ws, {"request": "heartbeat"}, self.timeout_s)
                    else:
                        got = await _ask(ws, {"request": "get", "topic": self.topic}, self.timeout_s)
                        if got.get("address") != self.address:
                            await _ask(ws, {"request": "register", "topic": self.topic, "address": self.address},
                                       self.timeout_s)
            except asyncio.CancelledError:
                raise
            except Exception as err:  # noqa: BLE001 - any loss: reconnect and register again
                self.last_error = err
                if self._registered.is_set() and not announced_loss:
                    logger.warning("%s: lost the registry %s (%s); registering again", self.topic, self.registry,
                                   err)
                    announced_loss = True
                else:
                    logger.info("%s: not registered yet at %s: %s", self.topic, self.registry, err)
                self._registered.clear()
                self._ws = None
                if ws is not None:
                    try:
                        await asyncio.wait_for(ws.close(), 1.0)
                    except Exception:  # noqa: BLE001
                        pass
            await asyncio.sleep(0.2)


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
