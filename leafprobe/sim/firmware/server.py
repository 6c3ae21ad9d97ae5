"""Expose a firmware simulator on a pyserial URL, so the real drivers run against it unchanged.

Two transports:

- **TCP** (default): ``socket://127.0.0.1:PORT`` on a free port, one host connection at a time (a
  new connection replaces the old one and reboots the device, as opening an Arduino's port does;
  a ``disconnect`` fault closes the socket, the driver reconnects).
- **pty** (POSIX): a raw pseudo-terminal; the URL is the slave's path (``/dev/pts/N``), opened
  with plain ``serial.Serial``.

Example
-------
>>> from leafprobe.sim.firmware import FakeGrbl, serve_firmware
>>> import serial
>>> with serve_firmware(FakeGrbl()) as server:
...     port = serial.serial_for_url(server.url, timeout=1)
...     banner = port.readline()
...     port.close()
>>> banner
b"Grbl 1.1h ['$' for help]\\r\\n"
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import threading
from typing import Iterator

from leafprobe.sim.firmware._base import FirmwareSim

__all__ = ["FirmwareServer", "serve_firmware"]

logger = logging.getLogger(__name__)


class _SocketLink:
    can_disconnect = True

    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn
        self.closed = threading.Event()

    def write(self, data: bytes) -> None:
        if not self.closed.is_set():
            self.conn.sendall(data)

    def disconnect(self) -> None:
        self.closed.set()
        with contextlib.suppress(OSError):
            self.conn.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self.conn.close()


class _PtyLink:
    can_disconnect = False

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]

    def disconnect(self) -> None:  # a pty cannot be unplugged
        pass


class FirmwareServer:
    """A running simulator server; use :func:`serve_firmware` rather than this class directly.

    Parameters
    ----------
    sim : FirmwareSim
        The simulator (its true state is there for tests to check).
    host : str
        Address served.
    port : int
        TCP port (0: any free one).
    pty : bool
        Serve on a pseudo-terminal instead of TCP.

    Attributes
    ----------
    url : str
        What to give ``serial.serial_for_url`` (or a driver's ``port``).
    connections : int
        Host connections accepted so far.
    """

    def __init__(self, sim: FirmwareSim, *, host: str = "127.0.0.1", port: int = 0, pty: bool = False) -> None:
        self.sim = sim
        self.connections = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._pty = pty
        if pty:
            import tty

            master, slave = os.openpty()
            tty.setraw(master)
            tty.setraw(slave)
            self._master, self._slave = master, slave
            self.url = os.ttyname(slave)
        else:
            self._listener = socket.create_server((host, port))
            self._listener.settimeout(0.1)
            self.url = f"socket://{host}:{self._listener.getsockname()[1]}"
        self._current: _SocketLink | None = None

    def start(self) -> "FirmwareServer":
        self.sim.start()
        target = self._serve_pty if self._pty else self._serve_tcp
        t = threading.Thread(target=target, name=f"serve-{self.sim.kind}", daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._current is not None:
            self._current.disconnect()
        for t in self._threads:
            t.join(timeout=5)
        self.sim.detach()
        self.sim.stop()
        if self._pty:
            for fd in (self._master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
        else:
            self._listener.close()

    # ------------------------------------------------------------------------------------- TCP
    def _serve_tcp(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                break
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._current is not None:
                self._current.disconnect()
            link = _SocketLink(conn)
            self._current = link
            self.connections += 1
            t = threading.Thread(target=self._read_tcp, args=(link,), daemon=True)
            t.start()

    def _read_tcp(self, link: _SocketLink) -> None:
        conn = link.conn
        conn.settimeout(0.1)
        self.sim.attach(link)
        try:
            while not self._stop.is_set() and not link.closed.is_set():
                try:
                    data = conn.recv(4096)
                except (TimeoutError, socket.timeout):
                    continue
                except OSError:
                    break
                if not data:
                    break
                self.sim.receive(data)
        finally:
            if self._current is link:
                self.sim.detach()
            link.disconnect()

    # ------------------------------------------------------------------------------------- pty
    def _serve_pty(self) -> None:
        self.sim.attach(_PtyLink(self._master))
        self.connections += 1
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.1)
                if ready:
                    data = os.read(self._master, 4096)
                    if data:
                        self.sim.receive(data)
            except OSError:
                break


@contextlib.contextmanager
def serve_firmware(sim: FirmwareSim, *, host: str = "127.0.0.1", port: int = 0, pty: bool = False) -> Iterator[FirmwareServer]:
    """Run ``sim`` behind a server for the duration of a ``with`` block.

    Parameters
    ----------
    sim : FirmwareSim
        A :class:`FakeGrbl`, :class:`FakeGimbal` or :class:`FakeAmbit`.
    host, port : str, int
        Where to listen (TCP); port 0 picks a free port.
    pty : bool
        Serve on a pseudo-terminal instead of TCP.

    Yields
    ------
    FirmwareServer
        ``server.url`` is the pyserial URL, ``server.sim`` the simulator.
    """
    server = FirmwareServer(sim, host=host, port=port, pty=pty).start()
    try:
        yield server
    finally:
        server.close()
