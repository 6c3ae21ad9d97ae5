"""``cameras.json``: the cameras ``reconstruct`` used, and the twin's true cameras (``ground_truth``).

Cameras are OpenCV/COLMAP world-to-camera: ``rotmat`` R, ``tvec`` t in **mm** (ROMI's
convention; the file boundary is the only place that converts). One field per line.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field

from leafprobe.artifacts._base import Artifact, Record
from leafprobe.artifacts._leaves import Vec3

__all__ = ["CameraModel", "CameraRecord", "CamerasFile", "TrueCamera", "TrueCamerasFile"]


class CameraModel(Record):
    """A COLMAP camera-model dict (``CameraIntrinsics.to_colmap`` / ``from_colmap``)."""

    model: str = Field(description="COLMAP model name (OPENCV, PINHOLE, SIMPLE_RADIAL, RADIAL, ...).")
    width: int = Field(gt=0, description="Image width, px.")
    height: int = Field(gt=0, description="Image height, px.")
    params: list[float] = Field(description="The model's parameters in COLMAP order (px; distortion unitless).")


class CameraRecord(Record):
    """One image's camera in ``cameras/cameras.json``."""

    camera_model: CameraModel = Field(description="Intrinsics of the picture.")
    rotmat: list[Vec3] = Field(min_length=3, max_length=3, description="World-to-camera rotation R (3 x 3).")
    tvec: Vec3 = Field(description="World-to-camera translation t, mm.")
    registered: bool = Field(True, description="COLMAP registered the image (always true for robot poses).")
    excluded: bool = Field(False, description="Left out of the carve (not registered, or residual above the threshold).")
    residual_mm: float | None = Field(None, description="Distance of the COLMAP centre to the robot's, mm (null: unknown).")


class CamerasFile(Artifact):
    """``cameras/cameras.json``, written by ``leafprobe reconstruct``."""

    SCHEMA: ClassVar[str] = "leafprobe.cameras/1"
    FILESET: ClassVar[str] = "cameras"
    FILE_ID: ClassVar[str] = "cameras"
    FILENAME: ClassVar[str] = "cameras.json"
    PRODUCER: ClassVar[str] = "reconstruct"

    schema_: Literal["leafprobe.cameras/1"] = Field("leafprobe.cameras/1", alias="schema", description="File version.")
    source: str = Field(description="Where the poses come from: robot, robot_selfcal, colmap, romi_metadata, ground_truth.")
    images: dict[str, CameraRecord] = Field(description="Per image file id (NNNNN_rgb): its camera.")
    units: dict[str, str] | None = Field(None, description="Units of the records ({'tvec': 'mm', 'rotmat': 'world-to-camera'}).")
    image_size: list[int] | None = Field(None, min_length=2, max_length=2, description="[width, height] of the pictures, px.")
    fit: dict[str, Any] | None = Field(None, description="Silhouette fit of the cameras (perception._fit: score, bad_views, views, ...).")
    self_calibration: dict[str, Any] | None = Field(None, description="Self-calibration summary (degrees, mm), when it ran.")
    comment: str | None = Field(None, description="Free text: where the cameras come from (hand-made files).")


class TrueCamera(Record):
    """The exact pose one picture of the twin was rendered from."""

    rotmat: list[Vec3] = Field(min_length=3, max_length=3, description="World-to-camera rotation R (3 x 3).")
    tvec: Vec3 = Field(description="World-to-camera translation t, mm.")
    tvec_m: Vec3 = Field(description="The same translation, m.")
    centre_m: Vec3 = Field(description="Camera centre, m, world frame.")


class TrueCamerasFile(Artifact):
    """``ground_truth/cameras.json``, written by a simulated ``leafprobe scan``."""

    SCHEMA: ClassVar[str] = "leafprobe.true_cameras/1"
    FILESET: ClassVar[str] = "ground_truth"
    FILE_ID: ClassVar[str] = "cameras"
    FILENAME: ClassVar[str] = "cameras.json"
    PRODUCER: ClassVar[str] = "scan"

    schema_: Literal["leafprobe.true_cameras/1"] = Field("leafprobe.true_cameras/1", alias="schema",
                                                          description="File version.")
    intrinsics: CameraModel = Field(description="The camera the pictures were rendered with.")
    convention: str = Field(description="Words on the convention (world-to-camera, units).")
    cameras: dict[str, TrueCamera] = Field(description="Per image file id (NNNNN_rgb): its true pose.")
