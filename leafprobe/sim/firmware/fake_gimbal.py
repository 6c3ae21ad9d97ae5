"""A byte-level simulator of the pan/tilt gimbal firmware (Adafruit Feather M0 + Motor FeatherWing).

Re-implemented from the description of Plant3DImager's ``FeatherCodeHomingTILTonly.ino``
(``../shared/reference/robotics.md`` §5.2), newline-terminated text at 9600 baud:

==========================  =====================================================================
command                     replies
==========================  =====================================================================
``<pan_deg> <tilt_deg>``    *relative* move: ``MOVING``; ``MOVING: PAN=<n> TILT=<m>`` (steps done
                            so far, signed) every 500 ms and once more at the end with the totals;
                            ``GOAL_REACHED`` (twice); ``Movement completed``. Zero steps on both
                            axes: ``Negligible angles, no movement``.
``HOME``                    tilt (and pan, if the gimbal has a pan switch) to the limit switch at
                            5 RPM, 20 s timeout: ``HOMING_COMPLETE`` or ``HOMING_FAILED``
``OFFSET <deg>``            tilt offset applied after homing: ``OFFSET_SET``
``STOP``                    ``STOPPED``
anything else               ``ERROR: unknown command``
==========================  =====================================================================

Steps per degree = steps_per_rev x microsteps x gear / 360 (pan 400 x 1 x 5, tilt 400 x 1 x 1 by
default); the firmware truncates ``angle * steps_per_degree`` towards zero, as a C ``(long)`` cast
does. Both motors step in lock-step at ``rpm`` (30). The final ``MOVING`` line with the totals is
leafprobe's reading of the periodic report; it lets the host check what was executed.

The Feather's native USB does not reboot when the port is opened, so the position survives a
reconnection; a ``reset`` fault reboots the board (a move in progress is cut short). The true
motor positions are :attr:`FakeGimbal.true_steps`.
"""

from __future__ import annotations

import re

from leafprobe.clock import Clock
from leafprobe.sim.firmware._base import FirmwareSim
from leafprobe.sim.firmware._faults import FaultConfig

__all__ = ["FakeGimbal"]

_MOVE = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+))\s+([+-]?(?:\d+\.?\d*|\.\d+))\s*")


class FakeGimbal(FirmwareSim):
    """The Feather M0 pan/tilt firmware on two virtual steppers.

    Parameters
    ----------
    pan_steps_per_rev, pan_microsteps, pan_gear : int, int, float
        Pan motor steps per motor revolution, microsteps per step, and motor revolutions per
        axis revolution (5:1).
    tilt_steps_per_rev, tilt_microsteps, tilt_gear : int, int, float
        The same for tilt.
    rpm : float
        Motor speed during moves.
    pan_switch : bool
        Whether ``HOME`` also homes pan (the original firmware homes tilt only).
    start_steps : (int, int)
        True (pan, tilt) motor steps from the switches at power-up.
    clock : Clock, optional
        Time base (default: virtual time).
    faults : FaultConfig, optional
        Fault injection.
    """

    kind = "gimbal"

    def __init__(
        self,
        *,
        pan_steps_per_rev: int = 400,
        pan_microsteps: int = 1,
        pan_gear: float = 5.0,
        tilt_steps_per_rev: int = 400,
        tilt_microsteps: int = 1,
        tilt_gear: float = 1.0,
        rpm: float = 30.0,
        pan_switch: bool = True,
        start_steps: tuple[int, int] = (37, -11),
        clock: Clock | None = None,
        faults: FaultConfig | None = None,
    ) -> None:
        super().__init__(clock=clock, faults=faults, eol=b"\r\n")
        self.pan_steps_per_deg = pan_steps_per_rev * pan_microsteps * pan_gear / 360.0
        self.tilt_steps_per_deg = tilt_steps_per_rev * tilt_microsteps * tilt_gear / 360.0
        self.step_rate = rpm / 60.0 * max(pan_steps_per_rev * pan_microsteps, tilt_steps_per_rev * tilt_microsteps)
        self.home_rate = 5.0 / 60.0 * tilt_steps_per_rev * tilt_microsteps
        self.pan_switch = pan_switch
        self._pan, self._tilt = int(start_steps[0]), int(start_steps[1])
        self.offset_deg = 0.0
        self._boots = 0
        #: Commands executed (after faults), for tests.
        self.moves: list[tuple[int, int]] = []

    @property
    def true_steps(self) -> tuple[int, int]:
        """True (pan, tilt) motor positions, steps from the homing switches."""
        with self._state_lock:
            return self._pan, self._tilt

    @property
    def true_angles_deg(self) -> tuple[float, float]:
        """True (pan, tilt) in degrees from the homing switches."""
        pan, tilt = self.true_steps
        return pan / self.pan_steps_per_deg, tilt / self.tilt_steps_per_deg

    def on_connect(self) -> None:
        """Native USB: opening the port does not reboot the board."""

    def on_boot(self, *, power_up: bool) -> None:
        self._boots += 1
        self.offset_deg = 0.0

    def handle_line(self, line: str) -> None:
        text = line.strip()
        if text.upper() == "HOME":
            self._home()
        elif text.upper().startswith("OFFSET"):
            try:
                self.offset_deg = float(text[6:])
            except ValueError:
                self.emit("ERROR: unknown command")
                return
            self.emit("OFFSET_SET")
        elif text.upper() == "STOP":
            self.emit("STOPPED")
        else:
            m = _MOVE.fullmatch(text)
            if m is None:
                self.emit("ERROR: unknown command")
                return
            self._move(float(m.group(1)), float(m.group(2)))

    def _move(self, pan_deg: float, tilt_deg: float) -> None:
        dp = int(pan_deg * self.pan_steps_per_deg)  # C (long) cast: truncation towards zero
        dt = int(tilt_deg * self.tilt_steps_per_deg)
        if dp == 0 and dt == 0:
            self.emit("Negligible angles, no movement")
            return
        boots = self._boots
        n = max(abs(dp), abs(dt))
        duration = n / self.step_rate
        start = self.true_steps
        self.emit("MOVING")
        t = 0.0
        if n > 10:  # the firmware's fast path (<= 10 steps) does not report progress
            while t + 0.5 < duration:
                self.clock.sleep(0.5)
                t += 0.5
                if boots != self._boots:
                    return self._cut(start, dp, dt, t / duration)
                frac = t / duration
                self._set(start, int(dp * frac), int(dt * frac))
                self.emit(f"MOVING: PAN={int(dp * frac)} TILT={int(dt * frac)}")
        self.clock.sleep(duration - t)
        if boots != self._boots:
            return self._cut(start, dp, dt, 1.0)
        self._set(start, dp, dt)
        self.moves.append((dp, dt))
        self.emit(f"MOVING: PAN={dp} TILT={dt}")
        self.emit("GOAL_REACHED")
        self.emit("GOAL_REACHED")
        self.emit("Movement completed")

    def _set(self, start: tuple[int, int], dp: int, dt: int) -> None:
        with self._state_lock:
            self._pan, self._tilt = start[0] + dp, start[1] + dt

    def _cut(self, start: tuple[int, int], dp: int, dt: int, frac: float) -> None:
        """A reboot interrupted the move: the motors stop where they are."""
        self._set(start, int(dp * frac), int(dt * frac))

    def _home(self) -> None:
        boots = self._boots
        pan, tilt = self.true_steps
        tilt_s = abs(tilt) / self.home_rate
        if tilt_s > 20.0:  # the firmware gives up after 20 s without reaching the switch
            self.clock.sleep(20.0)
            self.emit("HOMING_FAILED")
            return
        self.clock.sleep(tilt_s + (abs(pan) / self.step_rate if self.pan_switch else 0.0))
        if boots != self._boots:
            return
        offset = int(self.offset_deg * self.tilt_steps_per_deg)
        with self._state_lock:
            self._tilt = offset
            if self.pan_switch:
                self._pan = 0
        self.emit("HOMING_COMPLETE")

    def inject(self, event: str) -> None:
        if event == "alarm":  # no alarms on this board: a brown-out reboot instead
            event = "reset"
        super().inject(event)
