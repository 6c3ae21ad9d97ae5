"""Simulated CNC (in-process digital twin): :class:`~leafprobe.devices.cnc.base.CNC` in memory.

Motion is a straight line at the requested speed; it takes ``distance / speed`` seconds on the
injected clock (a :class:`~leafprobe.clock.SimClock` by default, so simulated motion is instant
in wall time). The position is written into the :class:`~leafprobe.sim.twin.DigitalTwin` when one
is given, so the simulated camera renders from it.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.clock import Clock, SimClock
from leafprobe.devices._base import DeviceBase, require_connected
from leafprobe.errors import ConfigError, PositionLostError, WorkspaceLimitError
from leafprobe.geometry import Workspace

logger = logging.getLogger(__name__)

__all__ = ["SimCNC"]


class SimCNC(DeviceBase):
    """A simulated 3-axis CNC.

    Parameters
    ----------
    twin : DigitalTwin, optional
        Receives the position after every motion.
    workspace : Workspace, optional
        Reachable box, metres (default: the X-Carve's).
    speed_m_s : float
        Default speed, m/s.
    max_speed_m_s : float
        Fastest allowed speed, m/s; faster requests are clamped to it.
    home_position : (3,) tuple of float
        Where homing leaves the machine, metres.
    clock : Clock, optional
        Time source (default: the twin's clock, else a new SimClock).
    name : str
        Device name in logs and messages.
    """

    def __init__(self, twin=None, *, workspace: Workspace | None = None, speed_m_s: float = 0.05,
                 max_speed_m_s: float = 0.2, home_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 clock: Clock | None = None, name: str = "sim-cnc") -> None:
        super().__init__(name)
        if speed_m_s <= 0 or max_speed_m_s <= 0:
            raise ConfigError(f"{name}: speeds must be positive, got {speed_m_s} and {max_speed_m_s} m/s")
        self.twin = twin
        self._workspace = workspace or Workspace()
        self.speed_m_s = float(speed_m_s)
        self.max_speed_m_s = float(max_speed_m_s)
        self.home_position = np.asarray(home_position, dtype=float)
        if not self._workspace.contains(self.home_position)[0]:
            raise ConfigError(f"{name}: home position {self.home_position.tolist()} m lies outside the workspace")
        self.clock: Clock = clock if clock is not None else (twin.clock if twin is not None else SimClock())
        self._position = self.home_position.copy()
        self._homed = False
        #: Distance travelled since construction, metres (for benchmarks and tests).
        self.distance_m = 0.0

    @classmethod
    def from_config(cls, backend_config, rig_config, *, twin=None) -> "SimCNC":
        """Build from the rig configuration (``[rig.cnc] backend = "sim"``)."""
        return cls(twin, workspace=rig_config.workspace.to_workspace(), speed_m_s=rig_config.speed_m_s)

    def _connect(self) -> None:
        self._homed = False  # like grbl after a reset: the position is unknown until homed

    def _close(self) -> None:
        pass

    @property
    def workspace(self) -> Workspace:
        return self._workspace

    @property
    def is_homed(self) -> bool:
        return self._homed

    @require_connected
    def home(self) -> None:
        """Homing cycle: drive to ``home_position`` (takes time on the clock)."""
        dist = float(np.linalg.norm(self._position - self.home_position))
        self.clock.sleep(1.0 + dist / self.max_speed_m_s)
        self._set(self.home_position.copy(), dist)
        self._homed = True
        self.log.debug("homed at %s m", self._position.tolist())

    def _check(self, points: NDArray[np.float64]) -> None:
        if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
            raise WorkspaceLimitError(f"{self.name}: positions must be finite (x, y, z) metres, got {points.tolist()}")
        inside = self._workspace.contains(points)
        if not np.all(inside):
            bad = points[~inside][0]
            b = self._workspace.bounds
            raise WorkspaceLimitError(
                f"{self.name}: target {np.round(bad, 4).tolist()} m lies outside the workspace "
                f"x {b[0].tolist()}, y {b[1].tolist()}, z {b[2].tolist()} m; nothing was moved"
            )
        if not self._homed:
            raise PositionLostError(f"{self.name}: the position is unknown; call home() first")

    def _speed(self, speed: float | None) -> float:
        s = self.speed_m_s if speed is None else float(speed)
        if not s > 0:
            raise WorkspaceLimitError(f"{self.name}: speed must be positive, got {speed} m/s")
        return min(s, self.max_speed_m_s)

    def _set(self, position: NDArray[np.float64], dist: float) -> None:
        self._position = position
        self.distance_m += dist
        if self.twin is not None:
            self.twin.set_position(position)

    @require_connected
    def move_to(self, position: ArrayLike, *, speed: float | None = None) -> None:
        """Straight move to ``position`` ((3,) metres) at ``speed`` m/s.

        Raises
        ------
        WorkspaceLimitError
            The target is outside the workspace (checked first; nothing moves).
        PositionLostError
            Not homed.
        """
        target = np.asarray(position, dtype=float).reshape(1, -1)
        self._check(target)
        s = self._speed(speed)
        dist = float(np.linalg.norm(target[0] - self._position))
        self.clock.sleep(dist / s)
        self._set(target[0].copy(), dist)

    @require_connected
    def travel(self, path: ArrayLike, *, speed: float | None = None) -> None:
        """Move through every point of ``path`` ((N, 3) metres); all are checked before moving."""
        pts = np.asarray(path, dtype=float)
        pts = pts.reshape(-1, 3) if pts.size % 3 == 0 else pts[None]
        self._check(pts)
        s = self._speed(speed)
        for p in pts:
            dist = float(np.linalg.norm(p - self._position))
            self.clock.sleep(dist / s)
            self._set(p.copy(), dist)

    @require_connected
    def get_position(self) -> NDArray[np.float64]:
        return self._position.copy()

    @require_connected
    def stop(self) -> None:
        """Emergency stop: the position is lost (re-home)."""
        self._homed = False
        self.log.warning("stopped; the position is lost until home()")
