"""grbl's line exchange over a :class:`~leafprobe.devices._serial_io.SerialLine`, timed on one clock.

:class:`GrblStream` sends lines and matches each ``ok``/``error:N`` to the oldest unacknowledged
line; :meth:`GrblStream.run` streams by character counting (the sum of the lengths of the
unacknowledged lines never exceeds the RX buffer) or sends one line at a time, and polls ``?``
while motion is pending. It raises:

- :class:`Desync` when the stream is out of step (a lost, late or garbled line),
- :class:`Rejected` for the first ``error:N`` of a batch,
- :class:`Lost` for what means the position is lost (``ALARM:N``, the reset banner, ``error:9``,
  an ``Alarm`` state, or a stop request),
- :class:`~leafprobe.devices._serial_io.LinkLostError` when the port fails.

**One clock.** Every deadline and silence limit is on the injected clock. A clock that moves by
itself (wall time, a scaled clock) advances during each read; a virtual one
(:class:`~leafprobe.clock.SimClock`) is advanced here by the read timeout after each empty read,
and, while a motion is pending, by a further fast-forward step to let the simulated machine move.
Waits for an answer and silence are measured in *listening time*: the clock time spent in reads,
at most one read timeout per read, so a clock the simulator itself jumps forward
(a dwell) or a slow read on a loaded machine does not count as grbl's silence.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Callable

from leafprobe.clock import Clock
from leafprobe.devices._serial_io import SerialLine
from leafprobe.devices.cnc.grbl_protocol import (
    Alarm,
    Banner,
    Error,
    Event,
    GRBL_ALARMS,
    Garbage,
    Ok,
    Status,
    parse_line,
)

__all__ = ["GrblStream", "Desync", "Rejected", "Lost"]

logger = logging.getLogger(__name__)


class Desync(Exception):
    """The line stream is out of step (a lost, delayed or garbled line): re-synchronise."""


class Rejected(Exception):
    """grbl answered ``error:N`` to a line of the batch.

    Parameters
    ----------
    code : int
        grbl's error code.
    """

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


class Lost(Exception):
    """Something that means grbl's position is lost (the message says what)."""


class GrblStream:
    """Send lines to grbl and collect its answers, on one clock.

    Parameters
    ----------
    link : SerialLine
        The open-able serial line (terminators ``\\r``, NUL and spaces are stripped).
    clock : Clock
        The only time base.
    timeout_s : float
        Longest listening time for an answer that should come at once, seconds.
    poll_interval_s : float
        ``?`` period while motion is pending, seconds of clock time.
    stop_requested : callable
        ``stop_requested() -> bool``: checked on every turn; True raises :class:`Lost`.
    """

    def __init__(self, link: SerialLine, clock: Clock, *, timeout_s: float, poll_interval_s: float,
                 stop_requested: Callable[[], bool]) -> None:
        self.link = link
        self.clock = clock
        self.timeout_s = float(timeout_s)
        self.poll_interval_s = float(poll_interval_s)
        self._stop_requested = stop_requested
        #: Lengths of the lines sent and not yet acknowledged, bytes.
        self.pending: deque[int] = deque()
        #: Usable RX buffer for character counting, bytes (``$I``'s figure minus one).
        self.rx_buffer_bytes = 127
        #: The last ``WCO`` seen, mm (for ``WPos`` reports).
        self.wco = None
        #: Every line written, for tests and debugging (real-time bytes excluded).
        self.sent_lines: list[str] = []
        self._virtual = False  # the clock only moves when slept (seen on the first empty read)
        #: Listening time of the last read, seconds.
        self.listened_s = 0.0

    # ------------------------------------------------------------------------------ bytes
    def send(self, line: str) -> int:
        """Write ``line`` + ``\\n``; returns its length in bytes."""
        n = self.link.write_line(line)
        self.sent_lines.append(line)
        return n

    def realtime(self, byte: bytes) -> None:
        """Write a real-time command (``?``, ``!``, ``~``, ``0x18``); it bypasses grbl's buffer."""
        self.link.write(byte)

    def read_event(self) -> Event | None:
        """The next event, or None after one read timeout (a virtual clock is then advanced by
        the read timeout). :attr:`listened_s` is the listening time of this read."""
        t0 = self.clock.time()
        line = self.link.read_line()
        if line is None:
            self._virtual = self.clock.time() - t0 < 0.5 * self.link.read_timeout_s
            if self._virtual:
                self.clock.sleep(self.link.read_timeout_s)
        self.listened_s = min(self.clock.time() - t0, self.link.read_timeout_s)
        if line is None:
            return None
        event = parse_line(line)
        if isinstance(event, Status) and event.report.wco is not None:
            self.wco = event.report.wco
        return event

    def check_push(self, event: Event) -> None:
        """Raise :class:`Lost` on the messages that mean the position is lost."""
        if isinstance(event, Alarm):
            raise Lost(f"grbl alarm {event.code} ({GRBL_ALARMS.get(event.code, 'unknown')})")
        if isinstance(event, Banner):
            raise Lost("grbl was reset (welcome banner)")
        if isinstance(event, Garbage):
            logger.debug("%s: ignored unreadable line %r", self.link.name, event.text)

    def wait(self, accept: Callable[[Event], bool], timeout_s: float | None = None) -> Event | None:
        """Read until ``accept(event)``; return that event, or None after ``timeout_s`` of
        listening time (default :attr:`timeout_s`). Other events are returned to nobody."""
        budget = self.timeout_s if timeout_s is None else timeout_s
        while budget > 0:
            event = self.read_event()
            budget -= self.listened_s
            if event is not None and accept(event):
                return event
        return None

    # ----------------------------------------------------------------------------- batches
    def run(self, lines: list[str], *, motion_s: float, stream: bool = False, homing: bool = False) -> None:
        """Send ``lines`` and wait for one response each (character counting if ``stream``).

        Parameters
        ----------
        lines : list of str
            G-code lines.
        motion_s : float
            Estimated duration of the motion they command, seconds (the batch may take twice
            that plus :attr:`timeout_s`).
        stream : bool
            Keep several lines in grbl's RX buffer at once.
        homing : bool
            The batch is ``$H`` (grbl stays silent while homing; ``Alarm`` is expected before).

        Raises
        ------
        Desync, Rejected, Lost, LinkLostError
        """
        todo = deque(lines)
        errors: list[int] = []
        self.pending.clear()
        now = self.clock.time()
        deadline = now + 2.0 * motion_s + self.timeout_s
        listened_since_rx = 0.0  # listening time without a byte from grbl
        listened_since_tx = 0.0
        last_poll = now
        calm = 0  # consecutive reports showing no activity while responses are pending
        busy = {"Home"} if homing else {"Run", "Jog"}
        step = max(self.poll_interval_s, motion_s / 20.0)
        while todo or self.pending:
            if self._stop_requested():
                raise Lost("stop() was called")
            while todo and (not self.pending or (stream and sum(self.pending) + len(todo[0]) + 1 <= self.rx_buffer_bytes)):
                self.pending.append(self.send(todo.popleft()))
                listened_since_tx = 0.0
            event = self.read_event()
            if event is not None:
                listened_since_rx = 0.0
                if isinstance(event, (Ok, Error)):
                    if not self.pending:
                        raise Desync("unexpected response")
                    self.pending.popleft()
                    if isinstance(event, Error):
                        if event.code == 9:
                            raise Lost("grbl is locked in alarm (error:9)")
                        errors.append(event.code)
                elif isinstance(event, Status):
                    if event.report.state == "Alarm" and not homing:
                        raise Lost("grbl is in the Alarm state")
                    calm = 0 if event.report.state in busy else calm + 1
                else:
                    self.check_push(event)
                continue
            listened_since_rx += self.listened_s
            listened_since_tx += self.listened_s
            self._wait_for_machine(step)
            now = self.clock.time()
            if now > deadline:
                raise Desync(f"no response within {2.0 * motion_s + self.timeout_s:.1f} s")
            if not homing and listened_since_rx > self.timeout_s:
                raise Desync(f"grbl silent for {self.timeout_s} s")
            if calm >= 3 and listened_since_tx > self.timeout_s:
                raise Desync("responses lost while grbl is idle")
            if now - last_poll >= self.poll_interval_s * 0.999:
                self.realtime(b"?")
                last_poll = now
        if errors:
            raise Rejected(errors[0])

    def _wait_for_machine(self, step: float) -> None:
        """After an empty read during a batch: fast-forward a virtual clock by the rest of
        ``step`` so the simulated machine moves; a clock that moves by itself is not slept (the
        next read listens)."""
        if self._virtual and step > self.link.read_timeout_s:
            self.clock.sleep(step - self.link.read_timeout_s)
