"""Fault injection shared by the byte-level firmware simulators.

A :class:`FaultConfig` says how often and which faults happen; a :class:`FaultInjector` draws
them from a seeded generator and counts what it injected, so a test can report the statistics.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FaultConfig", "FaultInjector", "FAULT_KINDS"]

#: Every fault kind a simulator knows. ``drop``/``garble`` corrupt one byte of a message (either
#: direction), ``delay`` holds a message back, ``disconnect`` closes the connection (the device
#: then reboots on the next connection, as an Arduino does when its port is opened), ``alarm``
#: raises a spontaneous device alarm (grbl: ``ALARM:1`` hard limit), ``reset`` reboots the device
#: (banner; the position is lost).
FAULT_KINDS = ("drop", "garble", "delay", "disconnect", "alarm", "reset")

#: Bytes a garbled byte may become: printable ASCII without the grbl real-time characters, so a
#: garble corrupts a message but never forges a control byte or a line break.
_GARBLE_ALPHABET = bytes(b for b in range(0x20, 0x7F) if b not in b"?!~")


@dataclass(frozen=True)
class FaultConfig:
    """How a simulator misbehaves.

    Parameters
    ----------
    rate : float
        Probability, per message (a command line received or a reply line sent), that a fault is
        injected. 0 disables faults.
    seed : int
        Seed of the fault generator: a run with the same seed and the same traffic injects the
        same faults.
    kinds : tuple of str
        The fault kinds to draw from (a subset of :data:`FAULT_KINDS`), uniformly.
    delay_s : float
        How long a ``delay`` fault holds a message back, real seconds.
    """

    rate: float = 0.0
    seed: int = 0
    kinds: tuple[str, ...] = FAULT_KINDS
    delay_s: float = 0.02

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"FaultConfig.rate must be in [0, 1], got {self.rate}")
        unknown = set(self.kinds) - set(FAULT_KINDS)
        if unknown:
            raise ValueError(f"unknown fault kinds {sorted(unknown)}; allowed: {FAULT_KINDS}")
        if self.delay_s < 0:
            raise ValueError(f"FaultConfig.delay_s must be >= 0, got {self.delay_s}")


@dataclass
class FaultInjector:
    """Draws faults for one simulator (thread-safe) and counts them in :attr:`counts`.

    Parameters
    ----------
    config : FaultConfig
        The fault rates.
    counts : collections.Counter
        Faults injected so far, per kind.
    """

    config: FaultConfig = field(default_factory=FaultConfig)
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.config.seed)
        self._lock = threading.Lock()

    def reconfigure(self, config: FaultConfig) -> None:
        """Switch to another configuration (and reseed), e.g. to turn faults on after setup."""
        with self._lock:
            self.config = config
            self._rng = np.random.default_rng(config.seed)

    def draw(self, allowed: tuple[str, ...]) -> str | None:
        """A fault kind among ``allowed`` (and the configured kinds), or None (no fault)."""
        with self._lock:
            kinds = [k for k in self.config.kinds if k in allowed]
            if not kinds or self.config.rate <= 0 or self._rng.random() >= self.config.rate:
                return None
            kind = kinds[int(self._rng.integers(len(kinds)))]
            self.counts[kind] += 1
            return kind

    def corrupt(self, data: bytes, kind: str, *, keep_last: bool = True) -> bytes:
        """``data`` with one byte dropped or garbled (``kind`` is ``drop`` or ``garble``).

        ``keep_last`` protects the final byte (the line terminator) from garbling; dropping it is
        still possible, which merges two lines as a real lost byte would.
        """
        if not data:
            return data
        with self._lock:
            if kind == "drop":
                i = int(self._rng.integers(len(data)))
                return data[:i] + data[i + 1 :]
            n = len(data) - 1 if keep_last and len(data) > 1 else len(data)
            i = int(self._rng.integers(n))
            b = _GARBLE_ALPHABET[int(self._rng.integers(len(_GARBLE_ALPHABET)))]
            if b == data[i]:
                b = _GARBLE_ALPHABET[(_GARBLE_ALPHABET.index(b) + 1) % len(_GARBLE_ALPHABET)]
            return data[:i] + bytes([b]) + data[i + 1 :]
