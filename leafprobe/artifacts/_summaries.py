"""What a stage did, as the CLI prints it and ``--json`` dumps it (SI units)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from leafprobe.artifacts._plan import PlanFile

__all__ = ["UnreachableLeaf", "PlanSummary"]


class UnreachableLeaf(BaseModel):
    """A leaf the plan left out, and why."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    leaf_id: int = Field(description="Leaf id of leaves.json.")
    reason: str = Field(description="One of UNREACHABLE_REASONS.")
    message: str = Field(description="The reason for a person.")


class PlanSummary(BaseModel):
    """The summary of ``leafprobe plan`` (and of the plan stage of ``leafprobe run``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    targets: list[int] = Field(description="Planned leaf ids in visiting order.")
    unreachable: list[UnreachableLeaf] = Field(description="Leaves without a target.")
    segments: int = Field(ge=0, description="Moves.")
    path_length_m: float = Field(description="Length of every move together, m.")
    estimated_seconds: float = Field(description="Estimated run time, s.")
    min_clearance_mm: float | None = Field(description="Smallest head-to-occupancy gap, mm (null: no occupancy).")

    @classmethod
    def of(cls, plan: PlanFile) -> "PlanSummary":
        """The summary of a plan."""
        return cls(targets=[t.leaf_id for t in plan.targets],
                   unreachable=[UnreachableLeaf(leaf_id=u.leaf_id, reason=u.reason, message=u.message)
                                for u in plan.unreachable],
                   segments=len(plan.segments), path_length_m=plan.path_length_m,
                   estimated_seconds=plan.estimated_seconds, min_clearance_mm=plan.min_clearance_mm)
