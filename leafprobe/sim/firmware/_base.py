"""What every byte-level firmware simulator shares: line framing, output, faults, a worker thread.

A simulator is attached to one host connection at a time by a server
(:mod:`leafprobe.sim.firmware.server`). Bytes from the host go to :meth:`FirmwareSim.receive`
(the server's reader thread); complete lines are queued for the simulator's worker thread, which
runs :meth:`FirmwareSim.handle_line`; replies go out through :meth:`FirmwareSim.emit`. Faults
(:class:`FaultConfig`) are applied at these two points: one draw per received line (corrupt it,
delay it, or trigger an event: disconnect, alarm, reset) and one per emitted line (corrupt or
delay it).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Callable, Protocol

from leafprobe.clock import Clock, SimClock
from leafprobe.sim.firmware._faults import FaultConfig, FaultInjector

__all__ = ["FirmwareSim", "Link", "ScaledClock"]

logger = logging.getLogger(__name__)


class Link(Protocol):
    """The host connection as a simulator sees it."""

    #: Whether :meth:`disconnect` really drops the connection (a socket can; a pty cannot).
    can_disconnect: bool

    def write(self, data: bytes) -> None: ...

    def disconnect(self) -> None: ...


class ScaledClock:
    """Wall time running ``speedup`` times faster (for a simulator in another process than its host).

    Parameters
    ----------
    speedup : float
        Virtual seconds per real second (> 0).
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()

    def time(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speedup)


_EVENTS = ("delay", "disconnect", "alarm", "reset")


class FirmwareSim:
    """Base class of the firmware simulators (grbl, gimbal, Ambit).

    Parameters
    ----------
    clock : Clock, optional
        Time base of the simulated device (motion, sampling). Default: a :class:`SimClock`
        (virtual time, never sleeps): share it with the driver under test to run faster than real
        time.
    faults : FaultConfig, optional
        Fault injection (default: none). Change it later with ``sim.faults.reconfigure(...)``.
    rx_buffer_size : int, optional
        Bytes the device's serial receive buffer holds; bytes arriving when it is full are lost
        (counted in :attr:`rx_overflows`). None: unlimited.
    eol : bytes
        Line terminator of replies.
    """

    #: Name used in log messages.
    kind = "firmware"

    def __init__(
        self,
        *,
        clock: Clock | None = None,
        faults: FaultConfig | None = None,
        rx_buffer_size: int | None = None,
        eol: bytes = b"\r\n",
    ) -> None:
        self.clock: Clock = clock if clock is not None else SimClock()
        self.faults = FaultInjector(faults or FaultConfig())
        self.rx_buffer_size = rx_buffer_size
        self.eol = eol
        #: Real seconds between a host connection and :meth:`on_connect` (the boot banner); a
        #: pyserial ``socket://`` port flushes what arrives while it opens.
        self.boot_delay_s = 0.05
        #: Bytes lost because the receive buffer was full.
        self.rx_overflows = 0
        #: Highest fill of the receive buffer seen, bytes.
        self.rx_high_water = 0
        #: Every line received and handled (after faults), for tests.
        self.received_lines: list[bytes] = []
        self._link: Link | None = None
        self._out_lock = threading.Lock()
        self._state_lock = threading.RLock()
        self._partial = bytearray()
        self._rx_fill = 0
        self._rx_cond = threading.Condition()
        self._lines: "queue.Queue[tuple[bytes, str | None, int] | None]" = queue.Queue()
        self._generation = 0
        self._worker: threading.Thread | None = None
        self._running = False

    # ------------------------------------------------------------------ lifecycle (server side)
    def start(self) -> None:
        """Start the worker thread (the server calls this)."""
        if self._running:
            return
        self._running = True
        self._worker = threading.Thread(target=self._work, name=f"fake-{self.kind}", daemon=True)
        self._worker.start()

    def stop(self) -> None:
        """Stop the worker thread."""
        self._running = False
        self._lines.put(None)
        if self._worker is not None:
            self._worker.join(timeout=5)
        self._worker = None

    def attach(self, link: Link) -> None:
        """A host connected: the device boots (subclasses emit their banner in :meth:`on_boot`)."""
        time.sleep(self.boot_delay_s)  # a board resetting on DTR takes a moment to boot
        with self._state_lock:
            self._flush_input()
            self._link = link
            self.on_connect()

    def detach(self) -> None:
        """The host went away."""
        with self._state_lock:
            self._link = None
            self._flush_input()

    # ---------------------------------------------------------------------------- host -> device
    def receive(self, data: bytes) -> None:
        """Bytes from the host (called by the server's reader thread)."""
        for b in data:
            if self.intercept(b):
                continue
            with self._rx_cond:
                if self.rx_buffer_size is not None and self._rx_fill >= self.rx_buffer_size:
                    self.rx_overflows += 1
                    continue
                self._rx_fill += 1
                self.rx_high_water = max(self.rx_high_water, self._rx_fill)
                self._partial.append(b)
                if b != 0x0A:
                    continue
                line = bytes(self._partial)
                self._partial.clear()
            kind = self.faults.draw(("drop", "garble") + _EVENTS)
            if kind in ("drop", "garble"):
                bad = self.faults.corrupt(line, kind)
                if not bad.endswith(b"\n"):  # the line break was lost: merge with the next line
                    with self._rx_cond:
                        self._partial[:0] = bad
                    continue
                line, kind = bad, None
            self._lines.put((line, kind, self._generation))

    def intercept(self, byte: int) -> bool:
        """Handle a real-time byte before it reaches the receive buffer; True if consumed."""
        return False

    def _flush_input(self) -> None:
        """Forget every byte received but not yet handled (reset, alarm, reconnect)."""
        with self._rx_cond:
            self._generation += 1
            self._partial.clear()
            self._rx_fill = 0
            self._rx_cond.notify_all()

    def _work(self) -> None:
        while self._running:
            item = self._lines.get()
            if item is None:
                break
            line, event, generation = item
            if generation != self._generation:
                continue  # flushed by a reset while queued
            if not self.wait_ready(generation):
                continue
            with self._rx_cond:
                if generation != self._generation:
                    continue
                self._rx_fill = max(0, self._rx_fill - len(line))
            if event == "delay":
                time.sleep(self.faults.config.delay_s)
            elif event is not None:
                self.inject(event)
                if event in ("disconnect", "reset"):
                    continue  # the line was lost with the connection / the reboot
            try:
                text = line.decode("ascii", errors="replace").rstrip("\r\n")
                self.received_lines.append(line)
                self.handle_line(text)
            except Exception:  # a simulator bug must not kill the worker silently
                logger.exception("fake %s: error while handling %r", self.kind, line)

    def wait_ready(self, generation: int) -> bool:
        """Block until the device can take the next line off its buffer (grbl: critical alarm)."""
        return True

    # ---------------------------------------------------------------------------- device -> host
    def emit(self, line: str) -> None:
        """Send one reply line (with faults)."""
        data = line.encode("ascii") + self.eol
        kind = self.faults.draw(("drop", "garble", "delay"))
        with self._out_lock:
            if kind == "delay":
                time.sleep(self.faults.config.delay_s)
            elif kind is not None:
                data = self.faults.corrupt(data, kind)
                self.on_corrupted_output()
            link = self._link
            if link is None:
                return
            try:
                link.write(data)
            except OSError:
                pass

    def on_corrupted_output(self) -> None:
        """Called before a corrupted line goes out (simulators record it for tests)."""

    def inject(self, event: str) -> None:
        """Trigger a fault event: ``disconnect``, ``alarm`` or ``reset`` (subclasses extend)."""
        if event == "disconnect":
            link = self._link
            if link is not None and link.can_disconnect:
                self.detach()
                link.disconnect()
            else:
                self.inject("reset")
        elif event == "reset":
            with self._state_lock:
                self._flush_input()
                self.on_boot(power_up=True)

    # ---------------------------------------------------------------------- subclass interface
    def on_connect(self) -> None:
        """A host opened the port. Default: the device reboots (an Arduino Uno resets on DTR)."""
        self.on_boot(power_up=True)

    def on_boot(self, *, power_up: bool) -> None:
        """The device (re)boots: reset state, emit the banner."""

    def handle_line(self, line: str) -> None:
        """Execute one received line (without its terminator)."""
        raise NotImplementedError


# Convenience for subclasses: a callable type for emit.
Emit = Callable[[str], None]
