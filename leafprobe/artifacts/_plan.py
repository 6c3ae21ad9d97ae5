"""``plan.json``: the leaf visits ``plan`` chose (targets in visiting order and every move).

**Positions are gimbal centres G**, world (CNC) frame, metres; **angles are world pan/tilt**,
radians (the device angles come from ``HeadKinematics.device_angles``). One field per line.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field

from leafprobe.artifacts._base import Artifact, Record
from leafprobe.artifacts._leaves import Vec3

__all__ = ["HeadPose", "PlanLocation", "PlanTarget", "PlanSegment", "Unreachable", "PlanFile", "UNREACHABLE_REASONS"]

#: Why a leaf has no target.
UNREACHABLE_REASONS = ("invalid_input", "invalid_normal", "below_plant", "outside_workspace", "head_collision",
                       "no_approach", "no_global_path")


class HeadPose(Record):
    """A pose of the head: gimbal centre and world angles."""

    position: Vec3 = Field(description="Gimbal centre G, m, world frame.")
    pan: float = Field(description="World pan, rad (about +z from +x).")
    tilt: float = Field(description="World tilt, rad (> 0 looks up; sensor poses are the facing tilt + pi).")


class PlanLocation(HeadPose):
    """One measurement location: its sensor pose (same angles as the target's sensor pose)."""

    point_m: Vec3 = Field(description="The point on the leaf, m, world frame.")
    gap_mm: float = Field(description="Planned aperture-to-surface gap along the sensor axis, mm.")


class PlanTarget(Record):
    """One planned leaf, in visiting order."""

    leaf_id: int = Field(description="Leaf id of leaves.json.")
    surface_m: Vec3 = Field(description="The point aimed at on the leaf, m, world frame.")
    normal: Vec3 = Field(description="Unit leaf normal there, world frame.")
    photo: HeadPose = Field(description="Camera pose for the leaf photo.")
    stereo: HeadPose = Field(description="The photo pose shifted along the tilt axis (stereo pair).")
    sensor: HeadPose = Field(description="Sensor pose over surface_m.")
    sensor_gap_mm: float = Field(description="Planned aperture gap at the sensor pose, mm.")
    approach_angle_deg: float = Field(description="Angle between the sensor axis and the normal, degrees.")
    hop_mm: float = Field(description="Lift between two locations, mm.")
    locations: list[PlanLocation] = Field(description="Measurement locations (empty: the probe measures the target and a circle).")


class PlanSegment(Record):
    """One move, one ``travel()``, in execution order."""

    kind: Literal["global", "approach", "retreat"] = Field(description="Kind of move.")
    from_leaf: int | None = Field(description="Leaf the move starts at (null = home).")
    to_leaf: int | None = Field(description="Leaf the move goes to (null = home).")
    to_pose: Literal["entry", "photo", "sensor", "home"] = Field(description="Pose the move ends at.")
    waypoints: list[Vec3] = Field(min_length=2, description="Gimbal centres along the move, m, world frame.")


class Unreachable(Record):
    """A leaf the planner could not reach."""

    leaf_id: int = Field(description="Leaf id of leaves.json.")
    reason: Literal[UNREACHABLE_REASONS] = Field(description="Why (one of UNREACHABLE_REASONS).")
    message: str = Field(description="The reason for a person.")
    clearance_mm: float | None = Field(None, description="Closest clearance over the candidates, mm (null: none in the workspace).")


class PlanFile(Artifact):
    """``plan/plan.json``, written by ``leafprobe plan``."""

    SCHEMA: ClassVar[str] = "leafprobe.plan/1"
    FILESET: ClassVar[str] = "plan"
    FILE_ID: ClassVar[str] = "plan"
    FILENAME: ClassVar[str] = "plan.json"
    PRODUCER: ClassVar[str] = "plan"

    schema_: Literal["leafprobe.plan/1"] = Field("leafprobe.plan/1", alias="schema", description="File version.")
    targets: list[PlanTarget] = Field(description="Planned leaves in visiting order.")
    segments: list[PlanSegment] = Field(description="Every move in execution order.")
    unreachable: list[Unreachable] = Field(description="Leaves without a target.")
    path_length_m: float = Field(ge=0, description="Sum of all waypoint polylines, m.")
    estimated_seconds: float = Field(ge=0, description="Estimated run time, s.")
    min_clearance_mm: float | None = Field(description="Smallest head-to-occupancy gap over all legs, mm (null: no occupancy).")
