"""What a gimbal backend implements (simulated, Feather serial, RCOM); the contract is in :mod:`.frontend`."""

from __future__ import annotations

import abc

from leafprobe.devices._base import DeviceBase

__all__ = ["GimbalBackend"]


class GimbalBackend(DeviceBase, abc.ABC):
    """A pan/tilt driver. Device angles in radians, already checked by the
    :class:`~leafprobe.devices.gimbal.frontend.Gimbal` frontend (finite, within its ranges, homed).
    """

    @property
    @abc.abstractmethod
    def is_homed(self) -> bool:
        """Whether the absolute position is known now."""

    @abc.abstractmethod
    def home(self) -> None:
        """Home both axes (the position is then (0, 0))."""

    @abc.abstractmethod
    def move_to(self, pan: float, tilt: float) -> None:
        """Absolute move to device angles (radians); blocks until the goal is reached."""

    @abc.abstractmethod
    def get_position(self) -> tuple[float, float]:
        """Current device (pan, tilt), radians."""
