"""The robot's RCOM nodes: method tables over the device Protocols, and the node main loop.

- :func:`cnc_methods`: the CNC node (topic ``cnc``, ROMI's ``cnc-*`` methods, metres, relative
  speed).
- :func:`gimbal_methods`: the Pi Zero node (topic ``gimbal``): ``gimbal-*`` (degrees),
  ``camera:*`` (JPEG as a binary frame) and ``fluo:*``.
- :class:`DeviceGuard`: wraps a device so that a node that lost it (cable pulled, port closed)
  says so on every call, and tries to reconnect (at most once per ``retry_s``) until it is back.
- :func:`serve_node`: start the server (with its :class:`~leafprobe.rcom._auth.AccessPolicy`),
  register with the registry through a :class:`~leafprobe.rcom._registry.RegistrySession`
  (heartbeat every second, registers again after a loss), unregister on exit.

Safety rules enforced here (``reference/robotics.md`` §10): every parameter is validated on the
event loop *before* a handler is queued, so an invalid request or a target outside the workspace
is refused (-32602) before anything moves; every call has a timeout (motion timeouts from the
length of the motion and its speed); ``cnc-estop`` runs beside the device worker, never queued
behind the motion it is meant to stop.

The command line (``leafprobe node registry|cnc|gimbal``) is in :mod:`leafprobe.cli._node`; the
device openers for ``--device sim|URL`` are in :mod:`leafprobe.devices.node_openers`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import socket
import threading
import time
from typing import Any, Callable, Generic, Iterator, Sequence, TypeVar

import numpy as np

from leafprobe.errors import DeviceNotConnectedError, DeviceTimeoutError, ProtocolError
from leafprobe.geometry import Workspace
from leafprobe.rcom import methods as M
from leafprobe.rcom._auth import AccessPolicy
from leafprobe.rcom._errors import DEVICE_LOST, RcomError
from leafprobe.rcom._loop import parse_address
from leafprobe.rcom._registry import HEARTBEAT_S, RegistrySession
from leafprobe.rcom._server import InvalidParams, Method, Params, RcomServer

logger = logging.getLogger(__name__)

__all__ = [
    "DeviceGuard",
    "cnc_methods",
    "gimbal_methods",
    "serve_node",
    "local_node",
    "PAN_LIMIT_DEG",
    "TILT_LIMIT_DEG",
    "MAX_PATH_POINTS",
]

D = TypeVar("D")
T = TypeVar("T")

#: Largest |pan| accepted by ``gimbal-moveto``, degrees (one turn each way).
PAN_LIMIT_DEG = 360.0
#: Largest |tilt| accepted by ``gimbal-moveto``, degrees (room for the +180° sensor flip).
TILT_LIMIT_DEG = 270.0
#: Most points accepted in one ``cnc-travel``.
MAX_PATH_POINTS = 10_000


# ------------------------------------------------------------------------------- device guard
def _is_link_loss(err: BaseException, device: Any) -> bool:
    """Whether ``err`` means the device itself is gone (not just a refused command)."""
    try:
        import serial  # pyserial

        serial_exc: tuple[type[BaseException], ...] = (serial.SerialException,)
    except ImportError:  # pragma: no cover - pyserial is a dependency
        serial_exc = ()
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, DeviceNotConnectedError):
            return True
        if isinstance(e, (ConnectionError, EOFError, BrokenPipeError) + serial_exc):
            return True
        if isinstance(e, OSError) and not isinstance(e, (TimeoutError, DeviceTimeoutError)):
            return True
        e = e.__cause__ or e.__context__
    return getattr(device, "connected", True) is False


class DeviceGuard(Generic[D]):
    """Own one device for a node; turn a lost device into the same error on every call.

    Parameters
    ----------
    label : str
        What the device is (``"cnc"``, ``"gimbal"``), for messages.
    opener : callable
        ``opener() -> device`` builds a new, not yet connected device; :meth:`open` connects it.
    retry_s : float
        While the device is lost, try to reconnect at most once per ``retry_s`` seconds (a call in
        between is refused at once).
    """

    def __init__(self, label: str, opener: Callable[[], D], *, retry_s: float = 1.0) -> None:
        self.label = label
        self._opener = opener
        self.retry_s = float(retry_s)
        self.device: D | None = None
        self.lost: str | None = "not opened yet"
        self._last_try = -math.inf
        self._lock = threading.Lock()

    def open(self) -> bool:
        """Connect now; on failure record the reason (the node keeps serving and retries)."""
        with self._lock:
            return self._try_open()

    def _try_open(self) -> bool:
        self._last_try = time.monotonic()
        self._discard()
        try:
            device = self._opener()
            device.connect()  # type: ignore[attr-defined]
        except Exception as err:  # noqa: BLE001 - any failure to open = still lost
            self.lost = f"cannot open the {self.label} device: {err}"
            logger.warning("%s: %s", self.label, self.lost)
            return False
        was = self.lost
        self.device, self.lost = device, None
        if was is not None and was != "not opened yet":
            logger.warning("%s: device recovered (was: %s)", self.label, was)
        return True

    def _discard(self) -> None:
        device, self.device = self.device, None
        if device is not None:
            try:
                device.close()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - it is gone anyway
                logger.debug("%s: error closing a lost device", self.label, exc_info=True)

    def close(self) -> None:
        """Close the device (node shutdown)."""
        with self._lock:
            self._discard()
            self.lost = "node stopped"

    def _lost_error(self) -> RcomError:
        return RcomError(
            f"the node has lost its {self.label} device ({self.lost}); it retries every "
            f"{self.retry_s:g} s and will answer again once the device is back",
            code=DEVICE_LOST, data={"type": "DeviceNotConnectedError"},
        )

    def get(self) -> D:
        """The connected device, reconnecting if it was lost and the retry delay has passed."""
        with self._lock:
            if self.device is not None and self.lost is None:
                return self.device
            if time.monotonic() - self._last_try >= self.retry_s and self._try_open():
                assert self.device is not None
                return self.device
            raise self._lost_error()

    def call(self, fn: Callable[[D], T]) -> T:
        """Run ``fn(device)``; if it fails because the device is gone, mark it lost and say so."""
        device = self.get()
        try:
            return fn(device)
        except Exception as err:
            if not _is_link_loss(err, device):
                raise
            with self._lock:
                if self.device is device:
                    self.lost = f"{type(err).__name__}: {err}"
                    logger.error("%s: device lost: %s", self.label, self.lost)
                    self._discard()
                    self._last_try = time.monotonic()
            raise self._lost_error() from err


# -------------------------------------------------------------------------------- CNC node
def _xyz(point: Any, where: str) -> list[float]:
    if not isinstance(point, (list, tuple)) or len(point) != 3:
        raise InvalidParams(f"{where} must be [x, y, z] in metres, got {point!r}")
    out = []
    for v in point:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InvalidParams(f"{where} must hold 3 finite numbers (metres), got {point!r}")
        out.append(float(v))
    return out


def _check_inside(workspace: Workspace, points: np.ndarray, method: str) -> None:
    inside = workspace.contains(points)
    if not np.all(inside):
        i = int(np.flatnonzero(~inside)[0])
        raise InvalidParams(
            f"{method}: target {np.round(points[i], 4).tolist()} m (point {i}) is outside the workspace "
            f"{workspace.bounds.tolist()} m; nothing was moved",
            data={"type": "WorkspaceLimitError"},
        )


def _speed(p: Params, default: float) -> float:
    return p.number("speed", default=default, lo=0.0, hi=1.0, lo_open=True)


def cnc_methods(guard: DeviceGuard, *, workspace: Workspace, max_speed_m_s: float,
                call_timeout_s: float = 10.0, homing_timeout_s: float = 180.0) -> list[Method]:
    """The CNC node's method table over a :class:`~leafprobe.devices.cnc.base.CNC`.

    Parameters
    ----------
    guard : DeviceGuard
        The node's CNC.
    workspace : Workspace
        Targets outside it are refused (-32602) before the device is asked anything, metres.
    max_speed_m_s : float
        The speed of ROMI's relative speed 1.0, m/s.
    call_timeout_s : float
        Timeout of the non-motion calls, seconds.
    homing_timeout_s : float
        Timeout of ``cnc-homing``, seconds.

    Returns
    -------
    list of Method
    """
    if not max_speed_m_s > 0:
        raise ValueError(f"max_speed_m_s must be positive, got {max_speed_m_s}")
    diag = float(np.linalg.norm(np.diff(workspace.bounds, axis=1)))
    busy = {"n": 0}
    busy_lock = threading.Lock()

    def motion(fn: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(device: Any) -> None:
            with busy_lock:
                busy["n"] += 1
            try:
                fn(device)
            finally:
                with busy_lock:
                    busy["n"] -= 1
        return run

    # ---- validation (on the event loop, before anything is queued)
    def v_moveto(params: dict) -> None:
        p = Params(M.CNC_MOVETO, params)
        axes = {k: p.number(k) for k in ("x", "y", "z") if p.has(k)}
        if not axes:
            raise InvalidParams(f"{M.CNC_MOVETO}: give at least one of x, y, z (metres)")
        _speed(p, M.DEFAULT_MOVETO_SPEED)
        lo, hi = workspace.bounds[:, 0], workspace.bounds[:, 1]
        for i, k in enumerate("xyz"):
            if k in axes and not (lo[i] - 1e-12 <= axes[k] <= hi[i] + 1e-12):
                raise InvalidParams(
                    f"{M.CNC_MOVETO}: {k} = {axes[k]} m is outside the workspace [{lo[i]}, {hi[i]}] m; "
                    "nothing was moved", data={"type": "WorkspaceLimitError"})

    def v_travel(params: dict) -> None:
        p = Params(M.CNC_TRAVEL, params)
        path = params.get("path")
        if not isinstance(path, list) or not path:
            raise InvalidParams(f"{M.CNC_TRAVEL}: 'path' must be a non-empty list of [x, y, z] (metres)")
        if len(path) > MAX_PATH_POINTS:
            raise InvalidParams(f"{M.CNC_TRAVEL}: {len(path)} points; at most {MAX_PATH_POINTS} per call")
        pts = np.array([_xyz(q, f"{M.CNC_TRAVEL}: path[{i}]") for i, q in enumerate(path)])
        _speed(p, M.DEFAULT_TRAVEL_SPEED)
        _check_inside(workspace, pts, M.CNC_TRAVEL)

    def v_sync(params: dict) -> None:
        Params(M.CNC_SYNCHRONIZE, params).number("timeout", default=60.0, lo=0.0)

    # ---- handlers (on the device worker)
    def h_moveto(params: dict) -> None:
        p = Params(M.CNC_MOVETO, params)
        v = _speed(p, M.DEFAULT_MOVETO_SPEED) * max_speed_m_s

        def go(cnc: Any) -> None:
            if all(p.has(k) for k in "xyz"):
                target = np.zeros(3)
            else:  # missing axes stay where they are
                target = np.asarray(cnc.get_position(), dtype=float).copy()
            for i, k in enumerate("xyz"):
                if p.has(k):
                    target[i] = float(params[k])
            cnc.move_to(target, speed=v)

        guard.call(motion(go))

    def h_travel(params: dict) -> None:
        p = Params(M.CNC_TRAVEL, params)
        v = _speed(p, M.DEFAULT_TRAVEL_SPEED) * max_speed_m_s
        pts = np.asarray(params["path"], dtype=float)
        guard.call(motion(lambda cnc: cnc.travel(pts, speed=v)))

    def h_position(params: dict) -> dict:
        pos = guard.call(lambda cnc: np.asarray(cnc.get_position(), dtype=float))
        return {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])}

    def h_range(params: dict) -> list:
        return workspace.bounds.tolist()

    def h_info(params: dict) -> dict:
        homed = guard.call(lambda cnc: bool(cnc.is_homed))
        return {"range": workspace.bounds.tolist(), "max-speed": max_speed_m_s, "homed": homed,
                "device": guard.call(lambda cnc: str(cnc.name))}

    def h_estop(params: dict) -> dict:
        logger.warning("cnc: E-STOP requested")
        guard.call(lambda cnc: cnc.stop())
        return {"stopped": True}

    def t_moveto(params: dict) -> float:
        v = _speed(Params(M.CNC_MOVETO, params), M.DEFAULT_MOVETO_SPEED) * max_speed_m_s
        return M.motion_timeout_s(diag, v)

    def t_travel(params: dict) -> float:
        v = _speed(Params(M.CNC_TRAVEL, params), M.DEFAULT_TRAVEL_SPEED) * max_speed_m_s
        pts = np.asarray(params["path"], dtype=float)
        length = diag + float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        return M.motion_timeout_s(length, v)

    return [
        Method(M.CNC_HOMING, lambda params: guard.call(motion(lambda cnc: cnc.home())),
               timeout_s=homing_timeout_s),
        Method(M.CNC_MOVETO, h_moveto, validate=v_moveto, timeout_s=t_moveto),
        Method(M.CNC_TRAVEL, h_travel, validate=v_travel, timeout_s=t_travel),
        Method(M.CNC_GET_POSITION, h_position, timeout_s=call_timeout_s),
        Method(M.CNC_GET_RANGE, h_range, timeout_s=call_timeout_s, exclusive=False),
        Method(M.CNC_SYNCHRONIZE, lambda params: None, validate=v_sync,
               timeout_s=lambda params: float(params.get("timeout", 60.0))),
        Method(M.CNC_IS_IDLE, lambda params: {"value": busy["n"] == 0}, timeout_s=call_timeout_s,
               exclusive=False),
        Method(M.CNC_IS_HOMED, lambda params: {"value": guard.call(lambda cnc: bool(cnc.is_homed))},
               timeout_s=call_timeout_s),
        Method(M.CNC_GET_INFO, h_info, timeout_s=call_timeout_s),
        Method(M.CNC_ESTOP, h_estop, timeout_s=call_timeout_s, exclusive=False),
    ]


# ----------------------------------------------------------------------------- gimbal node
def gimbal_methods(gimbal: DeviceGuard, camera: DeviceGuard | None = None,
                   fluorometer: DeviceGuard | None = None, *, call_timeout_s: float = 10.0,
                   move_timeout_s: float = 30.0, grab_timeout_s: float = 20.0) -> list[Method]:
    """The Pi Zero node's method table: gimbal (degrees), camera (binary JPEG), fluorometer.

    Parameters
    ----------
    gimbal : DeviceGuard
        The node's :class:`~leafprobe.devices.gimbal.base.Gimbal` (radians inside).
    camera, fluorometer : DeviceGuard, optional
        Their methods are only served when given.
    call_timeout_s, move_timeout_s, grab_timeout_s : float
        Timeouts, seconds (a protocol run gets its duration x 1.5 + 30 s).

    Returns
    -------
    list of Method
    """

    def v_moveto(params: dict) -> None:
        p = Params(M.GIMBAL_MOVETO, params)
        if not (p.has("pan") or p.has("tilt")):
            raise InvalidParams(f"{M.GIMBAL_MOVETO}: give pan and/or tilt (degrees)")
        if p.has("pan"):
            p.number("pan", lo=-PAN_LIMIT_DEG, hi=PAN_LIMIT_DEG)
        if p.has("tilt"):
            p.number("tilt", lo=-TILT_LIMIT_DEG, hi=TILT_LIMIT_DEG)

    def h_moveto(params: dict) -> None:
        def go(g: Any) -> None:
            pan, tilt = g.get_position()
            if params.get("pan") is not None:
                pan = math.radians(float(params["pan"]))
            if params.get("tilt") is not None:
                tilt = math.radians(float(params["tilt"]))
            g.move_to(pan, tilt)

        gimbal.call(go)

    def h_position(params: dict) -> dict:
        pan, tilt = gimbal.call(lambda g: g.get_position())
        return {"pan": math.degrees(pan), "tilt": math.degrees(tilt)}

    methods = [
        Method(M.GIMBAL_HOMING, lambda params: gimbal.call(lambda g: g.home()), timeout_s=max(60.0, move_timeout_s)),
        Method(M.GIMBAL_MOVETO, h_moveto, validate=v_moveto, timeout_s=move_timeout_s),
        Method(M.GIMBAL_GET_POSITION, h_position, timeout_s=call_timeout_s),
    ]
    if camera is not None:
        def v_grab(params: dict) -> None:
            Params(M.CAMERA_GRAB_JPEG, params).integer("quality", default=92, lo=1, hi=100)

        def h_grab(params: dict) -> bytes:
            q = Params(M.CAMERA_GRAB_JPEG, params).integer("quality", default=92, lo=1, hi=100)
            return camera.call(lambda c: c.grab_jpeg(q))

        def h_info(params: dict) -> dict:
            intr = camera.call(lambda c: c.intrinsics)
            return {"intrinsics": intr.to_colmap(), "width": intr.width, "height": intr.height,
                    "name": camera.call(lambda c: str(c.name))}

        def h_frame_metadata(params: dict) -> dict:
            """The last still's metadata and the locked settings (a Pi camera; null otherwise)."""
            def read(c: Any) -> dict:
                c = getattr(c, "backend", c)  # the driver below the frontend keeps them
                last, locked = getattr(c, "last_metadata", None), getattr(c, "locked", None)
                return {"last": last.to_dict() if last is not None else None,
                        "locked": locked.to_dict() if locked is not None else None}
            return camera.call(read)

        methods += [
            Method(M.CAMERA_GRAB_JPEG, h_grab, binary=True, validate=v_grab, timeout_s=grab_timeout_s),
            Method(M.CAMERA_GET_INFO, h_info, timeout_s=call_timeout_s),
            Method(M.CAMERA_GET_FRAME_METADATA, h_frame_metadata, timeout_s=call_timeout_s),
        ]
    if fluorometer is not None:
        from leafprobe.fluorescence import FluorescenceProtocol  # noqa: F401 - import now, not on the event loop

        def h_status(params: dict) -> dict:
            try:
                fluorometer.get()
            except RcomError:
                return {"connected": False, "status": fluorometer.lost}
            return {"connected": True, "status": "ready"}

        def h_identify(params: dict) -> dict:
            return {"id": fluorometer.call(lambda f: str(f.identify()))}

        def parse_protocol(params: dict) -> Any:
            raw = params.get("protocol")
            try:
                return FluorescenceProtocol.from_dict(raw, source=f"{M.FLUO_RUN_PROTOCOL}: protocol")
            except ProtocolError as err:
                raise InvalidParams(str(err), data={"type": "ProtocolError"}) from None

        def h_run(params: dict) -> dict:
            protocol = parse_protocol(params)
            trace = fluorometer.call(lambda f: f.run(protocol))
            return json.loads(trace.to_json())

        def t_run(params: dict) -> float:
            return 1.5 * float(parse_protocol(params).duration_s) + 30.0

        def h_self_test(params: dict) -> dict:
            def run(f: Any) -> dict:
                f = getattr(f, "backend", f)  # the sensor's own diagnostics are the driver's
                if not hasattr(f, "self_test"):
                    return {"supported": False}
                return {"supported": True, "result": f.self_test().to_dict()}
            return fluorometer.call(run)

        def h_dark_baseline(params: dict) -> dict:
            def run(f: Any) -> dict:
                f = getattr(f, "backend", f)
                if not hasattr(f, "read_dark_baseline"):
                    return {"supported": False}
                return {"supported": True, "offsets": f.read_dark_baseline()}
            return fluorometer.call(run)

        methods += [
            Method(M.FLUO_SELF_TEST, h_self_test, timeout_s=max(call_timeout_s, 30.0)),
            Method(M.FLUO_DARK_BASELINE, h_dark_baseline, timeout_s=max(call_timeout_s, 30.0)),
            Method(M.FLUO_GET_STATUS, h_status, timeout_s=call_timeout_s, exclusive=False),
            Method(M.FLUO_IDENTIFY, h_identify, timeout_s=call_timeout_s),
            Method(M.FLUO_RUN_PROTOCOL, h_run, validate=parse_protocol, timeout_s=t_run),
        ]
    return methods


# ------------------------------------------------------------------------------- node loop
def advertised_address(bound: str, registry: str) -> str:
    """The address to register: the bound one, or, for a wildcard bind, this host's IP on the
    route to the registry (a UDP "connect" sends no packet)."""
    host, port = parse_address(bound)
    if host not in ("0.0.0.0", "::", ""):
        return bound
    reg_host, reg_port = parse_address(registry)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect((reg_host, reg_port))
            host = s.getsockname()[0]
    except OSError:
        host = "127.0.0.1"
    return f"{host}:{port}"


def serve_node(methods: Sequence[Method], *, topic: str, host: str = "127.0.0.1", port: int = 0,
               registry: str = "127.0.0.1:10101", stop: threading.Event,
               on_ready: Callable[[str], None] | None = None, registry_wait_s: float = 20.0,
               policy: AccessPolicy | None = None, token: str | None = None,
               heartbeat_s: float = HEARTBEAT_S) -> None:
    """Serve ``methods`` under ``topic`` until ``stop`` is set.

    The node registers with the registry (waiting up to ``registry_wait_s`` for it to come up, or
    for a dead predecessor's entry to expire), sends a heartbeat every ``heartbeat_s`` seconds on
    that connection (so the registry drops the node within seconds if it dies), registers again
    after a lost registry connection, and unregisters on exit.

    Parameters
    ----------
    methods : sequence of Method
        The method table.
    topic : str
        Registry topic.
    host, port : str, int
        Where to bind (port 0: a free port).
    registry : str
        Registry ``HOST:PORT``.
    stop : threading.Event
        Set it (e.g. from a signal handler) to stop the node.
    on_ready : callable, optional
        Called with the registered ``HOST:PORT`` once the node is reachable and registered.
    registry_wait_s : float
        How long to wait for the registry at start, seconds.
    policy : AccessPolicy, optional
        Who may connect to the node (see :func:`leafprobe.rcom._auth.server_auth`).
    token : str, optional
        The rig's token, sent to the registry.
    heartbeat_s : float
        Period of the registration's heartbeat, seconds.

    Raises
    ------
    RcomConnectionError
        The registry could not be reached, or refused the topic, within ``registry_wait_s``.
    """
    server = RcomServer(methods, host=host, port=port, name=topic, policy=policy)
    bound = server.start()
    address = advertised_address(bound, registry)
    session = RegistrySession(registry, topic, address, token=token, heartbeat_s=heartbeat_s)
    try:
        session.start(wait_s=registry_wait_s, stop=stop)
        logger.info("%s: serving on ws://%s, registered at %s", topic, address, registry)
        if on_ready is not None:
            on_ready(address)
        stop.wait()
    finally:
        session.close()
        server.stop()


@contextlib.contextmanager
def local_node(methods: Sequence[Method], *, topic: str, registry: str, host: str = "127.0.0.1",
               port: int = 0, policy: AccessPolicy | None = None, token: str | None = None) -> Iterator[str]:
    """Serve ``methods`` in this process (background threads) under ``topic``; yields the address.

    The in-process twin of ``leafprobe node ...``: registers (with a heartbeat) on entry,
    unregisters and stops on exit.

    Parameters
    ----------
    methods : sequence of Method
        The method table.
    topic : str
        Topic registered.
    registry : str
        ``HOST:PORT`` of the registry.
    host : str
        Address the node binds.
    port : int
        Port (0: any free one).
    policy : AccessPolicy, optional
        Who may connect (default: loopback, no token).
    token : str, optional
        The token sent to the registry.

    Yields
    ------
    str
        The node's ``HOST:PORT``.
    """
    server = RcomServer(methods, host=host, port=port, name=topic, policy=policy)
    address = advertised_address(server.start(), registry)
    session = RegistrySession(registry, topic, address, token=token)
    try:
        session.start(wait_s=5.0)
        yield address
    finally:
        session.close()
        server.stop()
