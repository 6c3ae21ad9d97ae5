"""The gimbal backend for the Feather M0 firmware protocol (Plant3DImager's gimbal board), below
the :class:`~leafprobe.devices.gimbal.frontend.Gimbal` frontend.

The firmware (``../shared/reference/robotics.md`` §5.2; simulated by
:class:`leafprobe.sim.firmware.FakeGimbal`) takes *relative* moves in degrees, ``"<pan> <tilt>\\n"``,
answers ``MOVING``, ``MOVING: PAN=<n> TILT=<m>`` progress lines (the last one with the executed
step totals), ``GOAL_REACHED`` (twice) and ``Movement completed``; ``HOME`` homes the tilt (and the
pan when the gimbal has a pan switch) and answers ``HOMING_COMPLETE``.

The driver keeps the absolute position as integer motor steps. An absolute target in radians is
rounded once to the nearest step; the relative command sends exactly the difference in steps,
written as ``(steps ± 0.25) / steps_per_degree`` degrees so that the firmware gets the same integer
whether it rounds or truncates. Rounding therefore never accumulates: 1000 moves of 0.1° and back
end on the starting step.

Safety: a move whose outcome is uncertain (no ``GOAL_REACHED``, executed steps differing from the
command, a lost connection while moving) raises :class:`PositionLostError`; the gimbal must then
be re-homed. A firmware that homes the tilt only (``pan_homing=False``, the original board) cannot
recover the pan: :meth:`FeatherGimbal.home` then drives the pan back to zero when the pan is
known, and otherwise declares the current pan to be zero and logs a warning.
"""

from __future__ import annotations

import math
import re
import time
from typing import TYPE_CHECKING, Callable

import serial

from leafprobe.clock import Clock, RealClock
from leafprobe.devices._base import require_connected
from leafprobe.devices.gimbal.base import GimbalBackend
from leafprobe.devices._serial_io import LinkLostError, SerialLine
from leafprobe.errors import DeviceError, DeviceTimeoutError, FirmwareError, PositionLostError

if TYPE_CHECKING:
    from leafprobe.config import RigConfig, SerialBackend

__all__ = ["FeatherGimbal", "encode_move"]

_PROGRESS = re.compile(r"MOVING: PAN=(-?\d+) TILT=(-?\d+)")


def encode_move(delta_steps: tuple[int, int], steps_per_deg: tuple[float, float]) -> str:
    """The firmware command for a relative move of exactly ``delta_steps`` (pan, tilt).

    Each angle is ``(n + 0.25 sign(n)) / steps_per_deg`` degrees with 4 decimals, which a
    firmware computing ``angle * steps_per_deg`` turns into ``n`` steps whether it rounds or
    truncates.

    Parameters
    ----------
    delta_steps : (int, int)
        Motor steps to move, pan and tilt.
    steps_per_deg : (float, float)
        Motor steps per degree of each axis.

    Returns
    -------
    str
        The command line without its terminator, e.g. ``"10.0350 -0.2250"``.

    Examples
    --------
    >>> encode_move((56, 0), (400 * 5 / 360, 400 / 360))
    '10.1250 0.0000'
    """
    parts = []
    for n, spd in zip(delta_steps, steps_per_deg):
        deg = 0.0 if n == 0 else (n + math.copysign(0.25, n)) / spd
        parts.append(f"{deg:.4f}")
    return " ".join(parts)


class FeatherGimbal(GimbalBackend):
    """A pan/tilt head on the Feather M0 stepper firmware.

    Parameters
    ----------
    port : str
        Serial device or pyserial URL (``socket://127.0.0.1:PORT`` for the simulator).
    pan_steps_per_rev, pan_microsteps, pan_gear : int, int, float
        Pan motor steps per motor revolution (400: 0.9° steppers), microsteps per step (1: the
        firmware's DOUBLE stepping), and motor revolutions per axis revolution (5:1).
    tilt_steps_per_rev, tilt_microsteps, tilt_gear : int, int, float
        The same for tilt (direct drive).
    rpm : float
        Motor speed of the firmware, used for the move timeouts.
    pan_homing : bool
        Whether the firmware's ``HOME`` also homes the pan axis.
    baudrate : int
        Serial speed (9600). 1200 is refused: opening a Feather at 1200 baud reboots it into its
        bootloader.
    timeout_s : float
        Longest wait for a reply that should come at once, seconds; also the slack added to
        move timeouts.
    clock : Clock, optional
        Time base for move timeouts (default: wall time); share the simulator's clock in tests.
    name : str
        Device name for messages and logs.
    retries : int
        Re-sends of a command the firmware answered as not executed (``Negligible angles``,
        ``ERROR``), and of ``HOME``.
    read_timeout_s : float
        Real-time granularity of serial reads, seconds.
    serial_factory : callable, optional
        Opens the port (default :func:`serial.serial_for_url`).
    """

    def __init__(
        self,
        port: str,
        *,
        pan_steps_per_rev: int = 400,
        pan_microsteps: int = 1,
        pan_gear: float = 5.0,
        tilt_steps_per_rev: int = 400,
        tilt_microsteps: int = 1,
        tilt_gear: float = 1.0,
        rpm: float = 30.0,
        pan_homing: bool = False,
        baudrate: int = 9600,
        timeout_s: float = 2.0,
        clock: Clock | None = None,
        name: str = "gimbal",
        retries: int = 2,
        read_timeout_s: float = 0.02,
        serial_factory: Callable[..., serial.SerialBase] | None = None,
    ) -> None:
        super().__init__(name)
        if baudrate == 1200:
            raise ValueError("baudrate 1200 reboots a Feather M0 into its bootloader; use 9600")
        for label, value in (("pan_gear", pan_gear), ("tilt_gear", tilt_gear), ("rpm", rpm), ("timeout_s", timeout_s)):
            if not value > 0:
                raise ValueError(f"{label} must be positive, got {value}")
        self.port = port
        #: Motor steps per degree, (pan, tilt).
        self.steps_per_deg = (
            pan_steps_per_rev * pan_microsteps * pan_gear / 360.0,
            tilt_steps_per_rev * tilt_microsteps * tilt_gear / 360.0,
        )
        self.step_rate = rpm / 60.0 * max(pan_steps_per_rev * pan_microsteps, tilt_steps_per_rev * tilt_microsteps)
        self.home_rate = 5.0 / 60.0 * tilt_steps_per_rev * tilt_microsteps
        self.pan_homing = pan_homing
        self.baudrate = baudrate
        self.timeout_s = float(timeout_s)
        self.clock: Clock = clock if clock is not None else RealClock()
        self.retries = int(retries)
        self._read_timeout_s = min(float(read_timeout_s), self.timeout_s)
        self._link = SerialLine(port, baudrate=baudrate, read_timeout_s=self._read_timeout_s,
                                write_timeout_s=max(self.timeout_s, 2.0), what="gimbal", name=name,
                                factory=serial_factory, logger=self.log)
        self._steps: tuple[int, int] | None = None  # None: position unknown
        self._pan_known = False
        #: Every command line written, for tests and debugging.
        self.sent_lines: list[str] = []

    @classmethod
    def from_config(cls, backend_config: "SerialBackend", rig_config: "RigConfig", *, clock: Clock | None = None) -> "FeatherGimbal":
        """Build the driver from the rig configuration (the device factory calls this).

        Parameters
        ----------
        backend_config : SerialBackend
            ``rig.gimbal``: port (or URL), baud rate, reply timeout.
        rig_config : RigConfig
            ``rig.gimbal_motors`` gives the stepper geometry (defaults when absent).
        clock : Clock, optional
            Time base (default: wall time).
        """
        motors = getattr(rig_config, "gimbal_motors", None)
        kwargs = {}
        if motors is not None:
            kwargs = dict(
                pan_steps_per_rev=motors.pan_steps_per_rev,
                pan_microsteps=motors.pan_microsteps,
                pan_gear=motors.pan_gear,
                tilt_steps_per_rev=motors.tilt_steps_per_rev,
                tilt_microsteps=motors.tilt_microsteps,
                tilt_gear=motors.tilt_gear,
                rpm=motors.rpm,
                pan_homing=motors.pan_homing,
            )
        return cls(backend_config.port, baudrate=backend_config.baudrate, timeout_s=backend_config.timeout_s, clock=clock, **kwargs)

    # ----------------------------------------------------------------------------- lifecycle
    def _connect(self) -> None:
        self._open()
        self._steps = None
        self._pan_known = False

    def _close(self) -> None:
        self._link.close()

    def _open(self) -> None:
        self._link.open()

    # ---------------------------------------------------------------------------- interface
    @property
    def is_homed(self) -> bool:
        """Whether the position is known."""
        return self._connected and self._steps is not None

    @require_connected
    def home(self) -> None:
        """Home the gimbal (``HOME``); afterwards the device position is (0, 0).

        Raises
        ------
        DeviceTimeoutError
            ``HOMING_COMPLETE`` did not come on any attempt.
        FirmwareError
            The firmware answered ``HOMING_FAILED`` on every attempt (limit switch not reached).
        """
        if not self.pan_homing and self._steps is not None and self._steps[0] != 0:
            try:
                self._move_steps((-self._steps[0], 0))
            except PositionLostError:
                pass
        pan_known = self.pan_homing or (self._steps is not None and self._steps[0] == 0)
        last: DeviceError | None = None
        for _ in range(self.retries + 1):
            try:
                if not self._link.is_open:
                    self._open()
                self._drain()
                self._send("HOME")
                tilt = abs(self._steps[1]) if self._steps is not None else 360 * self.steps_per_deg[1]
                budget = min(tilt / self.home_rate, 20.0) + 360.0 * self.steps_per_deg[0] / self.step_rate
                reply = self._wait_for(("HOMING_COMPLETE", "HOMING_FAILED"), motion_s=budget)
                if reply == "HOMING_COMPLETE":
                    if not pan_known:
                        self.log.warning("the firmware homes the tilt only and the pan was unknown: pan zero is now the current pan")
                    self._steps = (0, 0)
                    return
                last = FirmwareError(f"{self.name}: homing failed (tilt limit switch not reached within 20 s)")
            except DeviceTimeoutError as err:
                last = err
            except PositionLostError as err:
                last = err
        assert last is not None
        raise last

    @require_connected
    def move_to(self, pan: float, tilt: float) -> None:
        """Go to absolute device angles and wait for ``GOAL_REACHED``.

        Parameters
        ----------
        pan, tilt : float
            Device angles, radians (see :class:`leafprobe.geometry.HeadKinematics`).

        Raises
        ------
        PositionLostError
            Not homed, or the outcome of the move is uncertain: call :meth:`home`.
        DeviceTimeoutError
            The firmware did not acknowledge a command that provably did not move.
        """
        steps = self._require_position()
        target = (
            round(math.degrees(pan) * self.steps_per_deg[0]),
            round(math.degrees(tilt) * self.steps_per_deg[1]),
        )
        delta = (target[0] - steps[0], target[1] - steps[1])
        if delta == (0, 0):
            return
        self._move_steps(delta)

    @require_connected
    def get_position(self) -> tuple[float, float]:
        """Current device (pan, tilt), radians, from the integer step count.

        Raises
        ------
        PositionLostError
            Not homed, or the last move's outcome was uncertain.
        """
        pan, tilt = self._require_position()
        return math.radians(pan / self.steps_per_deg[0]), math.radians(tilt / self.steps_per_deg[1])

    @property
    def steps(self) -> tuple[int, int]:
        """The absolute position in motor steps (pan, tilt); raises PositionLostError if unknown."""
        return self._require_position()

    # ------------------------------------------------------------------------------- moves
    def _require_position(self) -> tuple[int, int]:
        if self._steps is None:
            raise PositionLostError(f"{self.name}: gimbal position unknown (not homed, or a move failed); call home() first")
        return self._steps

    def _lost(self, why: str) -> PositionLostError:
        self._steps = None
        self.log.warning("position lost: %s", why)
        return PositionLostError(f"{self.name}: {why}; the gimbal position is lost, call home()")

    def _move_steps(self, delta: tuple[int, int]) -> None:
        start = self._require_position()
        line = encode_move(delta, self.steps_per_deg)
        motion_s = max(abs(delta[0]), abs(delta[1])) / self.step_rate
        for attempt in range(self.retries + 1):
            self._drain()
            try:
                self._send(line)
            except PositionLostError as err:  # part of the line may have reached the board
                raise self._lost(f"could not send {line!r} ({err})") from None
            done: tuple[int, int] | None = None
            try:
                reply = self._wait_for(
                    ("GOAL_REACHED", "Movement completed", "Negligible angles, no movement", "ERROR"),
                    motion_s=motion_s,
                    progress=True,
                )
            except (DeviceTimeoutError, PositionLostError) as err:
                raise self._lost(f"move {line!r} not confirmed ({err})") from None
            if reply in ("Negligible angles, no movement", "ERROR"):
                self.log.warning("attempt %d: the firmware did not execute %r (%s)", attempt + 1, line, reply)
                # the reply may be a late one to an earlier line while this one runs: send again
                # only after a quiet spell without any sign of motion
                if self._moved_after_all():
                    raise self._lost(f"the firmware answered {reply!r} to {line!r} and then moved")
                continue  # nothing moved: safe to send again
            done = self._last_progress
            if done != delta:
                raise self._lost(f"the firmware executed {done} steps for a command of {delta}")
            self._steps = (start[0] + delta[0], start[1] + delta[1])
            self._wait_for(("Movement completed",), motion_s=0.0, quiet=True)
            return
        raise DeviceTimeoutError(f"{self.name}: the firmware did not execute {line!r} after {self.retries + 1} attempts")

    def _moved_after_all(self) -> bool:
        """Listen until the board has been silent for ``timeout_s`` (real listening time);
        whether a sign of motion (``MOVING``, ``GOAL_REACHED``, ``Movement completed``) came.

        A reply saying a command did not run cannot be told apart from a late reply to an
        earlier, garbled line (the protocol has no ids); resending while the command runs would
        execute it twice, a silently wrong position. Under load the late reply was seen.
        """
        moved = False
        quiet = 0.0
        while quiet < self.timeout_s:
            t0 = time.monotonic()
            line = self._read_line()
            if line is None:
                quiet += time.monotonic() - t0
                continue
            quiet = 0.0
            if line.startswith(("MOVING", "GOAL_REACHED", "Movement completed")):
                moved = True
        return moved

    # -------------------------------------------------------------------------------- serial
    def _position_lost(self, err: LinkLostError) -> PositionLostError:
        """A lost link loses the position: forget it (re-home), and say so."""
        self._steps = None
        return PositionLostError(f"{err}; call home()")

    def _send(self, line: str) -> None:
        try:
            self._link.write_line(line)
        except LinkLostError as err:
            raise self._position_lost(err) from None
        self.sent_lines.append(line)

    def _read_line(self) -> str | None:
        try:
            return self._link.read_line()
        except LinkLostError as err:
            raise self._position_lost(err) from None

    def _drain(self) -> None:
        """Discard whatever the board sent since the last command."""
        try:
            self._link.drain()
        except LinkLostError as err:
            raise self._position_lost(err) from None

    def _wait_for(self, replies: tuple[str, ...], *, motion_s: float, progress: bool = False, quiet: bool = False) -> str | None:
        """Read lines until one starts with one of ``replies``; record ``MOVING:`` progress.

        The wait ends with :class:`DeviceTimeoutError` when the clock passes twice ``motion_s``
        plus ``timeout_s``, or when the board stays silent for ``timeout_s`` real seconds although
        a progress line was due (``quiet``: return None instead).
        """
        if progress:
            self._last_progress: tuple[int, int] | None = None
        deadline = self.clock.time() + 2.0 * motion_s + self.timeout_s
        last_rx_real, last_rx_clock = time.monotonic(), self.clock.time()
        while True:
            t_before = self.clock.time()
            line = self._read_line()
            if line is not None:
                last_rx_real, last_rx_clock = time.monotonic(), self.clock.time()
                m = _PROGRESS.fullmatch(line)
                if m:
                    if progress:
                        self._last_progress = (int(m.group(1)), int(m.group(2)))
                    continue
                for reply in replies:
                    if line.startswith(reply):
                        return reply
                continue
            if self.clock.time() - t_before < 0.5 * self._read_timeout_s:
                self.clock.sleep(0.1)  # a virtual clock that does not move by itself
            now = self.clock.time()
            silent = time.monotonic() - last_rx_real > self.timeout_s and now - last_rx_clock > 1.0
            if now > deadline or silent:
                if quiet:
                    return None
                raise DeviceTimeoutError(f"{self.name}: no {' / '.join(replies)} from the gimbal within its timeout")
