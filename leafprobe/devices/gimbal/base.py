"""The gimbal interface: a pan/tilt head, angles in radians as the device reports them."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from leafprobe.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError, FirmwareError

__all__ = ["Gimbal", "DeviceError", "DeviceNotConnectedError", "DeviceTimeoutError", "FirmwareError"]


@runtime_checkable
class Gimbal(Protocol):
    """A pan/tilt head.

    Angles are *device* angles in radians (what the motors report after homing); map them to world
    angles with :class:`leafprobe.geometry.HeadKinematics`. ``move_to`` is absolute and blocks until
    the goal is reached; backends whose firmware is relative keep the absolute position in integer
    steps so rounding never accumulates.
    """

    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Gimbal": ...

    def __exit__(self, *exc: object) -> None: ...

    def home(self) -> None:
        """Home both axes (the position is then (0, 0))."""
        ...

    def move_to(self, pan: float, tilt: float) -> None:
        """Go to absolute device angles ``pan``, ``tilt`` (radians)."""
        ...

    def get_position(self) -> tuple[float, float]:
        """Current device (pan, tilt) in radians."""
        ...
