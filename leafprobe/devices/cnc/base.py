"""What a CNC backend implements (simulated, grbl serial, RCOM); the contract is in :mod:`.frontend`.

A backend receives arguments the :class:`~leafprobe.devices.cnc.frontend.CNC` frontend has already
checked (finite targets inside the workspace, a positive speed within :attr:`CNCLimits.max_speed_m_s`,
a homed machine) and only converts them to its wire (mm, mm/min, relative speed) and reports state.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from leafprobe.devices._base import DeviceBase
from leafprobe.geometry import Workspace

__all__ = ["CNCBackend", "CNCLimits"]


@dataclass(frozen=True)
class CNCLimits:
    """What the machine itself allows, read by the backend at connect.

    Parameters
    ----------
    max_speed_m_s : float
        Fastest feed, m/s.
    reach : Workspace or None
        The box the machine can reach, world frame, metres (None: not known to the backend).
    source : str
        Where the limits come from, for messages (``"grbl's travel ($130-$132) and max rates"``).
    """

    max_speed_m_s: float
    reach: Workspace | None = None
    source: str = "the machine"


class CNCBackend(DeviceBase, abc.ABC):
    """A CNC driver. Units: metres, m/s, world (CNC) frame.

    Every motion blocks until it has finished or raises a :class:`~leafprobe.errors.DeviceError`
    subclass (``PositionLostError`` when the machine lost its position: alarm, reset, lost link).
    """

    @abc.abstractmethod
    def limits(self) -> CNCLimits:
        """The machine's own limits (called after connect)."""

    @property
    @abc.abstractmethod
    def is_homed(self) -> bool:
        """Whether the machine knows its position now."""

    @abc.abstractmethod
    def home(self) -> None:
        """Run the homing cycle."""

    @abc.abstractmethod
    def move_to(self, target: NDArray[np.float64], speed_m_s: float) -> None:
        """Straight move to ``target`` ((3,) metres, checked) at ``speed_m_s`` (checked)."""

    @abc.abstractmethod
    def travel(self, path: NDArray[np.float64], speed_m_s: float) -> None:
        """Move through ``path`` ((N, 3) metres, N >= 1, checked) as one motion."""

    @abc.abstractmethod
    def get_position(self) -> NDArray[np.float64]:
        """Current position, (3,) metres."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Halt now (may be called from another thread during a motion); the position is lost."""
