"""Simulated pan/tilt gimbal: :class:`~leafprobe.devices.gimbal.base.Gimbal` in memory.

Both axes turn at ``speed_rad_s`` at the same time; a move takes the larger angle divided by the
speed, on the injected clock. The angles are written into the digital twin when one is given.
"""

from __future__ import annotations

import logging
import math

from leafprobe.clock import Clock, SimClock
from leafprobe.devices._base import DeviceBase, require_connected
from leafprobe.errors import FirmwareError

logger = logging.getLogger(__name__)

__all__ = ["SimGimbal"]


class SimGimbal(DeviceBase):
    """A simulated pan/tilt head (device angles in radians).

    Parameters
    ----------
    twin : DigitalTwin, optional
        Receives the angles after every move.
    speed_rad_s : float
        Angular speed of each axis, rad/s.
    tilt_range_rad : (float, float)
        Allowed device tilt, radians (the head flips by +pi to put the sensor where the lens was).
    clock : Clock, optional
        Time source (default: the twin's clock, else a new SimClock).
    name : str
        Device name in logs and messages.
    """

    def __init__(self, twin=None, *, speed_rad_s: float = math.pi / 2,
                 tilt_range_rad: tuple[float, float] = (-math.pi, 1.5 * math.pi),
                 clock: Clock | None = None, name: str = "sim-gimbal") -> None:
        super().__init__(name)
        self.twin = twin
        self.speed_rad_s = float(speed_rad_s)
        self.tilt_range_rad = (float(tilt_range_rad[0]), float(tilt_range_rad[1]))
        self.clock: Clock = clock if clock is not None else (twin.clock if twin is not None else SimClock())
        self._pan = 0.0
        self._tilt = 0.0

    @classmethod
    def from_config(cls, backend_config, rig_config, *, twin=None) -> "SimGimbal":
        """Build from the rig configuration (``[rig.gimbal] backend = "sim"``)."""
        return cls(twin)

    def _connect(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _set(self, pan: float, tilt: float) -> None:
        dt = max(abs(pan - self._pan), abs(tilt - self._tilt)) / self.speed_rad_s
        self.clock.sleep(dt)
        self._pan, self._tilt = pan, tilt
        if self.twin is not None:
            self.twin.set_angles(pan, tilt)

    @require_connected
    def home(self) -> None:
        """Home both axes: the position is then (0, 0)."""
        self._set(0.0, 0.0)

    @require_connected
    def move_to(self, pan: float, tilt: float) -> None:
        """Absolute move to device angles (radians).

        Raises
        ------
        FirmwareError
            Non-finite angle or tilt outside ``tilt_range_rad`` (nothing moves).
        """
        pan, tilt = float(pan), float(tilt)
        if not (math.isfinite(pan) and math.isfinite(tilt)):
            raise FirmwareError(f"{self.name}: angles must be finite, got pan {pan}, tilt {tilt}")
        lo, hi = self.tilt_range_rad
        if not lo <= tilt <= hi:
            raise FirmwareError(
                f"{self.name}: tilt {math.degrees(tilt):.1f} deg is outside "
                f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg; nothing was moved"
            )
        self._set(pan, tilt)

    @require_connected
    def get_position(self) -> tuple[float, float]:
        return (self._pan, self._tilt)
