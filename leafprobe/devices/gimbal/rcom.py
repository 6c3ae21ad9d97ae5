"""The gimbal backend behind an RCOM ``gimbal`` node (the Pi Zero node, ``leafprobe node gimbal``).

Device angles in radians here, degrees on the wire (ROMI's ``gimbal-moveto``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from leafprobe.devices._base import require_connected
from leafprobe.devices.gimbal.base import GimbalBackend
from leafprobe.errors import PositionLostError
from leafprobe.rcom import methods as M
from leafprobe.devices._rcom import RcomDevice

if TYPE_CHECKING:
    from leafprobe.config import RcomBackend, RigConfig

__all__ = ["RcomGimbal"]


class RcomGimbal(RcomDevice, GimbalBackend):
    """Gimbal backend over RCOM.

    Parameters
    ----------
    topic, registry, timeout_s
        Where the node is (see :class:`~leafprobe.config.RcomBackend`).
    move_timeout_s : float
        Timeout of a move or homing, seconds.
    name : str
        Device name in messages and logs.
    """

    def __init__(self, *, topic: str = "gimbal", registry: str = "127.0.0.1:10101", timeout_s: float = 10.0,
                 move_timeout_s: float = 30.0, name: str = "rcom-gimbal") -> None:
        super().__init__(topic=topic, registry=registry, timeout_s=timeout_s, name=name)
        self.move_timeout_s = float(move_timeout_s)

    @classmethod
    def from_config(cls, backend_config: "RcomBackend", rig_config: "RigConfig") -> "RcomGimbal":
        """Build from the rig configuration (``[rig.gimbal] backend = "rcom"``)."""
        return cls(topic=backend_config.topic, registry=backend_config.registry,
                   timeout_s=backend_config.timeout_s, move_timeout_s=max(30.0, backend_config.timeout_s)
                   ).with_token_file(rig_config.rcom.token_file)

    @property
    def is_homed(self) -> bool:
        """Whether the node's gimbal knows its position (its ``gimbal-get-position`` answers)."""
        if not self.connected:
            return False
        try:
            self._call(M.GIMBAL_GET_POSITION)
        except PositionLostError:
            return False
        return True

    @require_connected
    def home(self) -> None:
        """Home both axes on the node."""
        self._call(M.GIMBAL_HOMING, timeout_s=max(self.timeout_s, 60.0))

    @require_connected
    def move_to(self, pan: float, tilt: float) -> None:
        """Go to absolute device angles ``pan``, ``tilt`` (radians)."""
        self._call(M.GIMBAL_MOVETO, {"pan": math.degrees(pan), "tilt": math.degrees(tilt)},
                   timeout_s=max(self.timeout_s, self.move_timeout_s))

    @require_connected
    def get_position(self) -> tuple[float, float]:
        """Current device (pan, tilt), radians."""
        r = self._call(M.GIMBAL_GET_POSITION)
        return math.radians(float(r["pan"])), math.radians(float(r["tilt"]))
