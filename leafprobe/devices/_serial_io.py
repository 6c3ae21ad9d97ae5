"""Line reading over any pyserial port, shared by the serial drivers (grbl, gimbal, Ambit).

pyserial's ``in_waiting`` is 0 or 1 on ``socket://`` ports and ``read(n)`` waits for all ``n``
bytes, so reading "what has arrived" needs a blocking 1-byte read followed by a non-blocking read
of the rest (timeout 0); :func:`read_available` does that.
"""

from __future__ import annotations

import serial

__all__ = ["read_available", "LineBuffer"]


def read_available(ser: serial.SerialBase, read_timeout_s: float) -> bytes:
    """Bytes that arrive within ``read_timeout_s`` (all of them once the first one is there).

    Raises whatever the port raises (``serial.SerialException``, ``OSError``).
    """
    first = ser.read(1)
    if not first:
        return b""
    ser.timeout = 0
    try:
        rest = ser.read(1 << 16)
    finally:
        ser.timeout = read_timeout_s
    return first + rest


class LineBuffer:
    """Accumulates bytes and hands out complete lines (``\\n``-terminated)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._scanned = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def pop_line(self) -> bytes | None:
        """The next complete line without its ``\\n``, or None."""
        i = self._buf.find(b"\n", self._scanned)
        if i < 0:
            self._scanned = len(self._buf)
            return None
        line = bytes(self._buf[:i])
        del self._buf[: i + 1]
        self._scanned = 0
        return line

    def clear(self) -> None:
        self._buf.clear()
        self._scanned = 0

    def __bool__(self) -> bool:
        return bool(self._buf)


def close_in_background(port: serial.SerialBase) -> None:
    """Close a broken port without waiting for it (pyserial's socket close sleeps 0.3 s)."""
    import threading

    def close() -> None:
        try:
            port.close()
        except (OSError, serial.SerialException):
            pass

    threading.Thread(target=close, name="close-broken-port", daemon=True).start()


def open_port(factory, url: str, *, baudrate: int, read_timeout_s: float, write_timeout_s: float,
              what: str, name: str) -> serial.SerialBase:
    """Open ``url`` with ``factory`` (``serial.serial_for_url`` or a test double).

    Raises
    ------
    DeviceError
        The port cannot be opened; the message names the device, what it is and the URL.
    """
    from leafprobe.errors import DeviceError

    try:
        return factory(url, baudrate=baudrate, timeout=read_timeout_s, write_timeout=write_timeout_s)
    except (OSError, serial.SerialException, ValueError) as err:
        raise DeviceError(f"{name}: cannot open {what} port {url!r}: {err}") from None


def close_port(port: serial.SerialBase | None, url: str) -> None:
    """Close a port, ignoring errors; socket ports are closed in the background."""
    if port is None:
        return
    if str(url).startswith("socket://"):
        close_in_background(port)  # pyserial's socket close sleeps 0.3 s
        return
    try:
        port.close()
    except (OSError, serial.SerialException):
        pass
