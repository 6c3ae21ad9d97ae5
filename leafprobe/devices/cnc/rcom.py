"""The CNC backend behind an RCOM ``cnc`` node (``leafprobe node cnc``), found through the registry.

Metres on both sides; the speed in m/s is converted here to ROMI's relative speed (fraction of
the node's maximum speed, read from ``cnc-get-info``). The node's range and maximum speed are the
machine limits the :class:`~leafprobe.devices.cnc.frontend.CNC` frontend checks against, so a bad
target never leaves this process; the node checks again with its own frontend.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from leafprobe.devices._base import require_connected
from leafprobe.devices.cnc.base import CNCBackend, CNCLimits
from leafprobe.geometry import Workspace
from leafprobe.rcom import methods as M
from leafprobe.devices._rcom import RcomDevice, translate_errors
from leafprobe.rcom import RcomMethodNotFoundError

if TYPE_CHECKING:
    from leafprobe.config import RcomBackend, RigConfig

__all__ = ["RcomCNC"]


class RcomCNC(RcomDevice, CNCBackend):
    """CNC backend over RCOM.

    Parameters
    ----------
    topic, registry, timeout_s
        Where the node is (see :class:`~leafprobe.config.RcomBackend`).
    max_speed_m_s : float
        Maximum speed assumed when the node does not report one (a ROMI node without
        ``cnc-get-info``), m/s.
    name : str
        Device name in messages and logs.
    """

    def __init__(self, *, topic: str = "cnc", registry: str = "127.0.0.1:10101", timeout_s: float = 10.0,
                 max_speed_m_s: float = 0.1, name: str = "rcom-cnc") -> None:
        super().__init__(topic=topic, registry=registry, timeout_s=timeout_s, name=name)
        self.max_speed_m_s = float(max_speed_m_s)
        self._range: Workspace | None = None

    @classmethod
    def from_config(cls, backend_config: "RcomBackend", rig_config: "RigConfig") -> "RcomCNC":
        """Build from the rig configuration (``[rig.cnc] backend = "rcom"``)."""
        return cls(topic=backend_config.topic, registry=backend_config.registry,
                   timeout_s=backend_config.timeout_s).with_token_file(rig_config.rcom.token_file)

    def _on_connect(self) -> None:
        try:
            info = self._call(M.CNC_GET_INFO)
            node_range = np.asarray(info["range"], dtype=float)
            self.max_speed_m_s = float(info["max-speed"])
        except RcomMethodNotFoundError:  # a plain ROMI node
            node_range = np.asarray(self._call(M.CNC_GET_RANGE), dtype=float)
        self._range = Workspace(*(tuple(map(float, axis)) for axis in node_range))

    def limits(self) -> CNCLimits:
        """The node's ``cnc-get-range`` and maximum speed."""
        return CNCLimits(self.max_speed_m_s, self._range, f"the range of the RCOM node '{self.topic}'")

    def _motion_timeout_s(self, length_m: float, speed_m_s: float) -> float:
        diag = 0.0 if self._range is None else float(np.linalg.norm(np.diff(self._range.bounds, axis=1)))
        return max(self.timeout_s, M.motion_timeout_s(diag + length_m, speed_m_s, slack_s=15.0))

    @property
    def is_homed(self) -> bool:
        """Whether the node's CNC knows its position (False when not connected)."""
        if not self.connected:
            return False
        return bool(self._call(M.CNC_IS_HOMED)["value"])

    @require_connected
    def home(self) -> None:
        """Run the homing cycle on the node."""
        self._call(M.CNC_HOMING, timeout_s=max(self.timeout_s, 180.0))

    @require_connected
    def move_to(self, target: NDArray[np.float64], speed_m_s: float) -> None:
        """``cnc-moveto`` to ``target`` ((3,) metres) at ``speed_m_s`` / the node's maximum."""
        p = np.asarray(target, dtype=float).reshape(3)
        self._call(M.CNC_MOVETO, {"x": p[0], "y": p[1], "z": p[2], "speed": min(speed_m_s / self.max_speed_m_s, 1.0)},
                   timeout_s=self._motion_timeout_s(0.0, speed_m_s))

    @require_connected
    def travel(self, path: NDArray[np.float64], speed_m_s: float) -> None:
        """One ``cnc-travel`` through ``path`` ((N, 3) metres)."""
        pts = np.asarray(path, dtype=float).reshape(-1, 3)
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        self._call(M.CNC_TRAVEL, {"path": pts.tolist(), "speed": min(speed_m_s / self.max_speed_m_s, 1.0)},
                   timeout_s=self._motion_timeout_s(length, speed_m_s))

    @require_connected
    def get_position(self) -> NDArray[np.float64]:
        """Current position, (3,) metres."""
        r = self._call(M.CNC_GET_POSITION)
        return np.array([r["x"], r["y"], r["z"]], dtype=float)

    @require_connected
    def stop(self) -> None:
        """E-stop on the node (feed hold, then reset), on a connection of its own so that it is
        not queued behind a motion in progress on this one. The position is lost; re-home."""
        address = self.address
        client = self.new_client(address, timeout_s=5.0, client_id=f"{self.name}-estop")
        try:
            with translate_errors():
                client.call(M.CNC_ESTOP)
        finally:
            client.close()
