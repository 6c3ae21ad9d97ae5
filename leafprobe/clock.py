"""Injected clocks, so that a simulated run can go faster than real time.

Devices, simulators and sequences take a ``clock`` argument instead of calling :mod:`time`.
:class:`RealClock` is wall time; :class:`SimClock` is virtual time whose ``sleep`` returns at once
after advancing the clock (optionally also sleeping a fraction of the time for real).
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

__all__ = ["Clock", "RealClock", "SimClock"]


class Clock(Protocol):
    """What leafprobe needs of a clock: a monotonic time in seconds and a sleep."""

    def time(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class RealClock:
    """Wall time (``time.monotonic``)."""

    def time(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock:
    """Virtual time in seconds, thread-safe.

    Parameters
    ----------
    speedup : float
        How much faster than real time the clock runs: ``sleep(s)`` advances the clock by ``s`` and
        sleeps ``s / speedup`` for real. ``float('inf')`` (the default) never really sleeps.
    start : float
        Initial time in seconds.
    """

    def __init__(self, speedup: float = float("inf"), start: float = 0.0) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = speedup
        self._now = start
        self._lock = threading.Lock()

    def time(self) -> float:
        with self._lock:
            return self._now

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self.speedup != float("inf"):
            time.sleep(seconds / self.speedup)
        with self._lock:
            self._now += seconds

    def advance(self, seconds: float) -> None:
        """Move the clock forward without sleeping."""
        with self._lock:
            self._now += max(0.0, seconds)
