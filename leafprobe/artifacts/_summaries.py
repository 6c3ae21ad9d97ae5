"""What a stage did, as the CLI prints it and ``--json`` dumps it (SI units).

Every stage runner has the shape ``name(scan, config, *, progress=None) -> XSummary`` and
returns one of these frozen models (``reconstruct`` returns
:class:`leafprobe.perception.ReconstructSummary`); ``--json`` prints ``model_dump(mode="json")``.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from leafprobe.artifacts._analysis import AnalysisFile, PlantAnalysis
from leafprobe.artifacts._plan import PlanFile

__all__ = ["UnreachableLeaf", "PlanSummary", "ScanSummary", "SegmentSummary", "LeafStress", "AnalyzeSummary"]


class _Summary(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class UnreachableLeaf(_Summary):
    """A leaf the plan left out, and why."""

    leaf_id: int = Field(description="Leaf id of leaves.json.")
    reason: str = Field(description="One of UNREACHABLE_REASONS.")
    message: str = Field(description="The reason for a person.")


class PlanSummary(_Summary):
    """The summary of ``leafprobe plan`` (and of the plan stage of ``leafprobe run``)."""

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


class ScanSummary(_Summary):
    """The summary of ``leafprobe scan`` (:func:`leafprobe.acquisition.acquire_scan`)."""

    scan: str = Field(description="Path of the scan, DB/SCAN_ID.")
    views: int = Field(ge=0, description="Pictures taken.")
    seconds: float = Field(description="Wall time, s.")
    rig_seconds: float = Field(description="Duration on the rig's clock (simulated time on the twin), s.")
    path_m: float = Field(description="CNC path between the views, m.")
    width: int = Field(description="Image width, px.")
    height: int = Field(description="Image height, px.")
    simulated: bool = Field(description="Taken on the digital twin.")
    replaced_unfinished: bool = Field(description="An unfinished scan of that id was replaced.")
    plant: str | None = Field(None, description="Simulated: the plant kind.")
    seed: int | None = Field(None, description="Simulated: the plant's seed.")
    leaves: int | None = Field(None, description="Simulated: the plant's leaf count.")


class SegmentSummary(_Summary):
    """The summary of ``leafprobe segment`` (:func:`leafprobe.perception.segment`)."""

    leaves: int = Field(ge=0, description="Leaves found.")
    points: int = Field(ge=0, description="Points of the cloud.")
    leaf_points: int = Field(ge=0, description="Points labelled leaf.")
    flagged: int = Field(ge=0, description="Leaves with a flag.")
    warnings: list[str] = Field(description="What the user should know (e.g. no leaf found).")
    seconds: float = Field(description="Wall time, s.")
    timings_s: dict[str, float] = Field(description="Seconds per step of the core.")
    leaves_json: str = Field(description="leaves.json, relative to the scan.")
    ply: str = Field(description="segmented.ply, relative to the scan.")


class LeafStress(_Summary):
    """One analysed leaf: its measurement count and mean stress ratio."""

    leaf_id: int = Field(description="Leaf id.")
    n: int = Field(ge=0, description="Measurements kept.")
    stress_ratio: float | None = Field(description="Mean stress ratio (null: none).")


class AnalyzeSummary(_Summary):
    """The summary of ``leafprobe analyze`` (:func:`leafprobe.fluorescence.analyze`)."""

    scan: str = Field(description="Scan id.")
    measurements: int = Field(ge=0, description="Traces analysed.")
    failed: int = Field(ge=0, description="Traces that could not be analysed.")
    leaves: list[LeafStress] = Field(description="Per leaf.")
    plant: PlantAnalysis = Field(description="The plant's distribution and heterogeneity (as in analysis.json).")

    @classmethod
    def of(cls, analysis: AnalysisFile) -> "AnalyzeSummary":
        """The summary of an analysis."""
        def sr(p: dict) -> float | None:
            s = p.get("stress_ratio")
            return None if s is None else s.mean
        return cls(scan=analysis.scan, measurements=len(analysis.measurements),
                   failed=sum(1 for m in analysis.measurements if m.error),
                   leaves=[LeafStress(leaf_id=lf.leaf_id, n=lf.n, stress_ratio=sr(lf.parameters))
                           for lf in analysis.leaves],
                   plant=analysis.plant)
