"""The CNC interface: a 3-axis Cartesian gantry in the world (CNC) frame, metres."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    FirmwareError,
    PositionLostError,
    WorkspaceLimitError,
)
from leafprobe.geometry import Workspace

__all__ = [
    "CNC",
    "DeviceError",
    "DeviceNotConnectedError",
    "DeviceTimeoutError",
    "FirmwareError",
    "PositionLostError",
    "WorkspaceLimitError",
]


@runtime_checkable
class CNC(Protocol):
    """A Cartesian CNC carrying the gimbal.

    Positions are in metres in the world (CNC machine) frame; speeds in m/s. Every motion method
    blocks until the motion has finished (or raises). A target outside ``workspace`` raises
    :class:`WorkspaceLimitError` before anything moves. Moving before ``home()`` raises
    :class:`PositionLostError`; so does any alarm or controller reset (re-home to recover).
    """

    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "CNC": ...

    def __exit__(self, *exc: object) -> None: ...

    @property
    def workspace(self) -> Workspace:
        """The reachable box, metres."""
        ...

    @property
    def is_homed(self) -> bool: ...

    def home(self) -> None:
        """Run the homing cycle; afterwards the position is known."""
        ...

    def move_to(self, position: ArrayLike, *, speed: float | None = None) -> None:
        """Move in a straight line to ``position`` ((3,) metres) at ``speed`` m/s (default: rig's)."""
        ...

    def travel(self, path: ArrayLike, *, speed: float | None = None) -> None:
        """Move through every point of ``path`` ((N, 3) metres) in order, as one streamed motion."""
        ...

    def get_position(self) -> NDArray[np.float64]:
        """Current position, (3,) metres."""
        ...

    def stop(self) -> None:
        """Emergency stop: halt motion now. The position is lost afterwards; re-home."""
        ...
