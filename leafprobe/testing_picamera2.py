"""A stand-in for the ``picamera2`` package (Raspberry Pi OS only), for testing the Pi camera backend.

It models the documented calls a still scanner uses (``../shared/reference/picamera2.md`` and
the picamera2 manual) and nothing else:

- ``Picamera2(camera_num=0)`` with ``camera_properties`` and ``camera_controls``; a second open
  of the same camera in the process fails, as on a Pi;
- ``create_still_configuration(main={"size": (w, h), "format": "RGB888"}, buffer_count=1)``,
  ``configure``, ``start``, ``stop``, ``close``;
- ``set_controls`` with libcamera's control names, checked against ``camera_controls`` (name
  and range); new values reach the frames ``control_latency`` frames later;
- ``capture_metadata``, ``capture_array("main")`` (RGB888 is stored **BGR** in memory),
  ``capture_request()`` -> ``make_array("main")`` / ``get_metadata()`` / ``release()``,
  ``capture_file(fileobj, format="jpeg")`` with ``options["quality"]``, ``autofocus_cycle()``.

Any other attribute raises :class:`NotImplementedError` naming it, so a backend that calls
something this fake does not model fails loudly instead of passing against an invented API.

The frames show a fixed scene, a green disc (the "plant") on a dark grey background, lit so that
the pixel values follow exposure x gain x colour gains; auto exposure and auto white balance
converge over frames while enabled (``AeEnable``/``AwbEnable``), so a backend that does not lock
them sees the exposure drift from frame to frame.

Use :func:`install` in a test (``monkeypatch``) to make ``import picamera2`` return this module.
"""

from __future__ import annotations

import io
import sys
import threading
import types
from typing import Any

import numpy as np

__all__ = ["Picamera2", "install", "FakeSensor"]

#: The IMX708 (Camera Module 3) as picamera2 reports it, shortened to the keys used here.
_PROPERTIES = {"Model": "imx708", "PixelArraySize": (4608, 2592), "UnitCellSize": (1400, 1400), "Location": 2,
               "Rotation": 180}
#: libcamera control name -> (min, max, default), as ``camera_controls`` reports them.
_CONTROLS: dict[str, tuple[Any, Any, Any]] = {
    "AeEnable": (False, True, True),
    "ExposureTime": (26, 112015443, 20000),
    "AnalogueGain": (1.122, 16.0, 1.122),
    "AwbEnable": (False, True, True),
    "ColourGains": (0.0, 32.0, None),
    "AfMode": (0, 2, 0),
    "AfTrigger": (0, 1, 0),
    "LensPosition": (0.0, 15.0, 1.0),
    "FrameDurationLimits": (33333, 120000000, None),
    "Brightness": (-1.0, 1.0, 0.0),
}
_STILL_FORMATS = ("RGB888", "BGR888", "XRGB8888", "XBGR8888")
_OPEN: set[int] = set()
_OPEN_LOCK = threading.Lock()


def _not_modelled(owner: str, name: str) -> NotImplementedError:
    return NotImplementedError(f"fake picamera2: {owner}.{name} is not modelled; the Pi camera backend must only "
                               "use the documented calls listed in leafprobe/testing_picamera2.py")


class FakeSensor:
    """The scene and sensor behind the fake camera (shared by a test to change the light).

    Parameters
    ----------
    radiance : float
        Scene brightness: pixel value per (µs x gain) on the plant at unit colour gains.
    temperature_c : float or None
        ``SensorTemperature`` reported in the metadata (None: the key is absent).
    lens_target : float
        The lens position (dioptres) an autofocus cycle converges to.
    """

    def __init__(self, radiance: float = 0.01, temperature_c: float | None = 41.5, lens_target: float = 3.3) -> None:
        self.radiance = radiance
        self.temperature_c = temperature_c
        self.lens_target = lens_target


class _Request:
    def __init__(self, array: np.ndarray, metadata: dict) -> None:
        self._array, self._metadata, self._released = array, metadata, False

    def make_array(self, name: str) -> np.ndarray:
        if name != "main":
            raise ValueError(f"fake picamera2: stream {name!r} is not configured (only 'main')")
        self._check()
        return self._array.copy()

    def get_metadata(self) -> dict:
        self._check()
        return dict(self._metadata)

    def release(self) -> None:
        self._released = True

    def _check(self) -> None:
        if self._released:
            raise RuntimeError("fake picamera2: the request was already released")

    def __getattr__(self, name: str) -> Any:
        raise _not_modelled("CompletedRequest", name)


class Picamera2:
    """The fake camera (see the module docstring).

    Parameters
    ----------
    camera_num : int
        Camera index, as picamera2's.
    """

    #: Frames between ``set_controls`` and the first frame that carries the new values.
    control_latency = 3
    #: The sensor of every camera opened next (tests replace it).
    sensor = FakeSensor()

    def __init__(self, camera_num: int = 0) -> None:
        if camera_num != 0:
            raise IndexError(f"fake picamera2: there is no camera {camera_num} (one camera, number 0)")
        with _OPEN_LOCK:
            if camera_num in _OPEN:
                raise RuntimeError("Failed to acquire camera: Device or resource busy")
            _OPEN.add(camera_num)
        self._num = camera_num
        self._sensor = type(self).sensor
        self.camera_properties = dict(_PROPERTIES)
        self.camera_controls = dict(_CONTROLS)
        self.options: dict[str, Any] = {"quality": 90, "compress_level": 1}
        self._config: dict | None = None
        self._started = self._closed = False
        self._frame = 0
        self._pending: list[tuple[int, dict]] = []
        self._state = {"AeEnable": True, "ExposureTime": 20000, "AnalogueGain": 1.122, "AwbEnable": True,
                       "ColourGains": (1.0, 1.0), "AfMode": 0, "LensPosition": 1.0}
        #: Every call made, for tests: (method, arguments).
        self.calls: list[tuple[str, Any]] = []

    # ------------------------------------------------------------------------- configuration
    def create_still_configuration(self, main: dict | None = None, buffer_count: int = 1, **kwargs: Any) -> dict:
        self._alive()
        unknown = set(kwargs) - {"lores", "raw", "transform", "colour_space", "queue", "display", "encode", "controls"}
        if unknown:
            raise TypeError(f"create_still_configuration() got unexpected arguments {sorted(unknown)}")
        main = dict(main or {})
        bad = set(main) - {"size", "format"}
        if bad:
            raise ValueError(f"fake picamera2: main stream keys {sorted(bad)} are not allowed (size, format)")
        size = tuple(main.get("size", self.camera_properties["PixelArraySize"]))
        fmt = main.get("format", "BGR888")
        if len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size):
            raise ValueError(f"fake picamera2: size must be (width, height) in pixels, got {size!r}")
        full = self.camera_properties["PixelArraySize"]
        if size[0] > full[0] or size[1] > full[1]:
            raise ValueError(f"fake picamera2: size {size} exceeds the sensor's {full}")
        if fmt not in _STILL_FORMATS:
            raise ValueError(f"fake picamera2: format {fmt!r} is not one of {_STILL_FORMATS}")
        if not isinstance(buffer_count, int) or buffer_count < 1:
            raise ValueError("fake picamera2: buffer_count must be a positive integer")
        return {"use_case": "still", "main": {"size": size, "format": fmt}, "buffer_count": buffer_count,
                "controls": dict(kwargs.get("controls") or {})}

    def configure(self, config: dict) -> None:
        self._alive()
        if self._started:
            raise RuntimeError("fake picamera2: configure() while the camera is running; stop() it first")
        if not isinstance(config, dict) or config.get("use_case") != "still":
            raise ValueError("fake picamera2: configure() takes what create_still_configuration() returned")
        self.calls.append(("configure", config))
        self._config = config
        if config["controls"]:
            self.set_controls(config["controls"])

    def start(self) -> None:
        self._alive()
        if self._config is None:
            raise RuntimeError("fake picamera2: start() before configure()")
        self.calls.append(("start", None))
        self._started = True

    def stop(self) -> None:
        self._alive()
        self.calls.append(("stop", None))
        self._started = False

    def close(self) -> None:
        if self._closed:
            return
        self.calls.append(("close", None))
        self._started, self._closed = False, True
        with _OPEN_LOCK:
            _OPEN.discard(self._num)

    # ------------------------------------------------------------------------------ controls
    def set_controls(self, controls: dict) -> None:
        self._alive()
        if not isinstance(controls, dict):
            raise TypeError("set_controls() takes a dict of control name -> value")
        for name, value in controls.items():
            if name not in self.camera_controls:
                raise RuntimeError(f"Control {name!r} is not advertised by libcamera")
            lo, hi, _ = self.camera_controls[name]
            values = value if isinstance(value, (tuple, list)) else (value,)
            if name == "ColourGains" and len(values) != 2:
                raise ValueError("ColourGains takes (red, blue)")
            for v in values:
                if isinstance(lo, bool):
                    if not isinstance(v, bool):
                        raise TypeError(f"control {name} takes a bool, got {v!r}")
                elif not isinstance(v, (int, float)) or not lo <= v <= hi:
                    raise ValueError(f"control {name} = {v!r} is outside [{lo}, {hi}]")
            if name == "ExposureTime" and not isinstance(value, int):
                raise TypeError("control ExposureTime takes an integer number of microseconds")
        self.calls.append(("set_controls", dict(controls)))
        self._pending.append((self._frame + self.control_latency, dict(controls)))

    def autofocus_cycle(self) -> bool:
        self._alive()
        self._require_started("autofocus_cycle")
        self.calls.append(("autofocus_cycle", None))
        for _ in range(8):  # the cycle runs over frames (pending controls arrive meanwhile)
            self._next_frame()
        if self._state["AfMode"] != 1:
            return False  # the manual: AfMode must be Auto for a cycle
        self._state["LensPosition"] = self._sensor.lens_target
        return True

    # ------------------------------------------------------------------------------ capture
    def capture_metadata(self) -> dict:
        self._require_started("capture_metadata")
        return self._next_frame()[1]

    def capture_array(self, name: str = "main") -> np.ndarray:
        self._require_started("capture_array")
        if name != "main":
            raise ValueError(f"fake picamera2: stream {name!r} is not configured (only 'main')")
        return self._next_frame()[0]

    def capture_request(self) -> _Request:
        self._require_started("capture_request")
        return _Request(*self._next_frame())

    def capture_file(self, file_output: Any, name: str = "main", format: str | None = None) -> dict:
        from PIL import Image

        self._require_started("capture_file")
        if format not in ("jpeg", "jpg") or not hasattr(file_output, "write"):
            raise ValueError("fake picamera2: capture_file() is modelled for a file object and format='jpeg' only")
        array, metadata = self._next_frame()
        rgb = array[..., ::-1] if self._config["main"]["format"] == "RGB888" else array
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=int(self.options["quality"]))
        file_output.write(buf.getvalue())
        return metadata

    def __getattr__(self, name: str) -> Any:
        raise _not_modelled("Picamera2", name)

    # ------------------------------------------------------------------------------ internals
    def _alive(self) -> None:
        if self._closed:
            raise RuntimeError("fake picamera2: the camera was closed")

    def _require_started(self, what: str) -> None:
        self._alive()
        if not self._started:
            raise RuntimeError(f"fake picamera2: {what}() before start()")

    def _next_frame(self) -> tuple[np.ndarray, dict]:
        self._frame += 1
        for _due, controls in [p for p in self._pending if p[0] <= self._frame]:
            self._state.update(controls)
        self._pending = [p for p in self._pending if p[0] > self._frame]
        s = self._state
        exposed = dict(s)  # the settings this frame is exposed with (reported in its metadata)
        w, h = self._config["main"]["size"]
        yy, xx = np.mgrid[0:h, 0:w]
        plant = (xx - w / 2) ** 2 + (yy - h / 2) ** 2 < (min(w, h) / 4) ** 2
        base = np.where(plant[..., None], np.array([0.35, 1.0, 0.25]), np.array([0.25, 0.25, 0.25]))
        r_gain, b_gain = s["ColourGains"]
        light = self._sensor.radiance * s["ExposureTime"] * s["AnalogueGain"]
        rgb = base * light * np.array([r_gain / 1.8, 1.0, b_gain / 1.6])
        mean = float(rgb.mean())
        if s["AeEnable"] and mean > 0:  # auto exposure walks towards a mean level of 60
            target = s["ExposureTime"] * (60.0 / mean) ** 0.5
            s["ExposureTime"] = int(min(max(target, 100), 200000))
        if s["AwbEnable"]:  # grey world on the background: gains walk towards (1.8, 1.6)
            s["ColourGains"] = (r_gain + 0.5 * (1.8 - r_gain), b_gain + 0.5 * (1.6 - b_gain))
        img = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        fmt = self._config["main"]["format"]
        array = img[..., ::-1].copy() if fmt in ("RGB888", "XRGB8888") else img  # RGB888 is BGR in memory
        if fmt.startswith("X"):
            array = np.concatenate([array, np.full((h, w, 1), 255, np.uint8)], axis=2)
        s = exposed
        md = {"SensorTimestamp": 1_000_000_000 + self._frame * 33_333_000, "ExposureTime": int(s["ExposureTime"]),
              "AnalogueGain": float(s["AnalogueGain"]), "DigitalGain": 1.0,
              "ColourGains": (float(s["ColourGains"][0]), float(s["ColourGains"][1])), "ColourTemperature": 4800,
              "Lux": 400.0, "FrameDuration": max(33333, int(s["ExposureTime"]) + 1000), "FocusFoM": 900,
              "LensPosition": float(s["LensPosition"]), "ScalerCrop": (0, 0, 4608, 2592)}
        if self._sensor.temperature_c is not None:
            md["SensorTemperature"] = float(self._sensor.temperature_c)
        return array, md


def install(monkeypatch: Any, sensor: FakeSensor | None = None) -> types.ModuleType:
    """Make ``import picamera2`` return this fake for the rest of the test (pytest ``monkeypatch``).

    Parameters
    ----------
    monkeypatch : pytest.MonkeyPatch
        The test's ``monkeypatch`` fixture.
    sensor : FakeSensor, optional
        The simulated sensor (default: a new one).

    Returns
    -------
    module
        The fake ``picamera2`` module (its ``Picamera2`` class is this module's).
    """
    module = types.ModuleType("picamera2")
    module.__doc__ = "fake picamera2 (leafprobe.testing_picamera2)"
    cls = type("Picamera2", (Picamera2,), {"sensor": sensor or FakeSensor()})
    module.Picamera2 = cls  # type: ignore[attr-defined]

    def module_getattr(name: str) -> Any:
        raise _not_modelled("picamera2", name)

    module.__getattr__ = module_getattr  # type: ignore[attr-defined]
    with _OPEN_LOCK:
        _OPEN.clear()  # a fresh process, as far as the camera is concerned
    monkeypatch.setitem(sys.modules, "picamera2", module)
    return module
