"""The rig self-test behind ``leafprobe rig check``: connect every device and try what a scan and a
probe will need, step by step, each with a pass/fail verdict and the fix for a failure.

=========  ===========  ===================================================================
device     step         what is checked
=========  ===========  ===================================================================
rcom       registry     the registry answers; every topic the rig uses is registered
rcom       <topic>      the node answers; latency of 20 cheap calls (p50, p99)
cnc        connect      the port opens and the firmware answers (grbl: reset, settings)
cnc        homing       the homing cycle completes and the machine says it is homed
cnc        travel       the configured workspace fits the machine travel (grbl ``$130-$132``);
                        a target just outside it is refused; the far corner of the top plane
                        and the bottom of the near corner are reached and reported back
gimbal     connect      the port opens
gimbal     homing       the homing cycle completes
gimbal     flip         tilt +180 degrees and back: the reported angles, and, when the camera
                        and the gimbal are the same kind of device (both real, both simulated,
                        or one node), a photo before, flipped and after that must change and
                        come back (a gimbal that reports moving but does not turn fails here)
camera     connect      the camera opens (picamera2: exposure, gain, white balance, focus lock)
camera     photo        at the first scan view: the frame size, the exposure (mean level,
                        clipped pixels), the share of plant pixels in the ExG mask
ambit      connect      the port opens; ``hello`` answers (name and firmware version)
ambit      self-test    the sensor's own ``check`` of its chips (a serial Ambit, also behind a node)
ambit      dark         the firmware's dark offsets (``baseline``, a serial Ambit) and a 1 s
                        dark run: finite, unclipped counts
ambit      flash        a 0.2 s flash between two dark phases: the run completes unclipped
=========  ===========  ===================================================================

A step that cannot run (its device did not connect, or the backend has no such feature) is
reported as skipped with the reason; :attr:`RigCheckReport.ok` is true when nothing failed. The
CNC moves only inside the configured workspace, at the rig's default speed.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from leafprobe.errors import FirmwareError, LeafprobeError, WorkspaceLimitError
from leafprobe.acquisition._scan import scan_views
from leafprobe.devices.factory import open_rig
from leafprobe.geometry import aim_angles
from leafprobe.rcom import RcomClient, RcomError, RegistryClient

if TYPE_CHECKING:
    from leafprobe.config import Config
    from leafprobe.devices.factory import Rig

logger = logging.getLogger(__name__)

__all__ = ["CheckResult", "RigCheckReport", "check_rig", "run_rig_check"]

PASS, FAIL, SKIP = "pass", "fail", "skip"
#: Largest position error accepted after a check move, metres.
_POSITION_TOL_M = 0.5e-3
#: Largest angle error accepted after a gimbal move, radians.
_ANGLE_TOL_RAD = math.radians(0.5)
#: Latency of an RCOM node above which the check fails, seconds (p99 of 20 calls).
_LATENCY_LIMIT_S = 0.25


@dataclass
class CheckResult:
    """One step of the check.

    Attributes
    ----------
    device, step : str
        Which device and which step (see the module docstring).
    status : {"pass", "fail", "skip"}
    detail : str
        What was seen (values, versions) or why the step was skipped.
    fix : str
        What to do about a failure (empty otherwise).
    seconds : float
        Wall time of the step.
    values : dict
        The numbers behind the verdict (JSON-able).
    """

    device: str
    step: str
    status: str
    detail: str
    fix: str = ""
    seconds: float = 0.0
    values: dict = field(default_factory=dict)


@dataclass
class RigCheckReport:
    """Every step of a rig check, in order.

    Parameters
    ----------
    results : list of CheckResult
        The steps, in the order they ran.
    """

    results: list[CheckResult]

    @property
    def ok(self) -> bool:
        """True when no step failed."""
        return not self.failures

    @property
    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if r.status == FAIL]

    def get(self, device: str, step: str) -> CheckResult:
        """The result of one step (KeyError if it was not run)."""
        for r in self.results:
            if (r.device, r.step) == (device, step):
                return r
        raise KeyError(f"no step {device}/{step} in this report")

    def to_dict(self) -> dict:
        return {"ok": self.ok, "results": [asdict(r) for r in self.results]}


class _Failed(Exception):
    """A step failed: the detail and the fix."""

    def __init__(self, detail: str, fix: str, values: dict | None = None) -> None:
        super().__init__(detail)
        self.detail, self.fix, self.values = detail, fix, values or {}


class _Skipped(Exception):
    """A step could not run (the reason)."""


class _Checker:
    def __init__(self, progress: Callable[[int, int], None] | None, total: int) -> None:
        self.results: list[CheckResult] = []
        self.progress = progress
        self.total = total

    def step(self, device: str, step: str, fn: Callable[[], tuple[str, dict] | str], *, fix: str,
             requires: bool = True, reason: str = "") -> bool:
        """Run one step; True when it passed."""
        t0 = time.monotonic()
        if not requires:
            self._add(CheckResult(device, step, SKIP, reason, seconds=0.0))
            return False
        try:
            out = fn()
        except _Skipped as why:
            self._add(CheckResult(device, step, SKIP, str(why), seconds=time.monotonic() - t0))
            return False
        except _Failed as f:
            self._add(CheckResult(device, step, FAIL, f.detail, f.fix or fix, time.monotonic() - t0, f.values))
            return False
        except (LeafprobeError, OSError, TimeoutError, ValueError) as err:
            self._add(CheckResult(device, step, FAIL, f"{type(err).__name__}: {err}", fix, time.monotonic() - t0))
            return False
        detail, values = (out, {}) if isinstance(out, str) else out
        self._add(CheckResult(device, step, PASS, detail, seconds=time.monotonic() - t0, values=values))
        return True

    def _add(self, result: CheckResult) -> None:
        logger.info("rig check %s/%s: %s (%s)", result.device, result.step, result.status, result.detail)
        self.results.append(result)
        if self.progress is not None:
            self.progress(len(self.results), self.total)


def _backend_desc(cfg: Any) -> str:
    port = getattr(cfg, "port", None) or getattr(cfg, "topic", None)
    return f"{cfg.backend} {port}" if port else cfg.backend


def _port_fix(device: str, cfg: Any) -> str:
    if cfg.backend == "serial":
        return (f"check the cable and power of the {device}, that {cfg.port} is its port (ls /dev/serial/by-id) and "
                f"that no other program holds it; set [rig.{device}] port")
    if cfg.backend == "rcom":
        return f"start the node serving topic '{cfg.topic}' and check [rig.{device}] registry/topic"
    if cfg.backend == "picamera2":
        return "check the camera ribbon cable, that no other process uses the camera (libcamera-hello), [rig.camera]"
    return f"check [rig.{device}]"


def _driver(device: Any) -> Any:
    """The driver below a frontend: the diagnostics a rig check reads (firmware banner, grbl's
    settings, the camera's locked controls, the Ambit's self-test) are the driver's own."""
    return getattr(device, "backend", device)


def _grbl_travel_mm(settings: Any) -> list[float] | None:
    """grbl's $130-$132 (mm), from its settings (a ``GrblSettings`` or a plain mapping)."""
    raw = getattr(settings, "raw", settings) if settings else None
    if not raw or not all(k in raw for k in (130, 131, 132)):
        return None
    return [float(raw[k]) for k in (130, 131, 132)]


def _connect(device: str, frontend: Any, cfg: Any) -> Callable[[], tuple[str, dict]]:
    def run() -> tuple[str, dict]:
        obj = _driver(frontend)
        try:
            frontend.connect()
        except FirmwareError as err:
            raise _Failed(f"the firmware answers wrongly: {err}",
                          f"is {getattr(cfg, 'port', '?')} really the {device}? Flash or reset its firmware") from None
        values: dict[str, Any] = {"backend": _backend_desc(cfg), "class": type(obj).__name__}
        detail = f"{type(obj).__name__} on {_backend_desc(cfg)}"
        if device == "ambit":
            ident = getattr(obj, "identity", "") or frontend.identify()
            values["identity"] = ident
            fw = getattr(obj, "firmware", None)
            if getattr(obj, "hello", None) is not None:
                values["firmware"] = fw
                values["read_back"] = obj.read_back
                detail += f": {ident!r}, firmware {fw or 'unknown (no FW: token: before 0.1.0)'}, read-back {obj.read_back}"
            else:
                detail += f": {ident!r}"
        travel = _grbl_travel_mm(getattr(obj, "settings", None)) if device == "cnc" else None
        if travel is not None:
            values["travel_mm"] = travel
            detail += f": grbl answered, travel {travel} mm"
        if device == "camera":
            intr = obj.intrinsics
            values["size"] = [intr.width, intr.height]
            locked = getattr(obj, "locked", None)
            if locked is not None:
                values["locked"] = locked.to_dict()
                detail += f", locked {locked.exposure_s * 1e3:.2f} ms at gain {locked.analogue_gain:.2f}"
        return detail, values

    return run


def _coherent(cfg: "Config") -> bool:
    """Whether the camera sees what the gimbal does (photos can verify the gimbal's motion)."""
    g, c = cfg.rig.gimbal.backend, cfg.rig.camera.backend
    if g == "sim" or c == "sim":
        return g == c
    if g == "rcom" or c == "rcom":
        return g == c and cfg.rig.gimbal.topic == cfg.rig.camera.topic
    return True


def check_rig(rig: "Rig", config: "Config", *, progress: Callable[[int, int], None] | None = None,
              latency_calls: int = 20) -> RigCheckReport:
    """Check a built (not yet connected) rig; every device it connects is closed again.

    Parameters
    ----------
    rig : Rig
        From :func:`leafprobe.devices.factory.open_rig` (with the fluorometer).
    config : Config
        The rig configuration (backends, workspace) and the scan path (the view of the test photo).
    progress : callable, optional
        ``progress(done, total)`` after every step.
    latency_calls : int
        Calls per RCOM node for the latency figure.

    Returns
    -------
    RigCheckReport
    """
    rc = config.rig
    topics = {(getattr(rc, d).registry, getattr(rc, d).topic) for d in ("cnc", "gimbal", "camera", "ambit")
              if getattr(rc, d).backend == "rcom"}
    ck = _Checker(progress, total=13 + len(topics))
    try:
        _check_rcom(ck, config, latency_calls)
        _check_cnc(ck, rig, config)
        _check_gimbal_and_camera(ck, rig, config)
        _check_ambit(ck, rig, rc)
    finally:
        for d in reversed(rig.devices):
            try:
                d.close()
            except Exception as err:  # noqa: BLE001 - closing must not hide the report
                logger.warning("closing %s failed: %s", getattr(d, "name", d), err)
    return RigCheckReport(ck.results)


def run_rig_check(config: "Config", *, progress: Callable[[int, int], None] | None = None) -> RigCheckReport:
    """Build the configured rig and check it (see :func:`check_rig`).

    Parameters
    ----------
    config : Config
        The configuration whose rig is built (``[rig]``) and checked.
    progress : callable, optional
        ``progress(done, total)`` per step.

    Raises
    ------
    ConfigError
        A backend is unknown or its driver is not installed.
    """
    return check_rig(open_rig(config, fluorometer=True), config, progress=progress)


# ----------------------------------------------------------------------------------- rcom
def _check_rcom(ck: _Checker, config: "Config", calls: int) -> None:
    rc = config.rig
    nodes: dict[tuple[str, str], str] = {}
    for device in ("cnc", "gimbal", "camera", "ambit"):
        b = getattr(rc, device)
        if b.backend == "rcom":
            nodes.setdefault((b.registry, b.topic), device)
    if not nodes:
        ck.step("rcom", "registry", lambda: "", fix="", requires=False, reason="no device is behind RCOM")
        return
    cheap = {"cnc": "cnc-get-range", "gimbal": "gimbal-get-position", "camera": "camera:get-camera-info",
             "ambit": "fluo:get-status"}
    registries = sorted({r for r, _ in nodes})
    addresses: dict[tuple[str, str], str | None] = {}

    def registry() -> tuple[str, dict]:
        missing = []
        for reg in registries:
            client = RegistryClient(reg, timeout_s=2.0)
            for (r, topic) in nodes:
                if r != reg:
                    continue
                try:
                    addresses[(r, topic)] = client.get(topic)
                except RcomError as err:
                    raise _Failed(f"the registry {reg} does not answer ({err})",
                                  f"start `leafprobe node registry` on the host of {reg}, or fix [rig.*] registry") from None
                if addresses[(r, topic)] is None:
                    missing.append(f"{topic} (registry {reg})")
        if missing:
            raise _Failed(f"not registered: {', '.join(missing)}",
                          "start the missing nodes (`leafprobe node cnc|gimbal ...`) with --registry pointing here")
        return (f"{len(nodes)} topic(s) registered: " + ", ".join(f"{t} at {addresses[(r, t)]}" for r, t in nodes),
                {"topics": {t: addresses[(r, t)] for r, t in nodes}})

    ok = ck.step("rcom", "registry", registry, fix="")
    for (reg, topic), device in nodes.items():
        def latency(reg: str = reg, topic: str = topic, device: str = device) -> tuple[str, dict]:
            times = []
            with RcomClient(topic=topic, registry=reg, timeout_s=5.0, client_id="rig-check") as client:
                for _ in range(calls):
                    t0 = time.perf_counter()
                    client.call(cheap[device])
                    times.append(time.perf_counter() - t0)
            p50, p99 = float(np.percentile(times, 50)), float(np.percentile(times, 99))
            values = {"p50_ms": round(p50 * 1e3, 3), "p99_ms": round(p99 * 1e3, 3), "calls": calls}
            if p99 > _LATENCY_LIMIT_S:
                raise _Failed(f"{cheap[device]} p99 {p99 * 1e3:.0f} ms over {calls} calls (limit "
                              f"{_LATENCY_LIMIT_S * 1e3:.0f} ms)", "check the Wi-Fi link to the node and the node host's load",
                              values)
            return f"{cheap[device]}: p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms ({calls} calls)", values

        ck.step("rcom", topic, latency, requires=ok and addresses.get((reg, topic)) is not None,
                reason="the topic is not registered",
                fix=f"check that the node of topic '{topic}' runs and its host is reachable")


# ------------------------------------------------------------------------------------ cnc
def _check_cnc(ck: _Checker, rig: "Rig", config: "Config") -> None:
    cnc, cfg = rig.cnc, config.rig.cnc
    connected = ck.step("cnc", "connect", _connect("cnc", cnc, cfg), fix=_port_fix("cnc", cfg))

    def homing() -> str:
        cnc.home()
        if not cnc.is_homed:
            raise _Failed("the homing cycle returned but the machine is not homed", "")
        return f"homed at {np.round(np.asarray(cnc.get_position()) * 1e3, 1).tolist()} mm"

    homed = ck.step("cnc", "homing", homing, requires=connected, reason="not connected",
                    fix="check the limit switches and their wiring ($21-$27 on grbl), clear any alarm and retry")

    def travel() -> tuple[str, dict]:
        ws = config.rig.workspace
        lo = np.array([ws.x_m[0], ws.y_m[0], ws.z_m[0]])
        hi = np.array([ws.x_m[1], ws.y_m[1], ws.z_m[1]])
        values: dict[str, Any] = {"workspace_m": [lo.tolist(), hi.tolist()]}
        travel_mm = _grbl_travel_mm(getattr(_driver(cnc), "settings", None))
        if travel_mm is not None:
            travel_m = np.array(travel_mm) / 1000.0
            values["machine_travel_m"] = travel_m.tolist()
            if np.any(hi - lo > travel_m + 1e-9):
                axis = "xyz"[int(np.argmax(hi - lo - travel_m))]
                raise _Failed(f"the workspace spans {np.round((hi - lo) * 1e3, 1).tolist()} mm but the machine travels "
                              f"{np.round(travel_m * 1e3, 1).tolist()} mm", f"shrink [rig.workspace] {axis}_m to the "
                              f"machine travel (or fix grbl's $13{'xyz'.index(axis)})", values)
        outside = hi + np.array([0.0, 0.0, 0.01])
        try:
            cnc.move_to(outside)
        except WorkspaceLimitError:
            pass
        else:
            raise _Failed(f"a move to {np.round(outside * 1e3, 1).tolist()} mm, outside the workspace, was not refused",
                          "the driver must enforce [rig.workspace]; do not scan with this rig", values)
        start = np.asarray(cnc.get_position(), dtype=float).copy()
        top = hi[2]
        corners = [np.array([hi[0], hi[1], top]), np.array([lo[0], lo[1], top]), np.array([lo[0], lo[1], lo[2]]),
                   np.array([lo[0], lo[1], top]), np.clip(start, lo, hi)]
        worst = 0.0
        for target in corners:
            cnc.move_to(target)
            got = np.asarray(cnc.get_position(), dtype=float)
            err = float(np.max(np.abs(got - target)))
            worst = max(worst, err)
            if err > _POSITION_TOL_M:
                raise _Failed(f"moved to {np.round(target * 1e3, 1).tolist()} mm but the machine reports "
                              f"{np.round(got * 1e3, 1).tolist()} mm", "check for lost steps (belts, current, speed "
                              "$110-$112) and that [rig.workspace] is inside the machine travel", values)
        values["worst_error_mm"] = round(worst * 1e3, 4)
        return (f"workspace {np.round(lo * 1e3).tolist()}..{np.round(hi * 1e3).tolist()} mm reached "
                f"(worst error {worst * 1e3:.3f} mm); outside refused", values)

    ck.step("cnc", "travel", travel, requires=homed, reason="not homed",
            fix="check [rig.workspace] against the machine travel")


# ---------------------------------------------------------------------------- gimbal, camera
def _check_gimbal_and_camera(ck: _Checker, rig: "Rig", config: "Config") -> None:

    gimbal, camera = rig.gimbal, rig.camera
    g_ok = ck.step("gimbal", "connect", _connect("gimbal", gimbal, config.rig.gimbal),
                   fix=_port_fix("gimbal", config.rig.gimbal))
    c_ok = ck.step("camera", "connect", _connect("camera", camera, config.rig.camera),
                   fix=_port_fix("camera", config.rig.camera))

    def homing() -> str:
        gimbal.home()
        pan, tilt = gimbal.get_position()
        return f"homed at pan {math.degrees(pan):.2f}°, tilt {math.degrees(tilt):.2f}°"

    g_homed = ck.step("gimbal", "homing", homing, requires=g_ok, reason="not connected",
                      fix="check the gimbal's end stop and its motor power, then retry")

    # face the plant from the first scan view when the CNC is usable
    kin = rig.kinematics
    cnc_ready = getattr(rig.cnc, "connected", False) and getattr(rig.cnc, "is_homed", False)
    if g_homed and cnc_ready:
        try:
            view = scan_views(config.scan, kin.gimbal_centre(rig.cnc.get_position()))[0]
            rig.cnc.move_to(kin.cnc_position(view.gimbal_centre_m))
            pan_w, tilt_w = aim_angles(kin.gimbal_centre(rig.cnc.get_position()), np.asarray(config.scan.aim_m, float))
            gimbal.move_to(*kin.device_angles(pan_w, tilt_w))
        except LeafprobeError as err:
            logger.warning("rig check: could not reach the first scan view (%s)", err)

    photos = c_ok and _coherent(config)

    def flip() -> tuple[str, dict]:
        pan0, tilt0 = gimbal.get_position()
        before = camera.grab().astype(np.float32) if photos else None
        gimbal.move_to(pan0, tilt0 + math.pi)
        pan1, tilt1 = gimbal.get_position()
        flipped = camera.grab().astype(np.float32) if photos else None
        gimbal.move_to(pan0, tilt0)
        pan2, tilt2 = gimbal.get_position()
        after = camera.grab().astype(np.float32) if photos else None
        values: dict[str, Any] = {"flipped_deg": [math.degrees(pan1), math.degrees(tilt1)],
                                  "returned_deg": [math.degrees(pan2), math.degrees(tilt2)]}
        if abs(tilt1 - (tilt0 + math.pi)) > _ANGLE_TOL_RAD or abs(pan1 - pan0) > _ANGLE_TOL_RAD:
            raise _Failed(f"asked tilt {math.degrees(tilt0 + math.pi):.1f}°, the gimbal reports "
                          f"{math.degrees(tilt1):.1f}°", "check the tilt motor and the gimbal's steps per degree "
                          "([rig.gimbal_motors])", values)
        if abs(tilt2 - tilt0) > _ANGLE_TOL_RAD or abs(pan2 - pan0) > _ANGLE_TOL_RAD:
            raise _Failed("the gimbal did not come back to where it started", "check the tilt motor for lost steps",
                          values)
        detail = f"tilt {math.degrees(tilt0):.1f}° -> {math.degrees(tilt1):.1f}° -> {math.degrees(tilt2):.1f}°"
        if before is None:
            return detail + " (reported angles only: the camera does not see this gimbal's motion)", values
        changed = float(np.mean(np.abs(flipped - before)))
        returned = float(np.mean(np.abs(after - before)))
        values.update({"flip_change": round(changed, 2), "return_change": round(returned, 2)})
        if changed < 4.0:
            raise _Failed(f"the picture did not change when the head flipped (mean change {changed:.1f} levels): the "
                          "gimbal reports moving but the head did not turn",
                          "check the gimbal's motor cables, driver power and that the motors are not stalled", values)
        if returned > max(4.0, 0.5 * changed):
            raise _Failed(f"the picture after the return differs from the one before (mean change {returned:.1f} "
                          "levels)", "check the tilt axis for slipping or lost steps", values)
        return detail + f"; photos changed by {changed:.1f} and came back within {returned:.1f} levels", values

    ck.step("gimbal", "flip", flip, requires=g_homed, reason="not homed", fix="check the gimbal")

    def photo() -> tuple[str, dict]:
        from leafprobe.perception import plant_mask

        img = camera.grab()
        intr = camera.intrinsics
        if img.shape != (intr.height, intr.width, 3):
            raise _Failed(f"the frame is {img.shape}, not ({intr.height}, {intr.width}, 3)",
                          "set [rig.intrinsics] width/height to the camera's still size")
        mean = float(img.mean())
        clipped = float(np.mean(np.any(img >= 254, axis=2)))
        plant = float(plant_mask(img).mean())
        values = {"mean_level": round(mean, 1), "clipped_share": round(clipped, 4), "plant_share": round(plant, 4)}
        md = getattr(_driver(camera), "last_metadata", None)
        if md is not None:
            values["metadata"] = md.to_dict()
        if mean < 10:
            raise _Failed(f"the photo is dark (mean level {mean:.0f} of 255)",
                          "light the plant, or raise [rig.camera] exposure_us / analogue_gain", values)
        if clipped > 0.05:
            raise _Failed(f"{clipped:.0%} of the pixels are clipped", "lower [rig.camera] exposure_us / analogue_gain",
                          values)
        if plant < 0.002:
            raise _Failed(f"no plant in the picture ({plant:.2%} plant pixels)",
                          "check that the plant stands at [scan] center_m / aim_m and is in the first view", values)
        if plant > 0.6:
            raise _Failed(f"{plant:.0%} of the picture is 'plant': a green background or a wrong white balance",
                          "use a dark or grey background; lock the white balance ([rig.camera] colour_gains)", values)
        return f"{img.shape[1]}x{img.shape[0]}, mean level {mean:.0f}, {clipped:.2%} clipped, {plant:.1%} plant pixels", values

    ck.step("camera", "photo", photo, requires=c_ok, reason="not connected", fix="check the camera")


# ---------------------------------------------------------------------------------- ambit
def _check_ambit(ck: _Checker, rig: "Rig", rc: Any) -> None:
    from leafprobe.fluorescence import FluorescenceProtocol, Phase

    ambit, cfg = rig.ambit, rc.ambit
    if ambit is None:
        ck.step("ambit", "connect", lambda: "", fix="", requires=False, reason="no fluorometer in this rig")
        return
    ok = ck.step("ambit", "connect", _connect("ambit", ambit, cfg), fix=_port_fix("ambit", cfg) +
                 "; a wrong banner: is this port the Ambit (hello must answer 'NEW <name> Ready')?")

    sensor = _driver(ambit)

    def self_test() -> tuple[str, dict]:
        if not hasattr(sensor, "self_test"):
            raise _Skipped(f"the {cfg.backend} fluorometer has no chip self-test (the serial Ambit has)")
        result = sensor.self_test()
        if result is None:  # behind a node whose sensor has no self-test (a simulated one)
            raise _Skipped("the node's fluorometer has no chip self-test (the serial Ambit has)")
        values = {"chips": {k: {"ok": v.ok, "detail": v.detail} for k, v in result.chips.items()},
                  "mlx_ms": result.mlx_ms, "leaf_temp_c": result.leaf_temp_c, "esp32_temp_c": result.esp32_temp_c}
        if not result.ok:
            raise _Failed("chip(s) failed: " + "; ".join(result.failures),
                          "reseat the sensor board's connectors; a chip that keeps failing needs the board repaired",
                          values)
        return "ADPD6100, AS7341, MLX90632: " + "; ".join(v.detail for v in result.chips.values()), values

    ck.step("ambit", "self-test", self_test, requires=ok, reason="not connected", fix="")

    def dark() -> tuple[str, dict]:
        values: dict[str, Any] = {}
        detail = ""
        offsets = sensor.read_dark_baseline() if hasattr(sensor, "read_dark_baseline") else None
        if offsets is not None:
            values["baseline"] = offsets
            detail = "offsets " + ",".join(str(v) for v in offsets.values()) + "; "
        trace = ambit.run(FluorescenceProtocol("rig-check-dark", (Phase("dark", "dark", 1.0, 0.0, 10.0),)))
        f = np.asarray(trace.fluorescence, dtype=float)
        values.update({"points": int(f.size), "mean": round(float(f.mean()), 2) if f.size else None,
                       "sd": round(float(f.std()), 2) if f.size else None})
        if f.size == 0 or not np.all(np.isfinite(f)):
            raise _Failed("the dark run returned no or non-finite counts", "", values)
        if float(f.max()) >= 65535:
            raise _Failed("the dark run is clipped at 65535 counts", "shield the sensor from light; check its gains",
                          values)
        return detail + f"1 s dark run: {f.size} points, mean {f.mean():.0f} counts, sd {f.std():.1f}", values

    dark_ok = ck.step("ambit", "dark", dark, requires=ok, reason="not connected",
                      fix="check the sensor's optics and cable; power-cycle it")

    def flash() -> tuple[str, dict]:
        protocol = FluorescenceProtocol("rig-check-flash", (Phase("before", "dark", 0.5, 0.0, 10.0),
                                                            Phase("flash", "flash", 0.2, 2000.0, 50.0),
                                                            Phase("after", "dark", 0.5, 0.0, 10.0)))
        trace = ambit.run(protocol)
        f = np.asarray(trace.fluorescence, dtype=float)
        phase = np.asarray(trace.phase)
        if f.size != sum(protocol.points()) or not np.all(np.isfinite(f)):
            raise _Failed(f"the flash run returned {f.size} points, not {sum(protocol.points())}", "")
        lit, before = f[phase == 1], f[phase == 0]
        values = {"flash_mean": round(float(lit.mean()), 2), "dark_mean": round(float(before.mean()), 2),
                  "clipped": int(np.sum(f >= 65535))}
        if values["clipped"]:
            raise _Failed(f"{values['clipped']} samples clipped at 65535 during the flash", "lower the sensor's gains",
                          values)
        return (f"0.2 s flash at 2000 µmol m⁻² s⁻¹: mean {lit.mean():.0f} counts against {before.mean():.0f} in the "
                "dark (a leaf in front raises it)", values)

    ck.step("ambit", "flash", flash, requires=dark_ok, reason="the dark run failed",
            fix="check the actinic LED's calibration ([rig.ambit_device]) and the sensor's power")
