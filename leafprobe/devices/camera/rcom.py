"""The camera backend behind an RCOM node (``camera:grab-jpeg-binary``, a binary call: no base64)."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from leafprobe.devices._base import require_connected
from leafprobe.devices.camera.base import CameraBackend
from leafprobe.errors import DeviceError
from leafprobe.geometry import CameraIntrinsics
from leafprobe.rcom import methods as M
from leafprobe.devices._rcom import RcomDevice
from leafprobe.rcom import RcomMethodNotFoundError
from leafprobe.devices.camera.picamera import FrameMetadata

if TYPE_CHECKING:
    from leafprobe.config import RcomBackend, RigConfig

__all__ = ["RcomCamera"]


class RcomCamera(RcomDevice, CameraBackend):
    """Camera backend over RCOM.

    Parameters
    ----------
    topic, registry, timeout_s
        Where the node is (see :class:`~leafprobe.config.RcomBackend`); the Pi Zero node serves the
        camera under topic ``gimbal``.
    intrinsics : CameraIntrinsics
        Used when the node does not report its own (``camera:get-camera-info``).
    quality : int
        JPEG quality asked for by :meth:`grab`.
    name : str
        Device name in messages and logs.
    """

    def __init__(self, *, topic: str = "gimbal", registry: str = "127.0.0.1:10101", timeout_s: float = 10.0,
                 intrinsics: CameraIntrinsics | None = None, quality: int = 92,
                 name: str = "rcom-camera") -> None:
        super().__init__(topic=topic, registry=registry, timeout_s=timeout_s, name=name)
        self._intrinsics = intrinsics
        self.quality = int(quality)

    @classmethod
    def from_config(cls, backend_config: "RcomBackend", rig_config: "RigConfig") -> "RcomCamera":
        """Build from the rig configuration (``[rig.camera] backend = "rcom"``)."""
        return cls(topic=backend_config.topic, registry=backend_config.registry,
                   timeout_s=backend_config.timeout_s, intrinsics=rig_config.intrinsics.to_intrinsics()
                   ).with_token_file(rig_config.rcom.token_file)

    def _on_connect(self) -> None:
        try:
            info = self._call(M.CAMERA_GET_INFO)
        except RcomMethodNotFoundError:
            info = None
        if isinstance(info, dict) and isinstance(info.get("intrinsics"), dict):
            self._intrinsics = CameraIntrinsics.from_colmap(info["intrinsics"])

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The node camera's intrinsics (pixels), else the rig's."""
        if self._intrinsics is None:
            raise DeviceError(f"{self.name}: intrinsics unknown; connect() first or give them in [rig.intrinsics]")
        return self._intrinsics

    @property
    def last_metadata(self) -> "FrameMetadata | None":
        """The node camera's metadata of its last still (a Pi camera), else None."""
        if not self.connected:
            return None
        try:
            info = self._call(M.CAMERA_GET_FRAME_METADATA)
        except RcomMethodNotFoundError:
            return None
        last = info.get("last") if isinstance(info, dict) else None
        if not isinstance(last, dict):
            return None
        try:
            md = FrameMetadata(**last)
        except TypeError:
            raise DeviceError(f"{self.name}: the node sent unreadable frame metadata {last!r}") from None
        gains = tuple(md.colour_gains) if md.colour_gains is not None else None
        return FrameMetadata(**{**last, "colour_gains": gains})

    @require_connected
    def grab_jpeg(self, quality: int) -> bytes:
        """One frame as JPEG bytes, straight from the node."""
        return self._call_binary(M.CAMERA_GRAB_JPEG, {"quality": int(quality)},
                                 timeout_s=max(self.timeout_s, 20.0))

    @require_connected
    def grab(self) -> NDArray[np.uint8]:
        """One frame, (H, W, 3) uint8 RGB (decoded from the node's JPEG)."""
        from PIL import Image

        data = self.grab_jpeg(self.quality)
        try:
            with Image.open(io.BytesIO(data)) as im:
                return np.asarray(im.convert("RGB"), dtype=np.uint8)
        except Exception as err:  # PIL raises a zoo of errors on a bad stream
            raise DeviceError(f"{self.name}: the node sent {len(data)} bytes that are not a JPEG image ({err})") from None
