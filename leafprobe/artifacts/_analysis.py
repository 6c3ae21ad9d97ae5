"""``analysis.json``: what ``analyze`` made of the traces (per trace, per leaf, per plant).

F values in counts, times in s, light in µmol m⁻² s⁻¹; parameter names as in
``docs/architecture.md`` (Fluorescence). One field per line.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field

from leafprobe.artifacts._base import Artifact, Record

__all__ = ["Stats", "ParameterStats", "WindowValue", "MeasurementAnalysis", "LeafAnalysis", "LeafMean",
           "Outlier", "Heterogeneity", "PlantAnalysis", "AnalysisFile"]


class Stats(Record):
    """Summary statistics of the finite values (all null when there are none)."""

    n: int = Field(ge=0, description="Finite values.")
    mean: float | None = Field(description="Mean.")
    std: float | None = Field(description="Standard deviation (ddof 1; 0 for one value).")
    cv: float | None = Field(description="std / |mean| (null when the mean is 0).")
    median: float | None = Field(description="Median.")
    q25: float | None = Field(description="First quartile.")
    q75: float | None = Field(description="Third quartile.")
    min: float | None = Field(description="Smallest value.")
    max: float | None = Field(description="Largest value.")


class ParameterStats(Stats):
    """A parameter over a leaf's measurements."""

    values: list[float | None] = Field(description="The value of each kept measurement (null: not defined).")


class WindowValue(Record):
    """An analysis window as applied to a trace."""

    phase: int | str | None = Field(description="Protocol phase of the window.")
    start_s: float | None = Field(description="Start, s from the trace start.")
    stop_s: float | None = Field(description="End, s from the trace start.")
    n: int = Field(ge=0, description="Samples in the window.")
    stat: str = Field(description="mean | peak | min.")
    value: float | None = Field(description="The statistic, counts (null: too few samples).")


class MeasurementAnalysis(Record):
    """One trace file of ``measurements``."""

    file: str = Field(description="Trace file name (leaf<ID>_loc<K>.json).")
    leaf_id: int | str = Field(description="Leaf id (from the file's metadata, else its name).")
    location_index: int = Field(ge=0, description="K of the file name.")
    location: int | list[float] | None = Field(description="The file's location metadata (index or [u, v]).")
    gap_mm: float | None = Field(description="Planned sensor gap, mm.")
    protocol: str | None = Field(description="Protocol name.")
    parameters: dict[str, float | None] = Field(description="Parameter name to value (null: not defined).")
    flags: list[str] = Field(description="Quality flags ('error' when the trace could not be analysed).")
    windows: dict[str, WindowValue] = Field(description="Window name to the window applied.")
    fo_prime_source: Literal["measured", "calculated"] | None = Field(None, description="Where Fo' came from.")
    light_curve: dict[str, Any] | None = Field(None, description="Light-curve fits (light-curve protocols only).")
    error: str | None = Field(description="Why the trace could not be analysed (null: analysed).")


class LeafAnalysis(Record):
    """One leaf's measurements together."""

    leaf_id: int | str = Field(description="Leaf id.")
    n: int = Field(ge=0, description="Measurements analysed and kept.")
    n_failed: int = Field(ge=0, description="Measurements that could not be analysed.")
    n_rejected: int = Field(0, ge=0, description="Analysed but flagged off the leaf (left out of the statistics).")
    locations: list[int | None] = Field(description="Location index of each measurement.")
    parameters: dict[str, ParameterStats] = Field(description="Parameter name to its statistics over the leaf.")
    flags: dict[str, int] = Field(description="Flag to the number of measurements carrying it.")
    probe_finished: bool | None = Field(None, description="False when the latest probe visit did not finish (journal).")


class Heterogeneity(Record):
    """How the indicator varies between and within leaves."""

    between_leaf_cv: float | None = Field(description="CV of the leaf means.")
    within_leaf_cv: float | None = Field(description="Mean within-leaf CV.")
    between_leaf_fraction: float | None = Field(description="Share of the variance between leaves, 0-1.")


class Outlier(Record):
    """A leaf whose mean is far from the others'."""

    leaf_id: int | str = Field(description="Leaf id.")
    mean: float = Field(description="Its mean indicator.")
    z: float = Field(description="Its robust z score.")


class LeafMean(Record):
    """One leaf's mean indicator."""

    leaf_id: int | str = Field(description="Leaf id.")
    mean: float = Field(description="Mean indicator of the leaf.")


class PlantAnalysis(Record):
    """The plant as a whole."""

    indicator: str = Field(description="The indicator summarised (stress_ratio).")
    n_leaves: int = Field(ge=0, description="Leaves with a value.")
    n_measurements: int = Field(ge=0, description="Measurements kept.")
    distribution: Stats = Field(description="The indicator over every kept measurement.")
    heterogeneity: Heterogeneity = Field(description="Between- and within-leaf variation.")
    outliers: list[Outlier] = Field(description="Outlying leaves.")
    leaf_means: list[LeafMean] = Field(description="Mean indicator per leaf.")
    parameters: dict[str, Stats] = Field(description="fv_fm, phi_psii, npq, qi, etr, ...: statistics of the leaf means.")


class AnalysisFile(Artifact):
    """``analysis/analysis.json``, written by ``leafprobe analyze``."""

    SCHEMA: ClassVar[str] = "leafprobe.analysis/1"
    FILESET: ClassVar[str] = "analysis"
    FILE_ID: ClassVar[str] = "analysis"
    FILENAME: ClassVar[str] = "analysis.json"
    PRODUCER: ClassVar[str] = "analyze"

    schema_: Literal["leafprobe.analysis/1"] = Field("leafprobe.analysis/1", alias="schema", description="File version.")
    scan: str = Field(description="Scan id.")
    params: dict[str, Any] = Field(description="The [analyze] configuration used (AnalyzeParams).")
    measurements: list[MeasurementAnalysis] = Field(description="One record per trace file.")
    leaves: list[LeafAnalysis] = Field(description="One record per leaf, by leaf id.")
    plant: PlantAnalysis = Field(description="The plant's distribution and heterogeneity.")
