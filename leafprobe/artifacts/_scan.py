"""The scan record: the ``leafprobe`` object of a scan's ``metadata/metadata.json``.

Written by ``leafprobe scan`` (the rig and path the pictures were taken with). A scan imported
from elsewhere may have none. The store's own ``files.json`` is modelled by
:class:`leafprobe.store.ScanIndex`. One field per line.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field

from leafprobe.artifacts._base import Artifact, Record
from leafprobe.artifacts._cameras import CameraModel

__all__ = ["PlantRecord", "ScanRecord", "SCAN_RECORD_KEY"]

#: Key of the record in the scan metadata.
SCAN_RECORD_KEY = "leafprobe"


class PlantRecord(Record):
    """The twin's plant of a simulated scan."""

    kind: str = Field(description="Plant kind (sim.plants.PLANT_KINDS).")
    seed: int = Field(description="Seed the plant was generated from.")
    leaves: int | None = Field(None, ge=0, description="Leaf count.")


class ScanRecord(Artifact):
    """``metadata/metadata.json`` key ``leafprobe``, written by ``leafprobe scan``."""

    SCHEMA: ClassVar[str] = "leafprobe.scan/1"
    FILENAME: ClassVar[str] = "metadata/metadata.json, key 'leafprobe'"
    PRODUCER: ClassVar[str] = "scan"

    schema_: Literal["leafprobe.scan/1"] = Field("leafprobe.scan/1", alias="schema", description="Record version.")
    acquisition: Literal["incomplete"] | None = Field(None, description="'incomplete' while `leafprobe scan` runs (removed when it ends).")
    rig: dict[str, Any] | None = Field(None, description="The rig configuration (RigConfig.model_dump(mode='json')).")
    scan_path: dict[str, Any] | None = Field(None, description="The scan path used (ScanPathConfig dump: rings, radius_m, center_m, plant_base_z_m, ...; m, rad).")
    intrinsics: CameraModel | None = Field(None, description="The camera as the pictures were taken (COLMAP dict).")
    kinematics: dict[str, Any] | None = Field(None, description="Head kinematics, the keys of [rig.kinematics] (m, degrees).")
    views: int | None = Field(None, ge=0, description="Pictures taken.")
    simulated: bool | None = Field(None, description="Taken on the digital twin.")
    plant: PlantRecord | None = Field(None, description="The twin's plant (simulated scans).")
