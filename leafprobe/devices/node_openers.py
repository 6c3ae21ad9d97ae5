"""Device openers for the nodes' ``--device sim|URL`` options (through the device factory).

An opener is a function that builds a new, not yet connected device; :class:`DeviceGuard` calls it
again to reconnect after the device was lost. In sim mode the gimbal node's camera renders from the
CNC position, which lives in the CNC node's process: its digital twin gets a ``position_source``
that asks the CNC node (found through the registry) for ``cnc-get-position``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from leafprobe.clock import RealClock, SimClock
from leafprobe.config import Config, Picamera2Backend, RigConfig, SerialBackend, SimBackend
from leafprobe.devices import factory
from leafprobe.devices.camera.picamera import import_picamera2
from leafprobe.errors import ConfigError, DeviceError
from leafprobe.rcom import RcomClient, RcomError
from leafprobe.rcom import methods as M

logger = logging.getLogger(__name__)

__all__ = ["cnc_opener", "gimbal_node_openers", "NodeDevices", "RcomPositionSource"]


def _backend(device: str, *, baudrate: int, what: str) -> SimBackend | SerialBackend:
    if device == "sim":
        return SimBackend()
    if not device or device in ("none", "rcom"):
        raise ConfigError(f"--device for the {what} must be 'sim' or a pyserial URL, got {device!r}")
    if baudrate == 1200:
        raise ConfigError("--baudrate 1200 is the Arduino 'touch' that reboots a Feather M0 into its bootloader; "
                          "use any other rate")
    return SerialBackend(port=device, baudrate=baudrate)


def cnc_opener(device: str, rig: RigConfig, *, baudrate: int = 115200,
               sim_speedup: float = float("inf")) -> Callable[[], Any]:
    """Opener of the CNC node's device: the simulated CNC (``"sim"``) or grbl on a pyserial URL.

    ``sim_speedup`` sets how much faster than real time the simulated CNC moves (inf: instantly).

    Parameters
    ----------
    device : str
        ``"sim"`` or the pyserial URL of the grbl board.
    rig : RigConfig
        Workspace, speed and limits of the CNC.
    baudrate : int
        Serial rate of the grbl board.
    sim_speedup : float
        How much faster than real time the simulated CNC runs (inf: no waits).
    """
    rig = rig.model_copy(update={"cnc": _backend(device, baudrate=baudrate, what="CNC")})
    if device != "sim":
        return lambda: factory.open_cnc(rig)

    def open_sim() -> Any:
        cnc = factory.open_cnc(rig)
        if sim_speedup != float("inf"):
            cnc.backend.clock = _sim_clock(sim_speedup)
        return cnc

    return open_sim


def _sim_clock(speedup: float) -> Any:
    if speedup == 1.0:
        return RealClock()
    return SimClock(speedup=speedup)


class RcomPositionSource:
    """A digital twin's CNC ``position_source`` that asks the CNC node for ``cnc-get-position``.

    Parameters
    ----------
    topic : str
        The CNC node's registry topic.
    registry : str
        Registry ``HOST:PORT``.
    timeout_s : float
        Per-call timeout, seconds.
    token : str, optional
        The rig's RCOM token.
    """

    def __init__(self, topic: str = "cnc", registry: str = "127.0.0.1:10101", timeout_s: float = 5.0,
                 token: str | None = None) -> None:
        self._client = RcomClient(topic=topic, registry=registry, timeout_s=timeout_s, client_id="twin-position",
                                  token=token)
        self._lock = threading.Lock()

    def __call__(self) -> np.ndarray:
        """The CNC position now, (3,) metres.

        Raises
        ------
        DeviceError
            The CNC node cannot be reached or does not know its position.
        """
        try:
            with self._lock:
                r = self._client.call(M.CNC_GET_POSITION)
            return np.array([r["x"], r["y"], r["z"]], dtype=float)
        except RcomError as err:
            problem = err
        # raised outside the except block: this is not the camera's own link failing
        raise DeviceError(f"simulated camera: no CNC position from topic '{self._client.topic}' "
                          f"(registry {self._client.registry}): {problem}")

    def close(self) -> None:
        self._client.close()


@dataclass
class NodeDevices:
    """What the gimbal node serves: one opener per device (None: not served), the backend of
    each device (``"sim"``, ``"serial <port>"``, ``"picamera2"``, ``"none"``) and a cleanup.

    Parameters
    ----------
    gimbal : callable
        Opener of the gimbal.
    camera : callable, optional
        Opener of the camera (None: not served).
    fluorometer : callable, optional
        Opener of the fluorescence sensor (None: not served).
    closers : list of callable
        Called when the node stops (e.g. the CNC position source's client).
    backends : dict of str to str
        Per device, the backend served (``"sim"``, ``"serial PORT"``, ``"none"``).
    """

    gimbal: Callable[[], Any]
    camera: Callable[[], Any] | None = None
    fluorometer: Callable[[], Any] | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    backends: dict[str, str] = field(default_factory=dict)

    def describe(self) -> str:
        """One line naming every device's backend, e.g. ``gimbal: serial /dev/ttyACM0, camera: picamera2``."""
        return ", ".join(f"{k}: {v}" for k, v in self.backends.items())

    def close(self) -> None:
        for c in self.closers:
            try:
                c()
            except Exception:  # noqa: BLE001 - shutdown is best effort
                logger.debug("node cleanup failed", exc_info=True)


def gimbal_node_openers(config: Config, *, gimbal: str = "sim", camera: str = "sim", fluorometer: str = "sim",
                        registry: str = "127.0.0.1:10101", cnc_topic: str = "cnc", plant: str = "pilea",
                        plant_seed: int = 0, leaves: int | None = None, image_scale: float = 1.0,
                        baudrate: int = 115200, sim_speedup: float = float("inf"), ambit_device: str | None = None,
                        ambit_baudrate: int = 115200, allow_sim: bool = False,
                        token: str | None = None) -> NodeDevices:
    """Openers of the Pi Zero node's devices.

    Parameters
    ----------
    config : Config
        Rig (kinematics, intrinsics, backends; ``[rig.camera]`` settings of a picamera2 camera)
        and scan path (where the simulated plant stands).
    gimbal : str
        ``"sim"`` or the pyserial URL of the Feather M0 gimbal.
    camera : str
        ``"sim"`` (rendered by the twin), ``"picamera2"`` (the Pi camera) or ``"none"``.
    fluorometer : str
        ``"sim"``, ``"serial"`` (the Ambit on ``ambit_device``), the pyserial URL of the Ambit, or
        ``"none"``.
    registry, cnc_topic : str
        Where the simulated camera finds the CNC position (``cnc-get-position`` on that node).
    plant, plant_seed, leaves, image_scale
        The simulated plant and picture scale (see :meth:`DigitalTwin.from_config`).
    baudrate : int
        Serial rate of the gimbal.
    sim_speedup : float
        How much faster than real time the simulated devices run (inf: no waits).
    ambit_device : str, optional
        The Ambit's serial port (with ``fluorometer="serial"``).
    ambit_baudrate : int
        Serial rate of the Ambit.
    allow_sim : bool
        Serve simulated devices beside real ones. Without it a node with a real device and a
        simulated one is refused: it would serve rendered pictures of a virtual plant, or traces
        of a virtual leaf, while the real gimbal moves.
    token : str, optional
        The rig's RCOM token, for the simulated camera's calls to the CNC node.

    Raises
    ------
    ConfigError
        An option value that is not allowed, or real and simulated devices mixed without
        ``allow_sim``.
    """
    if camera not in ("sim", "picamera2", "none"):
        raise ConfigError(f"--camera must be 'sim', 'picamera2' or 'none', got {camera!r}")
    if fluorometer == "serial":
        if not ambit_device:
            raise ConfigError("--fluorometer serial needs --ambit-device PORT (the Ambit's serial port, "
                              "e.g. /dev/ttyUSB1)")
        fluorometer = ambit_device
    elif ambit_device:
        raise ConfigError(f"--ambit-device is for --fluorometer serial; got --fluorometer {fluorometer!r}")
    backends = {"gimbal": "sim" if gimbal == "sim" else f"serial {gimbal}",
                "camera": camera,
                "fluorometer": fluorometer if fluorometer in ("sim", "none") else f"serial {fluorometer}"}
    simulated = [k for k, v in backends.items() if v == "sim"]
    real = [k for k, v in backends.items() if v not in ("sim", "none")]
    if simulated and real and not allow_sim:
        raise ConfigError(
            f"this node would mix real devices ({', '.join(f'{k}: {backends[k]}' for k in real)}) with simulated "
            f"ones ({', '.join(simulated)}: rendered from a virtual plant); give the real "
            + " and ".join({"gimbal": "--device PORT", "camera": "--camera picamera2",
                            "fluorometer": "--fluorometer serial --ambit-device PORT"}[k] for k in simulated)
            + ", 'none' for a device not fitted, or --allow-sim to mix them on purpose")
    rig = config.rig
    updates: dict[str, Any] = {"gimbal": _backend(gimbal, baudrate=baudrate, what="gimbal")}
    if camera == "picamera2":
        import_picamera2()  # off a Pi: refuse now, a node that can never open its camera is no use
    if camera == "sim":
        updates["camera"] = SimBackend()
    elif camera == "picamera2":
        if not isinstance(rig.camera, Picamera2Backend):  # keep [rig.camera]'s picamera2 settings if given
            updates["camera"] = Picamera2Backend()
    if fluorometer != "none":
        updates["ambit"] = _backend(fluorometer, baudrate=ambit_baudrate, what="fluorometer")
    rig = rig.model_copy(update=updates)
    devices = NodeDevices(gimbal=lambda: None, backends=backends)

    twin = None
    current: dict[str, Any] = {}  # the gimbal device the node has open now (the guard reopens it)
    if "sim" in (gimbal, camera, fluorometer):
        source = RcomPositionSource(cnc_topic, registry, token=token)
        devices.closers.append(source.close)
        # behind a real gimbal (--allow-sim), the simulated camera and sensor look where it points
        angles = (lambda: current["gimbal"].get_position()) if gimbal != "sim" else None
        twin = factory.open_twin(config.model_copy(update={"rig": rig}),
                                 factory.SimPlant(plant, seed=plant_seed, leaves=leaves, scale=image_scale),
                                 clock=_sim_clock(sim_speedup), position_source=source, angles_source=angles)

    def open_gimbal() -> Any:
        current["gimbal"] = factory.open_gimbal(rig, twin=twin)
        return current["gimbal"]

    devices.gimbal = open_gimbal
    if camera != "none":
        devices.camera = lambda: factory.open_camera(rig, twin=twin)
    if fluorometer != "none":
        devices.fluorometer = lambda: factory.open_fluorometer(rig, twin=twin)
    return devices
