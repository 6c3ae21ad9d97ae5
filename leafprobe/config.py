"""Typed settings, loaded once from TOML in the command line and passed down as objects.

Resolution order: ``--config FILE``, else ``./leafprobe.toml``, else the defaults below (a fully
simulated rig). Every model forbids unknown keys and is frozen; a bad value raises
:class:`~leafprobe.errors.ConfigError` naming the key, the value and what is allowed. Field names
carry their unit (``radius_m``, ``settle_s``); angles are in degrees in the file (``*_deg``) and
converted by the properties that use them.

Each pipeline stage owns one section model (``ReconstructParams``, ``SegmentParams``, ...); edit a
stage's own section only.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from leafprobe.errors import ConfigError
from leafprobe.geometry import CameraIntrinsics, HeadKinematics, Workspace

__all__ = [
    "Config",
    "RigConfig",
    "ScanPathConfig",
    "RingConfig",
    "load_config",
    "DEFAULT_CONFIG_NAME",
    "CONFIG_VERSION",
]

CONFIG_VERSION = "1"
#: File looked up in the working directory when no ``--config`` is given.
DEFAULT_CONFIG_NAME = "leafprobe.toml"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------------------- devices
class SimBackend(_Model):
    """The in-process digital twin."""

    backend: Literal["sim"] = "sim"


class SerialBackend(_Model):
    """A real device on a serial port, or any pyserial URL (``socket://127.0.0.1:PORT``)."""

    backend: Literal["serial"] = "serial"
    port: str
    baudrate: int = 115200
    timeout_s: float = Field(2.0, gt=0)


class RcomBackend(_Model):
    """The device behind an RCOM node, found through the registry."""

    backend: Literal["rcom"] = "rcom"
    registry: str = "127.0.0.1:10101"
    topic: str
    timeout_s: float = Field(10.0, gt=0)


class Picamera2Backend(_Model):
    """The Raspberry Pi camera through picamera2 (only on a Pi)."""

    backend: Literal["picamera2"] = "picamera2"


DeviceBackend = Annotated[Union[SimBackend, SerialBackend, RcomBackend], Field(discriminator="backend")]
CameraBackend = Annotated[
    Union[SimBackend, Picamera2Backend, RcomBackend], Field(discriminator="backend")
]


class WorkspaceConfig(_Model):
    """CNC workspace, metres (default: X-Carve 750 x 750 mm, z from -315 mm to the top)."""

    x_m: tuple[float, float] = (0.0, 0.75)
    y_m: tuple[float, float] = (0.0, 0.75)
    z_m: tuple[float, float] = (-0.315, 0.0)

    @model_validator(mode="after")
    def _ordered(self) -> "WorkspaceConfig":
        for name in ("x_m", "y_m", "z_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"workspace.{name} must be [min, max] with min < max, got {[lo, hi]}")
        return self

    def to_workspace(self) -> Workspace:
        return Workspace(self.x_m, self.y_m, self.z_m)


class KinematicsConfig(_Model):
    """Pan/tilt head model (see :class:`leafprobe.geometry.HeadKinematics`)."""

    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    optic_offset_m: float = 0.025
    pan_zero_deg: float = 0.0
    pan_sign: Literal[1, -1] = 1
    tilt_zero_deg: float = 0.0
    camera_roll_deg: float = 0.0

    def to_kinematics(self) -> HeadKinematics:
        return HeadKinematics(
            mount_offset_m=tuple(self.mount_offset_m),
            optic_offset_m=self.optic_offset_m,
            pan_zero_rad=math.radians(self.pan_zero_deg),
            pan_sign=self.pan_sign,
            tilt_zero_rad=math.radians(self.tilt_zero_deg),
            camera_roll_rad=math.radians(self.camera_roll_deg),
        )


class IntrinsicsConfig(_Model):
    """Camera intrinsics (pixels; OpenCV distortion). Default: Pi Camera 3 binned to 1640 x 1232."""

    width: int = Field(1640, gt=0)
    height: int = Field(1232, gt=0)
    fx: float = Field(1300.0, gt=0)
    fy: float = Field(1300.0, gt=0)
    cx: float = 819.5
    cy: float = 615.5
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def to_intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(**self.model_dump())


class RigConfig(_Model):
    """The robot: one backend per device, the workspace, the head kinematics, the camera."""

    cnc: DeviceBackend = Field(default_factory=SimBackend)
    gimbal: DeviceBackend = Field(default_factory=SimBackend)
    camera: CameraBackend = Field(default_factory=SimBackend)
    ambit: DeviceBackend = Field(default_factory=SimBackend)
    workspace: WorkspaceConfig = Field(default_factory=WorkspaceConfig)
    kinematics: KinematicsConfig = Field(default_factory=KinematicsConfig)
    intrinsics: IntrinsicsConfig = Field(default_factory=IntrinsicsConfig)
    speed_m_s: float = Field(0.05, gt=0, description="default CNC feed, m/s")

    @property
    def simulated(self) -> bool:
        """True when every device is the digital twin."""
        return all(d.backend == "sim" for d in (self.cnc, self.gimbal, self.camera, self.ambit))


# ------------------------------------------------------------------------------------ scan path
class RingConfig(_Model):
    """One circle of views at a fixed height."""

    z_m: float
    views: int = Field(gt=0)
    radius_m: float | None = Field(None, gt=0, description="default: the scan's radius_m")


class ScanPathConfig(_Model):
    """Where the acquisition takes its views (world frame, metres).

    The default puts the plant axis at the centre of the bed and two rings at 0.30 m from it: one
    at the top of the CNC travel (z = 0, looking down on the plant) and a low ring (z = -0.20 m,
    nearly level with the leaves), 40 views each.
    """

    center_m: tuple[float, float] = (0.375, 0.35)
    aim_m: tuple[float, float, float] = (0.375, 0.35, -0.22)
    radius_m: float = Field(0.30, gt=0)
    rings: tuple[RingConfig, ...] = (RingConfig(z_m=0.0, views=40), RingConfig(z_m=-0.20, views=40))
    settle_s: float = Field(0.5, ge=0)
    plant_base_z_m: float = -0.315

    @property
    def views(self) -> int:
        return sum(r.views for r in self.rings)


# ---------------------------------------------------------------------------- pipeline sections
class ReconstructParams(_Model):
    """Parameters of ``leafprobe reconstruct`` (owned by perception)."""

    voxel_mm: float = Field(1.0, gt=0)


class SegmentParams(_Model):
    """Parameters of ``leafprobe segment`` (owned by perception)."""


class PlanParams(_Model):
    """Parameters of ``leafprobe plan`` (owned by planning)."""


class ProbeParams(_Model):
    """Parameters of ``leafprobe probe`` (owned by acquisition)."""


class AnalyzeParams(_Model):
    """Parameters of ``leafprobe analyze`` (owned by fluorescence)."""


# ------------------------------------------------------------------------------------- top level
class Config(_Model):
    """The whole effective configuration."""

    version: Literal["1"] = CONFIG_VERSION
    rig: RigConfig = Field(default_factory=RigConfig)
    scan: ScanPathConfig = Field(default_factory=ScanPathConfig)
    reconstruct: ReconstructParams = Field(default_factory=ReconstructParams)
    segment: SegmentParams = Field(default_factory=SegmentParams)
    plan: PlanParams = Field(default_factory=PlanParams)
    probe: ProbeParams = Field(default_factory=ProbeParams)
    analyze: AnalyzeParams = Field(default_factory=AnalyzeParams)

    @field_validator("version", mode="before")
    @classmethod
    def _version(cls, v: object) -> object:
        if str(v) != CONFIG_VERSION:
            raise ValueError(f"this leafprobe reads configuration version {CONFIG_VERSION!r}")
        return str(v)


def _describe(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "(top level)"
    value = first.get("input")
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        return f"{source}: unknown key '{key}'; remove it or check its spelling (`leafprobe config show` lists the keys)"
    return f"{source}: invalid value for '{key}': {value!r} ({msg})"


def config_from_dict(data: dict, source: str = "configuration") -> Config:
    """Validate a configuration mapping, raising :class:`ConfigError` naming the bad key."""
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_describe(err, source)) from None


def load_config(path: str | Path | None = None, *, cwd: str | Path | None = None) -> Config:
    """Load the effective configuration.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file. If omitted, ``./leafprobe.toml`` (in ``cwd``) is used when present, else the
        defaults.

    Raises
    ------
    ConfigError
        The file is missing, is not valid TOML, or holds a key or value that is not allowed.
    """
    if path is None:
        candidate = Path(cwd or ".") / DEFAULT_CONFIG_NAME
        if not candidate.is_file():
            return Config()
        path = candidate
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"configuration file '{path}' does not exist; give an existing file to --config")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"configuration file '{path}' is not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"configuration file '{path}' is not UTF-8 text") from None
    return config_from_dict(data, source=str(path))
