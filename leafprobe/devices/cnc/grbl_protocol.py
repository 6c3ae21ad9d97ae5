"""grbl v1.1's serial protocol, pure: no port, no clock (``../shared/reference/robotics.md`` §3).

- :func:`parse_line` turns one received line into a typed event (:class:`Ok`, :class:`Error`,
  :class:`Alarm`, :class:`Banner`, :class:`Status`, :class:`Message`, :class:`Setting`,
  :class:`Garbage`).
- :func:`parse_status` reads a ``<State|MPos:...|...>`` report by key into :class:`GrblStatus`.
- :class:`GrblSettings` is the machine as ``$$`` describes it (rates, accelerations, travel,
  steps/mm, homing), with units in the field names; the settings a driver cannot work without
  are required, the optional ones have one documented default each.
- :func:`estimate_move_time` and :meth:`GrblSettings.homing_time_s` give motion durations.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Mapping, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "GRBL_ERRORS", "GRBL_ALARMS", "GrblStatus", "GrblSettings", "parse_status", "parse_line", "estimate_move_time",
    "Ok", "Error", "Alarm", "Banner", "Status", "Message", "Setting", "Garbage", "Event", "describe_error",
]

#: grbl v1.1 error codes (``doc/csv/error_codes_en_US.csv``), the ones worth a message.
GRBL_ERRORS = {
    1: "expected command letter",
    2: "bad number format",
    3: "invalid '$' statement",
    4: "negative value",
    5: "homing not enabled",
    8: "command needs the Idle state",
    9: "G-code locked out during alarm or jog",
    11: "line too long",
    15: "jog target exceeds machine travel",
    16: "invalid jog command",
    20: "unsupported command",
    21: "modal group violation",
    22: "feed rate not set",
    25: "repeated word",
    28: "value word missing",
    30: "G53 needs G0 or G1",
    31: "axis words without a command using them",
}
#: grbl v1.1 alarm codes.
GRBL_ALARMS = {
    1: "hard limit triggered",
    2: "soft limit: target outside the machine travel",
    3: "reset while in motion",
    4: "probe fail",
    5: "probe fail",
    6: "homing fail: reset during the cycle",
    7: "homing fail: door opened",
    8: "homing fail: pull-off did not clear the switch",
    9: "homing fail: switch not found",
}

_STATES = {"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"}
_NUM = r"-?\d+\.\d+"
_XYZ = re.compile(rf"({_NUM}),({_NUM}),({_NUM})")
_STATUS = re.compile(r"<([A-Za-z]+)(?::(\d))?((?:\|[A-Za-z]+:[^|<>]*)*)>")
_BANNER = re.compile(r"Grbl \S+ \['\$' for help\]")
_SETTING = re.compile(r"\$(\d+)=(-?\d+(?:\.\d+)?)")
_ERROR = re.compile(r"error:(\d+)")
_ALARM = re.compile(r"ALARM:(\d+)")


def describe_error(code: int) -> str:
    """``error:N (meaning)``.

    Parameters
    ----------
    code : int
        grbl's error code.
    """
    return f"error:{code} ({GRBL_ERRORS.get(code, 'see grbl error codes')})"


# ------------------------------------------------------------------------------ status reports
@dataclass(frozen=True)
class GrblStatus:
    """A parsed grbl status report.

    Parameters
    ----------
    state : str
        ``Idle``, ``Run``, ``Hold``, ``Jog``, ``Alarm``, ``Door``, ``Check``, ``Home`` or ``Sleep``.
    substate : int or None
        The code after the colon (``Hold:0`` -> 0).
    mpos, wpos, wco : (3,) float64 ndarray or None
        Machine position, work position and work coordinate offset in mm, when reported.
    fields : dict of str to str
        Every ``key:value`` field as reported (``Bf``, ``FS``, ``Pn``, ``Ov``, ...).
    """

    state: str
    substate: int | None
    mpos: NDArray[np.float64] | None
    wpos: NDArray[np.float64] | None
    wco: NDArray[np.float64] | None
    fields: dict[str, str] = field(default_factory=dict)

    def machine_position(self, wco: NDArray[np.float64] | None = None) -> NDArray[np.float64] | None:
        """``MPos`` in mm, or ``WPos + WCO`` (this report's WCO, else ``wco``); None if unknown."""
        if self.mpos is not None:
            return self.mpos
        offset = self.wco if self.wco is not None else wco
        if self.wpos is not None and offset is not None:
            return self.wpos + offset
        return None


def parse_status(line: str) -> GrblStatus:
    """Parse a status report such as ``<Idle|MPos:0.000,0.000,0.000|FS:0,0>``.

    Fields after the state are read as ``key:value`` pairs in any order, as the grbl interface
    document requires.

    Parameters
    ----------
    line : str
        One line, without its terminator.

    Returns
    -------
    GrblStatus

    Raises
    ------
    ValueError
        The line is not a well-formed status report (unknown state, a position field that is not
        three numbers, a repeated field).
    """
    m = _STATUS.fullmatch(line.strip())
    if m is None or m.group(1) not in _STATES:
        raise ValueError(f"not a grbl status report: {line!r}")
    fields: dict[str, str] = {}
    for item in m.group(3).split("|")[1:]:
        key, _, value = item.partition(":")
        if key in fields:
            raise ValueError(f"repeated field {key!r} in status report {line!r}")
        fields[key] = value
    vectors: dict[str, NDArray[np.float64] | None] = {}
    for key in ("MPos", "WPos", "WCO"):
        if key in fields:
            xyz = _XYZ.fullmatch(fields[key])
            if xyz is None:
                raise ValueError(f"bad {key} field {fields[key]!r} in status report {line!r}")
            vectors[key] = np.array([float(v) for v in xyz.groups()])
        else:
            vectors[key] = None
    if vectors["MPos"] is None and vectors["WPos"] is None:
        raise ValueError(f"status report without MPos or WPos: {line!r}")
    sub = m.group(2)
    return GrblStatus(m.group(1), int(sub) if sub is not None else None, vectors["MPos"], vectors["WPos"],
                      vectors["WCO"], fields)


# ------------------------------------------------------------------------------------ events
@dataclass(frozen=True)
class Ok:
    """``ok``: the oldest unacknowledged line was executed (or queued)."""


@dataclass(frozen=True)
class Error:
    """``error:N``: the oldest unacknowledged line was rejected.

    Parameters
    ----------
    code : int
        grbl's error code.
    """

    code: int


@dataclass(frozen=True)
class Alarm:
    """``ALARM:N``: a critical event; the position is lost.

    Parameters
    ----------
    code : int
        grbl's alarm code.
    """

    code: int


@dataclass(frozen=True)
class Banner:
    """The welcome banner: grbl was reset; the position is lost."""


@dataclass(frozen=True)
class Status:
    """A status report (the answer to ``?``).

    Parameters
    ----------
    report : GrblStatus
        The parsed report.
    """

    report: GrblStatus


@dataclass(frozen=True)
class Message:
    """A bracketed feedback message (``[GC:...]``, ``[OPT:...]``, ``[MSG:...]``), brackets removed.

    Parameters
    ----------
    text : str
        The message without its brackets.
    """

    text: str


@dataclass(frozen=True)
class Setting:
    """One ``$N=value`` line of ``$$``.

    Parameters
    ----------
    number : int
        Setting number ``N`` of ``$N``.
    value : float
        Its value.
    """

    number: int
    value: float


@dataclass(frozen=True)
class Garbage:
    """A line that is none of the above (a garbled one).

    Parameters
    ----------
    text : str
        The line as received.
    """

    text: str


Event = Union[Ok, Error, Alarm, Banner, Status, Message, Setting, Garbage]


def parse_line(line: str) -> Event:
    """The event one received line (terminator and padding stripped) stands for.

    Parameters
    ----------
    line : str
        One received line.
    """
    if line == "ok":
        return Ok()
    if not line:
        return Garbage(line)
    m = _ERROR.fullmatch(line)
    if m:
        return Error(int(m.group(1)))
    m = _ALARM.fullmatch(line)
    if m:
        return Alarm(int(m.group(1)))
    if _BANNER.fullmatch(line):
        return Banner()
    if line.startswith("<"):
        try:
            return Status(parse_status(line))
        except ValueError:
            return Garbage(line)
    if line.startswith("[") and line.endswith("]"):
        return Message(line[1:-1])
    m = _SETTING.fullmatch(line)
    if m:
        return Setting(int(m.group(1)), float(m.group(2)))
    return Garbage(line)


# ---------------------------------------------------------------------------------- settings
#: ``$N`` numbers without which the driver cannot check limits or time motions.
REQUIRED_SETTINGS = (110, 111, 112, 120, 121, 122, 130, 131, 132)


@dataclass(frozen=True)
class GrblSettings:
    """The machine as grbl's ``$$`` describes it. Units in the names (mm, mm/min, mm/s²).

    Parameters
    ----------
    max_rate_mm_min : (3,) ndarray
        ``$110``-``$112``.
    accel_mm_s2 : (3,) ndarray
        ``$120``-``$122``.
    travel_mm : (3,) ndarray
        ``$130``-``$132``.
    steps_per_mm : (3,) ndarray
        ``$100``-``$102`` (default 250 steps/mm, grbl's own default, when not reported).
    soft_limits : bool
        ``$20``.
    homing : bool
        ``$22``.
    homing_feed_mm_min, homing_seek_mm_min, homing_pulloff_mm : float
        ``$24``, ``$25``, ``$27`` (grbl's defaults 25, 500, 1 when not reported).
    raw : dict of int to float
        Every ``$N`` as read.
    """

    max_rate_mm_min: NDArray[np.float64]
    accel_mm_s2: NDArray[np.float64]
    travel_mm: NDArray[np.float64]
    steps_per_mm: NDArray[np.float64]
    soft_limits: bool
    homing: bool
    homing_feed_mm_min: float
    homing_seek_mm_min: float
    homing_pulloff_mm: float
    raw: dict[int, float] = field(default_factory=dict, compare=False)

    @classmethod
    def from_dict(cls, settings: Mapping[int, float]) -> "GrblSettings":
        """From ``{N: value}`` (the ``$N=value`` lines of ``$$``).

        Raises
        ------
        ValueError
            A required setting (``$110``-``$112``, ``$120``-``$122``, ``$130``-``$132``) is missing
            or one of them is not positive.
        """
        missing = [n for n in REQUIRED_SETTINGS if n not in settings]
        if missing:
            raise ValueError("grbl did not report " + ", ".join(f"${n}" for n in missing))
        bad = [n for n in REQUIRED_SETTINGS if not settings[n] > 0]
        if bad:
            raise ValueError("grbl settings must be positive: " + ", ".join(f"${n}={settings[n]}" for n in bad))

        def axes(first: int, default: float | None = None) -> NDArray[np.float64]:
            return np.array([float(settings.get(first + i, default)) for i in range(3)])  # type: ignore[arg-type]

        return cls(
            max_rate_mm_min=axes(110), accel_mm_s2=axes(120), travel_mm=axes(130), steps_per_mm=axes(100, 250.0),
            soft_limits=bool(settings.get(20, 0)), homing=bool(settings.get(22, 0)),
            homing_feed_mm_min=max(float(settings.get(24, 25.0)), 1.0),
            homing_seek_mm_min=max(float(settings.get(25, 500.0)), 1.0),
            homing_pulloff_mm=float(settings.get(27, 1.0)), raw=dict(settings),
        )

    @property
    def max_speed_mm_min(self) -> float:
        """The fastest axis, mm/min (the fastest feed grbl runs)."""
        return float(np.max(self.max_rate_mm_min))

    @property
    def position_tolerance_mm(self) -> NDArray[np.float64]:
        """Half a step plus grbl's 3-decimal rounding, mm per axis."""
        return 0.5 / self.steps_per_mm + 1.5e-3

    def homing_time_s(self) -> float:
        """An upper estimate of the homing cycle, seconds (seek over the travel, 6 pull-offs at
        the locate feed, 10 s of margin)."""
        seek, feed = self.homing_seek_mm_min / 60.0, self.homing_feed_mm_min / 60.0
        travel = self.travel_mm
        return float((travel[2] + max(travel[0], travel[1])) / seek + 6 * self.homing_pulloff_mm / feed + 10.0)

    def longest_motion_s(self) -> float:
        """Longest time a motion across the whole travel can take at the slowest axis' rate, seconds."""
        return float(np.sum(self.travel_mm)) / max(float(np.min(self.max_rate_mm_min)) / 60.0, 1e-3)

    def in_machine_space(self, pos_mm: NDArray[np.float64]) -> bool:
        """Whether a reported machine position (mm) can be true: after homing (``$22=1``) grbl's
        machine space is ``[-$130, 0] x [-$131, 0] x [-$132, 0]``."""
        if not self.homing:
            return True
        tol = self.position_tolerance_mm
        return bool(np.all((pos_mm >= -self.travel_mm - tol) & (pos_mm <= tol)))

    def move_time_s(self, start_mm: ArrayLike, end_mm: ArrayLike, feed_mm_min: float) -> float:
        """:func:`estimate_move_time` with this machine's rates and accelerations."""
        return estimate_move_time(start_mm, end_mm, feed_mm_min, self.max_rate_mm_min, self.accel_mm_s2)


def estimate_move_time(
    start_mm: ArrayLike,
    end_mm: ArrayLike,
    feed_mm_min: float,
    max_rate_mm_min: ArrayLike,
    accel_mm_s2: ArrayLike,
) -> float:
    """Duration of one straight grbl move, seconds (trapezoid from rest to rest).

    grbl limits the speed and the acceleration of a block by each axis' limits divided by that
    axis' share of the direction vector.

    Parameters
    ----------
    start_mm, end_mm : (3,) array_like
        Machine positions, mm.
    feed_mm_min : float
        Requested feed, mm/min (``inf`` for a rapid ``G0``).
    max_rate_mm_min : (3,) array_like
        ``$110``-``$112``, mm/min.
    accel_mm_s2 : (3,) array_like
        ``$120``-``$122``, mm/s².

    Returns
    -------
    float
        Seconds; 0 for a null move.
    """
    d = np.asarray(end_mm, float) - np.asarray(start_mm, float)
    length = float(np.linalg.norm(d))
    if length == 0.0:
        return 0.0
    u = np.abs(d) / length
    nz = u > 1e-12
    rate = np.asarray(max_rate_mm_min, float)[nz] / 60.0 / u[nz]
    acc = np.asarray(accel_mm_s2, float)[nz] / u[nz]
    v = min(float(np.min(rate)), feed_mm_min / 60.0)
    a = float(np.min(acc))
    if v * v / a >= length:  # triangle profile
        return 2.0 * math.sqrt(length / a)
    return length / v + v / a
