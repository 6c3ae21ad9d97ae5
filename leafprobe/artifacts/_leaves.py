"""``leaves.json``: the leaves ``segment`` found, and the twin's true leaves (``ground_truth``).

Metres, world (CNC) frame. One field per line: add a field with its unit and frame in the
description.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field

from leafprobe.artifacts._base import Artifact, Record

__all__ = ["Vec3", "LeafLocation", "Leaf", "LeavesFile", "TrueLeaf", "TrueLeavesFile"]

#: A point or direction [x, y, z] in the world (CNC) frame (finite numbers).
Vec3 = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=3, max_length=3)]


class LeafLocation(Record):
    """One measurement location on a leaf (from ``perception/_targets.py``)."""

    point_m: Vec3 = Field(description="Point on the leaf's upper surface, m, world frame.")
    normal: Vec3 = Field(description="Unit normal there (out of the upper side), world frame.")


class _LeafBase(Record):
    id: int = Field(ge=0, description="Leaf id (segment: 0..K-1 by decreasing area; twin: the mesh's leaf id).")
    centroid_m: Vec3 = Field(description="A point on the leaf surface, m, world frame.")
    normal: Vec3 = Field(description="Unit normal out of the upper side, world frame.")
    area_m2: float = Field(ge=0, description="One-sided area, m².")


class Leaf(_LeafBase):
    """One leaf found by ``segment`` (``leaves/leaves.json``)."""

    points: int | None = Field(None, ge=0, description="Cloud points of the leaf.")
    flatness: float | None = Field(None, description="sqrt(λ3/λ2) of the trimmed plane fit (0 = flat), unitless.")
    flags: list[str] = Field([], description="too_small, too_curled, carved_thick, unresolved, no_margin.")
    unresolved_reason: Literal["too_large", "not_planar"] | None = Field(
        None, description="Why the leaf is flagged unresolved (the carve did not part it into one leaf): "
        "too_large (area above segment.max_leaf_area_ratio x the upper quartile of the plant's leaf areas: likely several "
        "leaves merged), not_planar (flatness above segment.max_flatness after the split); None when resolved.")
    instance: int | None = Field(None, description="The instance label it came from (segmented.ply).")
    width_m: float | None = Field(None, description="Footprint width, m.")
    length_m: float | None = Field(None, description="Footprint length, m.")
    thickness_m: float | None = Field(None, description="Carved thickness at the target, m.")
    curl_m: float | None = Field(None, description="Height range of the fitted quadric over the footprint, m.")
    plane_rms_m: float | None = Field(None, description="RMS distance of the kept points to the leaf plane, m.")
    surface_m: Vec3 | None = Field(None, description="Target on the upper surface (the planner aims here), m, world frame.")
    surface_sigma_m: float | None = Field(None, description="Uncertainty of surface_m along the normal, m.")
    outline_m: list[Vec3] | None = Field(None, description="Footprint boundary, ≤ 48 points ordered around the leaf, m, world frame.")
    locations: list[LeafLocation] | None = Field(None, description="Measurement locations, the first nearest the target.")

    def aim_m(self) -> list[float]:
        """Where the planner aims: ``surface_m`` when given, else ``centroid_m`` (m, world frame)."""
        return self.surface_m if self.surface_m is not None else self.centroid_m


class LeavesFile(Artifact):
    """``leaves/leaves.json``, written by ``leafprobe segment``."""

    SCHEMA: ClassVar[str] = "leafprobe.leaves/1"
    FILESET: ClassVar[str] = "leaves"
    FILE_ID: ClassVar[str] = "leaves"
    FILENAME: ClassVar[str] = "leaves.json"
    PRODUCER: ClassVar[str] = "segment"

    schema_: Literal["leafprobe.leaves/1"] = Field("leafprobe.leaves/1", alias="schema", description="File version.")
    leaves: list[Leaf] = Field(description="One record per leaf, ids 0..K-1 by decreasing area.")

    @classmethod
    def migrate(cls, data: Any, version: int) -> Any:
        """Version 0 was the bare list of leaves."""
        if version == 0 and isinstance(data, list):
            return {"schema": cls.SCHEMA, "leaves": data}
        return super().migrate(data, version)


class TrueLeaf(_LeafBase):
    """One leaf of the twin's plant (``ground_truth/leaves.json``)."""

    physiology: dict[str, Any] = Field(description="The simulated leaf (sim.physiology.sample_leaf_physiology): "
                                       "state, history, model, params, FvFm, ...")

    def aim_m(self) -> list[float]:
        """Where the planner aims: the centroid (m, world frame)."""
        return self.centroid_m


class TrueLeavesFile(Artifact):
    """``ground_truth/leaves.json``, written by a simulated ``leafprobe scan``."""

    SCHEMA: ClassVar[str] = "leafprobe.true_leaves/1"
    FILESET: ClassVar[str] = "ground_truth"
    FILE_ID: ClassVar[str] = "leaves"
    FILENAME: ClassVar[str] = "leaves.json"
    PRODUCER: ClassVar[str] = "scan"

    schema_: Literal["leafprobe.true_leaves/1"] = Field("leafprobe.true_leaves/1", alias="schema",
                                                         description="File version.")
    leaves: list[TrueLeaf] = Field(description="Every leaf of the plant, ids as in mesh.ply and the leaf-id images.")

    @classmethod
    def migrate(cls, data: Any, version: int) -> Any:
        """Version 0 was the bare list of leaves."""
        if version == 0 and isinstance(data, list):
            return {"schema": cls.SCHEMA, "leaves": data}
        return super().migrate(data, version)
