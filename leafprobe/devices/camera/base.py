"""The camera interface: grab an RGB image."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from leafprobe.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError
from leafprobe.geometry import CameraIntrinsics

__all__ = ["Camera", "DeviceError", "DeviceNotConnectedError", "DeviceTimeoutError"]


@runtime_checkable
class Camera(Protocol):
    """A camera on the gimbal head."""

    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Camera": ...

    def __exit__(self, *exc: object) -> None: ...

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The camera's nominal intrinsics at the grab resolution (pixels)."""
        ...

    def grab(self) -> NDArray[np.uint8]:
        """Capture one frame: (H, W, 3) uint8 RGB."""
        ...

    def grab_jpeg(self, quality: int = 92) -> bytes:
        """Capture one frame encoded as JPEG bytes."""
        ...
