"""What a camera backend implements (simulated, picamera2, RCOM); the contract is in :mod:`.frontend`."""

from __future__ import annotations

import abc

import numpy as np
from numpy.typing import NDArray

from leafprobe.devices._base import DeviceBase
from leafprobe.geometry import CameraIntrinsics

__all__ = ["CameraBackend"]


class CameraBackend(DeviceBase, abc.ABC):
    """A camera driver on the gimbal head; the :class:`~leafprobe.devices.camera.frontend.Camera`
    frontend checks the arguments and what comes back.
    """

    @property
    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics:
        """The camera's nominal intrinsics at the grab resolution (pixels)."""

    @abc.abstractmethod
    def grab(self) -> NDArray[np.uint8]:
        """Capture one frame: (H, W, 3) uint8 RGB."""

    def grab_jpeg(self, quality: int) -> bytes:
        """One frame as JPEG bytes (default: :meth:`grab`, encoded here; a backend whose device
        delivers JPEG overrides this)."""
        from leafprobe.io import encode_jpeg

        return encode_jpeg(self.grab(), quality=quality)
