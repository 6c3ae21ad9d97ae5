"""The Raspberry Pi camera on the gimbal, through picamera2 (libcamera), for the scan's stills.

On :meth:`PiCamera.connect` the camera is opened, configured for stills at the scan resolution
(``[rig.intrinsics]`` width x height, ``RGB888``) and started; then exposure, analogue gain,
white balance and focus are **locked** for as long as the camera stays connected (a whole scan),
so that the ExG plant masks see the same colours from view to view:

1. the values given in ``[rig.camera]`` (``exposure_us``, ``analogue_gain``, ``colour_gains``,
   ``lens_position_dpt``) are used as they are; for the others auto exposure / auto white
   balance run until the exposure is steady (at most ``converge_frames`` frames) and one
   autofocus cycle runs (cameras with ``AfMode``, e.g. Camera Module 3);
2. ``AeEnable`` and ``AwbEnable`` are switched off with those values, ``AfMode`` is set to
   manual with the ``LensPosition``; the backend then reads frame metadata until the frames
   report the locked values (controls take effect a few frames late) and refuses to go on if
   they never do.

Each :meth:`PiCamera.grab` drops ``settle_frames`` frames (exposed while the head was still
moving, or queued in the pipeline), takes one request whose frame and metadata belong together,
checks that the metadata still show the locked exposure and gain, converts the BGR memory order
of ``RGB888`` to RGB, and keeps the frame's metadata in :attr:`PiCamera.last_metadata`
(exposure in seconds, gains, lens position in dioptres, sensor temperature in °C when the sensor
reports it, the sensor timestamp) for the scan to record.

**What was tried on hardware: nothing.** This backend was written from picamera2's documented API
and tested only against the fake ``picamera2`` in :mod:`leafprobe.testing_picamera2`, which
models those documented calls and raises on anything else. Not verified on a Pi: the exact sizes
libcamera accepts for the still stream (the backend refuses a frame of another size rather than
rescaling it), how many frames the controls really lag, the autofocus duration, and whether
``SensorTemperature`` is reported by the camera fitted to the rig.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from leafprobe.devices._base import require_connected
from leafprobe.devices.camera.base import CameraBackend
from leafprobe.errors import ConfigError, DeviceError
from leafprobe.geometry import CameraIntrinsics

if TYPE_CHECKING:
    from leafprobe.config import Picamera2Backend, RigConfig

__all__ = ["PiCamera", "LockedSettings", "FrameMetadata", "import_picamera2"]

#: Relative tolerance when comparing the frames' reported exposure and gain with the locked values.
_TOLERANCE = 0.02


def import_picamera2() -> Any:
    """The ``picamera2`` module, or :class:`ConfigError` naming the fix when it is not installed."""
    try:
        return importlib.import_module("picamera2")
    except ImportError:
        raise ConfigError(
            "rig.camera.backend 'picamera2' needs the picamera2 package, which exists on Raspberry Pi OS only "
            "(sudo apt install python3-picamera2, and a venv made with --system-site-packages); "
            "elsewhere use backend 'sim' or 'rcom'") from None


@dataclass(frozen=True)
class LockedSettings:
    """What the camera is locked to for the scan (SI: exposure in seconds).

    Parameters
    ----------
    exposure_s, analogue_gain, colour_gains, lens_position_dpt : float, float, (float, float), float or None
        The locked values, as in :class:`FrameMetadata` (no focus: a fixed-focus lens).
    source : dict of str to str
        Per setting, where it came from (``"config"`` or ``"auto"``).
    """

    exposure_s: float
    analogue_gain: float
    colour_gains: tuple[float, float]
    lens_position_dpt: float | None
    source: dict[str, str]  # per setting: "config" or "auto"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class FrameMetadata:
    """The metadata of one still (SI units; None when the camera does not report it).

    Parameters
    ----------
    exposure_s : float
        Exposure time, seconds.
    analogue_gain : float
        Sensor analogue gain.
    digital_gain : float or None
        Digital gain.
    colour_gains : (float, float) or None
        Red and blue white-balance gains.
    lens_position_dpt : float or None
        Focus, dioptres.
    sensor_temperature_c : float or None
        Sensor temperature, °C.
    sensor_timestamp_ns : int or None
        Sensor timestamp of the frame, nanoseconds.
    """

    exposure_s: float
    analogue_gain: float
    digital_gain: float | None
    colour_gains: tuple[float, float] | None
    lens_position_dpt: float | None
    sensor_temperature_c: float | None
    sensor_timestamp_ns: int | None

    def to_dict(self) -> dict:
        return asdict(self)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= _TOLERANCE * max(abs(a), abs(b), 1e-9)


class PiCamera(CameraBackend):
    """The Pi camera backend (below :class:`~leafprobe.devices.camera.frontend.Camera`), locked for a whole scan.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        The camera's intrinsics at the scan resolution; stills are taken at its width x height.
    camera_num : int
        libcamera camera number.
    exposure_us : int, optional
        Locked exposure time, µs (default: what auto exposure settles on).
    analogue_gain : float, optional
        Locked analogue gain (default: auto, then locked).
    colour_gains : (float, float), optional
        Locked red and blue gains (default: auto white balance, then locked).
    lens_position_dpt : float, optional
        Locked lens position, dioptres (default: one autofocus cycle on cameras with autofocus).
    settle_frames : int
        Frames dropped before each still.
    converge_frames : int
        Most frames auto exposure / white balance, then the lock, may take.
    name : str
    """

    def __init__(self, intrinsics: CameraIntrinsics, *, camera_num: int = 0, exposure_us: int | None = None,
                 analogue_gain: float | None = None, colour_gains: tuple[float, float] | None = None,
                 lens_position_dpt: float | None = None, settle_frames: int = 2, converge_frames: int = 60,
                 name: str = "picamera2") -> None:
        super().__init__(name)
        if settle_frames < 0 or converge_frames < 5:
            raise ValueError("settle_frames must be >= 0 and converge_frames >= 5")
        self._intrinsics = intrinsics
        self.camera_num = int(camera_num)
        self.requested = {"exposure_us": exposure_us, "analogue_gain": analogue_gain, "colour_gains": colour_gains,
                          "lens_position_dpt": lens_position_dpt}
        self.settle_frames = int(settle_frames)
        self.converge_frames = int(converge_frames)
        self._cam: Any = None
        #: The settings locked at connect (None before).
        self.locked: LockedSettings | None = None
        #: Metadata of the last still (None before the first).
        self.last_metadata: FrameMetadata | None = None

    @classmethod
    def from_config(cls, backend_config: "Picamera2Backend", rig_config: "RigConfig") -> "PiCamera":
        """Build from ``[rig.camera] backend = "picamera2"`` (raises ConfigError off a Pi)."""
        import_picamera2()
        return cls(rig_config.intrinsics.to_intrinsics(), camera_num=backend_config.camera_num,
                   exposure_us=backend_config.exposure_us, analogue_gain=backend_config.analogue_gain,
                   colour_gains=backend_config.colour_gains, lens_position_dpt=backend_config.lens_position_dpt,
                   settle_frames=backend_config.settle_frames, converge_frames=backend_config.converge_frames)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The intrinsics at the still resolution (pixels)."""
        return self._intrinsics

    # ----------------------------------------------------------------------------- lifecycle
    def _connect(self) -> None:
        module = import_picamera2()
        try:
            cam = module.Picamera2(self.camera_num)
        except (RuntimeError, IndexError, OSError) as err:
            raise DeviceError(f"{self.name}: cannot open camera {self.camera_num} ({err}); is another process "
                              "using it, or is the ribbon cable loose?") from None
        self._cam = cam
        try:
            size = (self._intrinsics.width, self._intrinsics.height)
            full = tuple(cam.camera_properties.get("PixelArraySize", size))
            if size[0] > full[0] or size[1] > full[1]:
                raise DeviceError(f"{self.name}: the scan resolution {size} exceeds the sensor's {full}; "
                                  "set [rig.intrinsics] width/height to the still size")
            cam.configure(cam.create_still_configuration(main={"size": size, "format": "RGB888"}, buffer_count=1))
            cam.start()
            self.locked = self._lock()
        except Exception:
            self._release()
            raise
        self.log.info("%s: locked %s", self.name, self.locked)

    def _close(self) -> None:
        self._release()

    def _release(self) -> None:
        cam, self._cam = self._cam, None
        if cam is None:
            return
        try:
            cam.stop()
        finally:
            cam.close()  # a camera left open blocks the next open until the process exits

    # ----------------------------------------------------------------------------- the lock
    def _lock(self) -> LockedSettings:
        cam, req = self._cam, self.requested
        controls = cam.camera_controls
        has_af = "AfMode" in controls and "LensPosition" in controls
        auto = [k for k in ("exposure_us", "analogue_gain", "colour_gains") if req[k] is None]
        if auto:
            md = self._converge(ae="exposure_us" in auto or "analogue_gain" in auto, awb="colour_gains" in auto)
        else:
            md = cam.capture_metadata()
        lens = req["lens_position_dpt"]
        lens_source = "config"
        if lens is None and has_af:
            cam.set_controls({"AfMode": 1})
            if not cam.autofocus_cycle():
                raise DeviceError(f"{self.name}: the autofocus cycle failed; set [rig.camera] lens_position_dpt")
            lens, lens_source = float(cam.capture_metadata()["LensPosition"]), "auto"
        exposure_us = int(req["exposure_us"] if req["exposure_us"] is not None else md["ExposureTime"])
        gain = float(req["analogue_gain"] if req["analogue_gain"] is not None else md["AnalogueGain"])
        gains = tuple(float(v) for v in (req["colour_gains"] if req["colour_gains"] is not None else md["ColourGains"]))
        exposure_us, gain = self._clamp("ExposureTime", exposure_us), self._clamp("AnalogueGain", gain)
        lock: dict[str, Any] = {"AeEnable": False, "ExposureTime": exposure_us, "AnalogueGain": gain,
                                "AwbEnable": False, "ColourGains": gains}
        if "FrameDurationLimits" in controls:  # let long exposures through
            lock["FrameDurationLimits"] = (max(33333, exposure_us + 1000), max(33333, exposure_us + 1000))
        if has_af and lens is not None:
            lock.update({"AfMode": 0, "LensPosition": float(lens)})
        cam.set_controls(lock)
        for _ in range(self.converge_frames):
            md = cam.capture_metadata()
            if self._matches(md, exposure_us, gain, gains, lens if has_af else None):
                break
        else:
            raise DeviceError(f"{self.name}: the camera did not report the locked exposure {exposure_us} µs / gain "
                              f"{gain:.3g} within {self.converge_frames} frames (last: {md.get('ExposureTime')} µs, "
                              f"{md.get('AnalogueGain')})")
        source = {k: ("auto" if req[k] is None else "config") for k in ("exposure_us", "analogue_gain", "colour_gains")}
        source["lens_position_dpt"] = lens_source if has_af else "none"
        return LockedSettings(exposure_us * 1e-6, gain, (gains[0], gains[1]), float(lens) if has_af and lens is not None
                              else None, source)

    def _clamp(self, control: str, value: Any) -> Any:
        """``value`` within the camera's advertised range of ``control`` (the config's value is
        refused instead when it lies outside)."""
        lo, hi = self._cam.camera_controls[control][:2]
        key = {"ExposureTime": "exposure_us", "AnalogueGain": "analogue_gain"}[control]
        if not lo <= value <= hi:
            if self.requested[key] is not None:
                raise DeviceError(f"{self.name}: [rig.camera] {key} = {value} is outside this camera's range "
                                  f"[{lo}, {hi}]")
            value = type(value)(min(max(value, lo), hi))
        return value

    def _converge(self, *, ae: bool, awb: bool) -> dict:
        """Run auto exposure / white balance until the exposure is steady; the last metadata."""
        cam = self._cam
        cam.set_controls({"AeEnable": ae, "AwbEnable": awb})
        history: list[float] = []
        md: dict = {}
        for _ in range(self.converge_frames):
            md = cam.capture_metadata()
            history.append(float(md["ExposureTime"]) * float(md["AnalogueGain"]))
            if len(history) >= 4 and all(_close(v, history[-1]) for v in history[-4:]):
                return md
        raise DeviceError(f"{self.name}: auto exposure did not settle within {self.converge_frames} frames "
                          "(flickering light?); set [rig.camera] exposure_us and analogue_gain")

    @staticmethod
    def _matches(md: dict, exposure_us: int, gain: float, gains: tuple, lens: float | None) -> bool:
        ok = _close(float(md["ExposureTime"]), exposure_us) and _close(float(md["AnalogueGain"]), gain)
        if "ColourGains" in md:
            ok = ok and all(_close(float(a), float(b)) for a, b in zip(md["ColourGains"], gains))
        if lens is not None and "LensPosition" in md:
            ok = ok and abs(float(md["LensPosition"]) - lens) <= 0.05
        return ok

    # ------------------------------------------------------------------------------- grabbing
    @require_connected
    def grab(self) -> NDArray[np.uint8]:
        """One still at the scan resolution, (H, W, 3) uint8 RGB, with the locked settings.

        Raises
        ------
        DeviceError
            The frame has another size, or its metadata no longer show the locked exposure/gain.
        """
        cam = self._cam
        for _ in range(self.settle_frames):
            cam.capture_metadata()
        request = cam.capture_request()
        try:
            array = request.make_array("main")
            md = request.get_metadata()
        finally:
            request.release()
        h, w = self._intrinsics.height, self._intrinsics.width
        if array.ndim != 3 or array.shape[0] != h or array.shape[1] != w or array.shape[2] < 3:
            raise DeviceError(f"{self.name}: the camera delivered a {array.shape} frame, not ({h}, {w}, 3); "
                              "set [rig.intrinsics] to a size libcamera gives for stills")
        locked = self.locked
        assert locked is not None
        exposure_us = round(locked.exposure_s * 1e6)
        if not (_close(float(md["ExposureTime"]), exposure_us) and _close(float(md["AnalogueGain"]), locked.analogue_gain)):
            raise DeviceError(f"{self.name}: the frame was exposed {md['ExposureTime']} µs at gain {md['AnalogueGain']}, "
                              f"not the locked {exposure_us} µs at {locked.analogue_gain:.3g}; reconnect the camera")
        self.last_metadata = FrameMetadata(
            exposure_s=float(md["ExposureTime"]) * 1e-6, analogue_gain=float(md["AnalogueGain"]),
            digital_gain=float(md["DigitalGain"]) if "DigitalGain" in md else None,
            colour_gains=tuple(float(v) for v in md["ColourGains"]) if "ColourGains" in md else None,  # type: ignore[arg-type]
            lens_position_dpt=float(md["LensPosition"]) if "LensPosition" in md else None,
            sensor_temperature_c=float(md["SensorTemperature"]) if "SensorTemperature" in md
            and math.isfinite(float(md["SensorTemperature"])) else None,
            sensor_timestamp_ns=int(md["SensorTimestamp"]) if "SensorTimestamp" in md else None)
        return np.ascontiguousarray(array[..., 2::-1])  # RGB888 is B, G, R in memory

    @require_connected
    def grab_jpeg(self, quality: int = 92) -> bytes:
        """One still as JPEG bytes (encoded here, from :meth:`grab`)."""
        from leafprobe.io import encode_jpeg

        return encode_jpeg(self.grab(), quality=quality)
