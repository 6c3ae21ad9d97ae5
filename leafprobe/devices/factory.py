"""Device factory: the only code that branches on a device's ``backend``.

``open_cnc``, ``open_gimbal``, ``open_camera`` and ``open_fluorometer`` build (but do not connect)
one device from the rig configuration: the device's frontend (:class:`~leafprobe.devices.cnc.frontend.CNC`,
:class:`~leafprobe.devices.gimbal.frontend.Gimbal`, :class:`~leafprobe.devices.camera.frontend.Camera`,
:class:`~leafprobe.devices.ambit.frontend.Fluorometer`), which owns the contract, over the
configured backend (``device.backend``). :func:`open_rig` builds the whole rig as a :class:`Rig`,
which connects every device on ``with`` and closes them on exit.

=============  ========================  =================================================
device         backend                   backend class
=============  ========================  =================================================
cnc            ``sim``                   :class:`leafprobe.devices.cnc.sim.SimCNC`
cnc            ``serial``                ``leafprobe.devices.cnc.grbl.GrblCNC``
cnc            ``rcom``                  ``leafprobe.devices.cnc.rcom.RcomCNC``
gimbal         ``sim``                   :class:`leafprobe.devices.gimbal.sim.SimGimbal`
gimbal         ``serial``                ``leafprobe.devices.gimbal.feather.FeatherGimbal``
gimbal         ``rcom``                  ``leafprobe.devices.gimbal.rcom.RcomGimbal``
camera         ``sim``                   :class:`leafprobe.devices.camera.sim.SimCamera`
camera         ``picamera2``             ``leafprobe.devices.camera.picamera.PiCamera``
camera         ``rcom``                  ``leafprobe.devices.camera.rcom.RcomCamera``
ambit          ``sim``                   ``leafprobe.devices.ambit.sim.SimFluorometer``
ambit          ``serial``                ``leafprobe.devices.ambit.serial.AmbitSensor``
ambit          ``rcom``                  ``leafprobe.devices.ambit.rcom.RcomFluorometer``
=============  ========================  =================================================

Real backends are imported lazily and built with ``Cls.from_config(backend_config, rig_config)``;
simulated ones get the shared :class:`~leafprobe.sim.twin.DigitalTwin` as well. The frontend is
built with ``Frontend.from_config(backend, rig_config)``. :func:`open_twin` is the one place a
twin is assembled (the plant of a :class:`SimPlant`, placed by the scan path); :func:`open_rig`
calls it when a device is simulated and no twin is given (default plant: ``pilea``, seed 0).
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from leafprobe.clock import Clock, RealClock
from leafprobe.errors import ConfigError
from leafprobe.geometry import CameraIntrinsics, HeadKinematics
from leafprobe.config import Config

if TYPE_CHECKING:
    from leafprobe.config import RigConfig
    from leafprobe.devices.ambit.frontend import Fluorometer
    from leafprobe.devices.camera.frontend import Camera
    from leafprobe.devices.cnc.frontend import CNC
    from leafprobe.devices.gimbal.frontend import Gimbal
    from leafprobe.sim.twin import DigitalTwin

logger = logging.getLogger(__name__)

__all__ = ["Rig", "SimPlant", "open_rig", "open_twin", "open_cnc", "open_gimbal", "open_camera",
           "open_fluorometer", "open_backend", "frontend"]

_BACKENDS: dict[str, dict[str, tuple[str, str]]] = {
    "cnc": {
        "sim": ("leafprobe.devices.cnc.sim", "SimCNC"),
        "serial": ("leafprobe.devices.cnc.grbl", "GrblCNC"),
        "rcom": ("leafprobe.devices.cnc.rcom", "RcomCNC"),
    },
    "gimbal": {
        "sim": ("leafprobe.devices.gimbal.sim", "SimGimbal"),
        "serial": ("leafprobe.devices.gimbal.feather", "FeatherGimbal"),
        "rcom": ("leafprobe.devices.gimbal.rcom", "RcomGimbal"),
    },
    "camera": {
        "sim": ("leafprobe.devices.camera.sim", "SimCamera"),
        "picamera2": ("leafprobe.devices.camera.picamera", "PiCamera"),
        "rcom": ("leafprobe.devices.camera.rcom", "RcomCamera"),
    },
    "ambit": {
        "sim": ("leafprobe.devices.ambit.sim", "SimFluorometer"),
        "serial": ("leafprobe.devices.ambit.serial", "AmbitSensor"),
        "rcom": ("leafprobe.devices.ambit.rcom", "RcomFluorometer"),
    },
}


_FRONTENDS: dict[str, tuple[str, str]] = {
    "cnc": ("leafprobe.devices.cnc.frontend", "CNC"),
    "gimbal": ("leafprobe.devices.gimbal.frontend", "Gimbal"),
    "camera": ("leafprobe.devices.camera.frontend", "Camera"),
    "ambit": ("leafprobe.devices.ambit.frontend", "Fluorometer"),
}


def _load(device: str, backend: str) -> type:
    try:
        module_name, cls_name = _BACKENDS[device][backend]
    except KeyError:
        allowed = ", ".join(_BACKENDS.get(device, {}))
        raise ConfigError(f"rig.{device}.backend {backend!r} is not supported; use one of {allowed}") from None
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and (module_name == err.name or module_name.startswith(err.name + ".")):
            raise ConfigError(
                f"rig.{device}.backend {backend!r} needs {module_name}, which this installation lacks; "
                f"choose another backend for rig.{device}"
            ) from None
        raise ConfigError(
            f"rig.{device}.backend {backend!r} needs the Python package {err.name!r}; install it "
            f"or choose another backend for rig.{device}"
        ) from None
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise ConfigError(f"{module_name} has no {cls_name}; rig.{device}.backend {backend!r} is unavailable") from None


@dataclass(frozen=True)
class SimPlant:
    """The simulated plant a digital twin shows (see :meth:`~leafprobe.sim.twin.DigitalTwin.from_config`).

    Parameters
    ----------
    kind : str
        Plant kind, one of :data:`leafprobe.sim.plants.PLANT_KINDS`.
    seed : int
        Seed of the plant and of the sensor noise.
    leaves : int, optional
        Leaf count (default: the kind's).
    scale : float
        Image scale of the simulated camera (intrinsics scaled with it), e.g. 0.5 for tests.
    variation : bool, optional
        Randomised lighting, noise and camera-pose error (default: per plant kind).
    leaf_shift_m : float
        Largest rigid shift of a leaf between scan and probe, metres (0: the plant as scanned).
    leaf_angle_deg : float
        Largest rigid rotation of a leaf between scan and probe, degrees.
    movement_seed : int
        Seed of that movement.
    """

    kind: str = "pilea"
    seed: int = 0
    leaves: int | None = None
    scale: float = 1.0
    variation: bool | None = None
    leaf_shift_m: float = 0.0
    leaf_angle_deg: float = 0.0
    movement_seed: int = 0


def open_twin(config: "Config | RigConfig", plant: SimPlant | None = None, *, clock: Clock | None = None,
              position_source: Callable[[], Any] | None = None,
              angles_source: Callable[[], tuple[float, float]] | None = None) -> "DigitalTwin":
    """The digital twin the simulated devices share: the one place a twin is assembled.

    Parameters
    ----------
    config : Config or RigConfig
        The rig (kinematics, intrinsics) and the scan path, whose centre and base height place the
        plant; a bare ``RigConfig`` places it on the default scan path.
    plant : SimPlant, optional
        The simulated plant (default: pilea, seed 0, as scanned).
    clock : Clock, optional
        The twin's clock (default: a new simulated clock).
    position_source : callable, optional
        ``() -> (3,)`` metres: where the CNC is, when it is not simulated in this process.
    angles_source : callable, optional
        ``() -> (pan, tilt)`` radians: where a real gimbal points.

    Returns
    -------
    DigitalTwin

    Raises
    ------
    ConfigError
        Unknown plant kind, leaf count out of range, or image scale out of (0, 4].
    """
    from leafprobe.sim.twin import DigitalTwin

    if not isinstance(config, Config):
        config = Config(rig=config)
    plant = plant if plant is not None else SimPlant()
    twin = DigitalTwin.from_config(config, plant=plant.kind, seed=plant.seed, leaves=plant.leaves, clock=clock,
                                   scale=plant.scale, variation=plant.variation,
                                   position_source=position_source, angles_source=angles_source)
    if plant.leaf_shift_m > 0 or plant.leaf_angle_deg > 0:
        twin.move_leaves(seed=plant.movement_seed, max_shift_m=plant.leaf_shift_m,
                         max_angle_deg=plant.leaf_angle_deg)
    return twin


def open_backend(device: str, rig_config: "RigConfig", *, twin: "DigitalTwin | None" = None) -> Any:
    """The configured backend of ``device`` (``"cnc"``, ``"gimbal"``, ``"camera"``, ``"ambit"``),
    without its frontend and not connected.

    Parameters
    ----------
    device : str
        ``"cnc"``, ``"gimbal"``, ``"camera"`` or ``"ambit"``.
    rig_config : RigConfig
        The rig; ``rig_config.<device>.backend`` chooses the backend.
    twin : DigitalTwin, optional
        Shared by simulated backends (default for a camera or sensor: :func:`open_twin`).

    Raises
    ------
    ConfigError
        Unknown backend, or its driver module is not installed.
    """
    backend_config = getattr(rig_config, device)
    cls = _load(device, backend_config.backend)
    if backend_config.backend == "sim":
        if twin is None and device in ("camera", "ambit"):
            twin = open_twin(rig_config)
        return cls.from_config(backend_config, rig_config, twin=twin)
    return cls.from_config(backend_config, rig_config)


def frontend(device: str, backend: Any, rig_config: "RigConfig") -> Any:
    """``backend`` behind the frontend of ``device``, configured from ``rig_config``.

    Parameters
    ----------
    device : str
        ``"cnc"``, ``"gimbal"``, ``"camera"`` or ``"ambit"``.
    backend : object
        A backend of that device (not connected).
    rig_config : RigConfig
        Limits, speeds and kinematics the frontend enforces.
    """
    module_name, cls_name = _FRONTENDS[device]
    return getattr(importlib.import_module(module_name), cls_name).from_config(backend, rig_config)


def _build(device: str, rig_config: "RigConfig", twin: "DigitalTwin | None") -> Any:
    return frontend(device, open_backend(device, rig_config, twin=twin), rig_config)


def open_cnc(rig_config: "RigConfig", *, twin: "DigitalTwin | None" = None) -> "CNC":
    """The configured CNC (not yet connected).

    Parameters
    ----------
    rig_config : RigConfig
        The rig; ``rig_config.cnc.backend`` chooses the backend.
    twin : DigitalTwin, optional
        Told the position by a simulated CNC.

    Raises
    ------
    ConfigError
        Unknown backend, or its driver module is not installed.
    """
    return _build("cnc", rig_config, twin)


def open_gimbal(rig_config: "RigConfig", *, twin: "DigitalTwin | None" = None) -> "Gimbal":
    """The configured gimbal (not yet connected). Raises ConfigError as :func:`open_cnc`.

    Parameters
    ----------
    rig_config : RigConfig
        The rig; ``rig_config.gimbal.backend`` chooses the backend.
    twin : DigitalTwin, optional
        Told the angles by a simulated gimbal.
    """
    return _build("gimbal", rig_config, twin)


def open_camera(rig_config: "RigConfig", *, twin: "DigitalTwin | None" = None) -> "Camera":
    """The configured camera (not yet connected). Raises ConfigError as :func:`open_cnc`.

    Parameters
    ----------
    rig_config : RigConfig
        The rig; ``rig_config.camera.backend`` chooses the backend.
    twin : DigitalTwin, optional
        Rendered by a simulated camera (default: :func:`open_twin`).
    """
    return _build("camera", rig_config, twin)


def open_fluorometer(rig_config: "RigConfig", *, twin: "DigitalTwin | None" = None) -> "Fluorometer":
    """The configured fluorometer (not yet connected). Raises ConfigError as :func:`open_cnc`.

    Parameters
    ----------
    rig_config : RigConfig
        The rig; ``rig_config.ambit.backend`` chooses the backend.
    twin : DigitalTwin, optional
        Measured by a simulated sensor (default: :func:`open_twin`).
    """
    return _build("ambit", rig_config, twin)


@dataclass
class Rig:
    """The robot's devices, built from a :class:`~leafprobe.config.RigConfig`.

    ``with rig:`` connects every device (in the order cnc, gimbal, camera, ambit) and closes the
    connected ones on exit, even after an error.

    Parameters
    ----------
    cnc, gimbal, camera : CNC, Gimbal, Camera
    ambit : Fluorometer or None
        The fluorescence sensor (``None`` when not opened, e.g. for a scan).
    kinematics : HeadKinematics
    intrinsics : CameraIntrinsics
        The rig's nominal camera intrinsics (the camera's own ``intrinsics`` may be scaled).
    clock : Clock
        The clock sequences use for waits (the twin's for a simulated rig).
    twin : DigitalTwin or None
        The digital twin shared by the simulated devices.
    config : RigConfig
    _open : list
        The devices :meth:`connect` opened (internal).
    """

    cnc: "CNC"
    gimbal: "Gimbal"
    camera: "Camera"
    ambit: "Fluorometer | None"
    kinematics: HeadKinematics
    intrinsics: CameraIntrinsics
    clock: Clock
    twin: "DigitalTwin | None" = None
    config: "RigConfig | None" = None
    _open: list = field(default_factory=list, repr=False)

    @property
    def fluorometer(self) -> "Fluorometer | None":
        """Alias of :attr:`ambit`."""
        return self.ambit

    @property
    def devices(self) -> list:
        return [d for d in (self.cnc, self.gimbal, self.camera, self.ambit) if d is not None]

    def connect(self) -> None:
        """Connect every device; on a failure close those already connected and re-raise."""
        try:
            for d in self.devices:
                d.connect()
                self._open.append(d)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the devices this rig connected (reverse order); errors are logged, not raised."""
        while self._open:
            d = self._open.pop()
            try:
                d.close()
            except Exception as err:  # closing must not hide the original error
                logger.warning("closing %s failed: %s", getattr(d, "name", d), err)

    def __enter__(self) -> "Rig":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_rig(config: "Config | RigConfig", *, plant: SimPlant | None = None, twin: "DigitalTwin | None" = None,
             fluorometer: bool = True) -> Rig:
    """Build the rig and, when a device is simulated, its digital twin (not yet connected; use
    ``with open_rig(...) as rig``). The one function that assembles a rig.

    Parameters
    ----------
    config : Config or RigConfig
        The rig's devices; with a whole ``Config`` the twin's plant stands at the scan path's
        centre.
    plant : SimPlant, optional
        The simulated plant of the twin (default: pilea, seed 0); see :func:`open_twin`.
    twin : DigitalTwin, optional
        A twin already built, shared by the simulated devices instead of a new one.
    fluorometer : bool
        Also open the fluorescence sensor (``ambit``).

    Returns
    -------
    Rig
        ``rig.twin`` is the twin, ``None`` when no device is simulated.

    Raises
    ------
    ConfigError
        A backend is unknown or its driver is not installed; a bad plant (see :func:`open_twin`).
    """
    rig_config = getattr(config, "rig", config)
    devices = ("cnc", "gimbal", "camera") + (("ambit",) if fluorometer else ())
    if twin is None and any(getattr(rig_config, d).backend == "sim" for d in devices):
        twin = open_twin(config, plant)
    cnc = open_cnc(rig_config, twin=twin)
    gimbal = open_gimbal(rig_config, twin=twin)
    camera = open_camera(rig_config, twin=twin)
    ambit = open_fluorometer(rig_config, twin=twin) if fluorometer else None
    clock: Clock = twin.clock if twin is not None and rig_config.cnc.backend == "sim" else RealClock()
    return Rig(cnc=cnc, gimbal=gimbal, camera=camera, ambit=ambit,
               kinematics=rig_config.kinematics.to_kinematics(),
               intrinsics=rig_config.intrinsics.to_intrinsics(), clock=clock, twin=twin, config=rig_config)
