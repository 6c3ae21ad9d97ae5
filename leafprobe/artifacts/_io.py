"""The one reader and the one writer of each pipeline file.

Readers take a :class:`~leafprobe.store.Scan` (the file at its usual place) or a
:class:`~leafprobe.store.File` (a file already picked, e.g. checked by the viewer) and return the
validated model; a missing file is a :class:`~leafprobe.errors.FilesetMissingError` naming the
command that writes it, a malformed one an :class:`~leafprobe.errors.ArtifactError` line naming
the file and the fix. Writers take the ``FilesetWriter`` of an open ``scan.write_fileset(...)``
block (or the scan, for appended files and metadata) and a model.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import ValidationError

from leafprobe.artifacts._analysis import AnalysisFile
from leafprobe.artifacts._base import Artifact, first_error
from leafprobe.artifacts._cameras import CamerasFile, TrueCamerasFile
from leafprobe.artifacts._leaves import Leaf, LeavesFile, TrueLeaf, TrueLeavesFile
from leafprobe.artifacts._measurements import JOURNAL_SCHEMA, JournalEvent, PhotoMetadata, TraceMetadata
from leafprobe.artifacts._plan import PlanFile
from leafprobe.artifacts._scan import SCAN_RECORD_KEY, ScanRecord
from leafprobe.artifacts._voxels import Voxels
from leafprobe.errors import ArtifactError, FilesetMissingError
from leafprobe.io import JOURNAL_FILE_ID, parse_journal
from leafprobe.store import GROUND_TRUTH, MEASUREMENTS, File, FilesetWriter, Scan

__all__ = [
    "read_leaves", "write_leaves", "read_true_leaves", "write_true_leaves", "read_leaf_records",
    "read_plan", "write_plan", "read_cameras", "write_cameras", "read_true_cameras", "write_true_cameras",
    "read_analysis", "write_analysis", "read_voxels", "write_voxels", "read_scan_record", "write_scan_record",
    "scan_record_metadata", "read_trace_metadata", "trace_metadata", "read_photo_metadata", "photo_metadata", "read_journal",
    "journal_line", "unfinished_leaves", "has_artifact",
]

A = TypeVar("A", bound=Artifact)


def _fix(cls: type[Artifact], scan: Scan) -> str:
    return f"re-run `leafprobe {cls.PRODUCER} {scan.path}`"


def has_artifact(scan: Scan, cls: type[Artifact]) -> bool:
    """Whether ``scan`` holds the file of ``cls`` (e.g. ``has_artifact(scan, PlanFile)``).

    Parameters
    ----------
    scan : Scan
        The scan.
    cls : type
        The artifact model (its fileset and file id say where it lives).
    """
    return scan.has_fileset(cls.FILESET) and scan.get_fileset(cls.FILESET).has_file(cls.FILE_ID)


def _file(source: Scan | File, cls: type[Artifact]) -> File:
    if isinstance(source, File):
        return source
    scan = source
    if not scan.has_fileset(cls.FILESET):
        raise FilesetMissingError(f"scan '{scan.id}' has no fileset '{cls.FILESET}'; "
                                  f"run `leafprobe {cls.PRODUCER} {scan.path}` first")
    fs = scan.get_fileset(cls.FILESET)
    if not fs.has_file(cls.FILE_ID):
        raise FilesetMissingError(f"fileset '{cls.FILESET}' of scan '{scan.id}' has no {cls.FILENAME}; "
                                  f"{_fix(cls, scan)}")
    return fs.get_file(cls.FILE_ID)


def _read(cls: type[A], source: Scan | File) -> A:
    f = _file(source, cls)
    return cls.decode(f.read_raw(), where=str(f.path), fix=_fix(cls, f.scan))


def _write(writer: FilesetWriter, model: Artifact, ext: str = "json") -> None:
    writer.write_raw(model.FILE_ID, model.encode(), ext)


# ------------------------------------------------------------------------------------ leaves
def read_leaves(source: Scan | File) -> LeavesFile:
    """``leaves/leaves.json`` (a bare list, version 0, is read too).

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(LeavesFile, source)


def write_leaves(writer: FilesetWriter, leaves: LeavesFile) -> None:
    """Write ``leaves.json`` into the ``leaves`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    leaves : model
        The leaves to write.
    """
    _write(writer, leaves)


def read_true_leaves(source: Scan | File) -> TrueLeavesFile:
    """``ground_truth/leaves.json`` of a simulated scan.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(TrueLeavesFile, source)


def write_true_leaves(writer: FilesetWriter, leaves: TrueLeavesFile) -> None:
    """Write ``leaves.json`` into the ``ground_truth`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    leaves : model
        The leaves to write.
    """
    _write(writer, leaves)


def read_leaf_records(scan: Scan, fileset_id: str) -> list[Leaf] | list[TrueLeaf]:
    """The leaves of fileset ``leaves`` or ``ground_truth`` (the planner plans from either).

    Parameters
    ----------
    scan : Scan
        The scan.
    fileset_id : str
        ``"leaves"`` or ``"ground_truth"``.
    """
    if fileset_id == GROUND_TRUTH:
        return read_true_leaves(scan).leaves
    if fileset_id != LeavesFile.FILESET:
        raise FilesetMissingError(f"fileset '{fileset_id}' holds no leaves.json; use 'leaves' or 'ground_truth'")
    return read_leaves(scan).leaves


# -------------------------------------------------------------------------------------- plan
def read_plan(source: Scan | File) -> PlanFile:
    """``plan/plan.json``.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(PlanFile, source)


def write_plan(writer: FilesetWriter, plan: PlanFile) -> None:
    """Write ``plan.json`` into the ``plan`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    plan : PlanFile
        The plan to write.
    """
    _write(writer, plan)


# ----------------------------------------------------------------------------------- cameras
def read_cameras(source: Scan | File) -> CamerasFile:
    """``cameras/cameras.json``.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(CamerasFile, source)


def write_cameras(writer: FilesetWriter, cameras: CamerasFile) -> None:
    """Write ``cameras.json`` into the ``cameras`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    cameras : model
        The cameras to write.
    """
    _write(writer, cameras)


def read_true_cameras(source: Scan | File) -> TrueCamerasFile:
    """``ground_truth/cameras.json`` of a simulated scan.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(TrueCamerasFile, source)


def write_true_cameras(writer: FilesetWriter, cameras: TrueCamerasFile) -> None:
    """Write ``cameras.json`` into the ``ground_truth`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    cameras : model
        The cameras to write.
    """
    _write(writer, cameras)


# ---------------------------------------------------------------------------------- analysis
def read_analysis(source: Scan | File) -> AnalysisFile:
    """``analysis/analysis.json``.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(AnalysisFile, source)


def write_analysis(writer: FilesetWriter, analysis: AnalysisFile) -> None:
    """Write ``analysis.json`` into the ``analysis`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    analysis : AnalysisFile
        The analysis to write.
    """
    _write(writer, analysis)


# ------------------------------------------------------------------------------------ voxels
def read_voxels(source: Scan | File) -> Voxels:
    """``pointcloud/voxels.npz``.

    Parameters
    ----------
    source : Scan or File
        The scan (its file is found in its fileset) or the file itself.
    """
    return _read(Voxels, source)


def write_voxels(writer: FilesetWriter, voxels: Voxels) -> None:
    """Write ``voxels.npz`` into the ``pointcloud`` fileset being written.

    Parameters
    ----------
    writer : FilesetWriter
        The fileset being written (``scan.write_fileset(...)``).
    voxels : Voxels
        The occupancy grid to write.
    """
    _write(writer, voxels, "npz")


# ------------------------------------------------------------------------------- scan record
def read_scan_record(scan: Scan) -> ScanRecord:
    """The scan's ``leafprobe`` metadata (an empty record when the scan has none, e.g. imported).

    Parameters
    ----------
    scan : Scan
        The scan.
    """
    data = scan.get_metadata(SCAN_RECORD_KEY)
    return ScanRecord.validate_data(data if data is not None else {}, where=f"the metadata of scan '{scan.id}'",
                                    fix=f"restore {scan.path}/metadata/metadata.json or take the scan again")


def scan_record_metadata(record: ScanRecord) -> dict[str, Any]:
    """The scan metadata holding ``record`` (for ``Database.create_scan(..., metadata=)``).

    Parameters
    ----------
    record : ScanRecord
        The scan record.
    """
    return {SCAN_RECORD_KEY: record.model_dump(mode="json", by_alias=True, exclude_none=True)}


def write_scan_record(scan: Scan, record: ScanRecord) -> None:
    """Replace the scan's ``leafprobe`` metadata by ``record``.

    Parameters
    ----------
    scan : Scan
        The scan.
    record : ScanRecord
        The scan record.
    """
    scan.set_metadata(SCAN_RECORD_KEY, scan_record_metadata(record)[SCAN_RECORD_KEY])


# ------------------------------------------------------------------ measurements (probe output)
def _metadata(cls: type[A], f: File) -> A:
    return cls.validate_data(f.get_metadata() or {}, where=f"the metadata of {f.path}",
                             fix=f"re-run `leafprobe probe --fresh {f.scan.path}`")


def read_trace_metadata(f: File) -> TraceMetadata:
    """The metadata of a trace file ``measurements/leaf<ID>_loc<K>.json``.

    Parameters
    ----------
    f : File
        The file of the ``measurements`` fileset.
    """
    return _metadata(TraceMetadata, f)


def trace_metadata(md: TraceMetadata) -> dict[str, Any]:
    """The metadata dict to store with a trace file (``Scan.append_file``).

    Parameters
    ----------
    md : model
        The metadata to store with the file.
    """
    return md.model_dump(mode="json", by_alias=True, exclude_none=True)


def read_photo_metadata(f: File) -> PhotoMetadata:
    """The metadata of a photo ``measurements/leaf<ID>_photo.jpg`` (or ``_stereo``).

    Parameters
    ----------
    f : File
        The file of the ``measurements`` fileset.
    """
    return _metadata(PhotoMetadata, f)


def photo_metadata(md: PhotoMetadata) -> dict[str, Any]:
    """The metadata dict to store with a photo (``Scan.append_file``).

    Parameters
    ----------
    md : model
        The metadata to store with the file.
    """
    return md.model_dump(mode="json", by_alias=True, exclude_none=True)


def read_journal(scan: Scan) -> list[JournalEvent]:
    """Every complete event of the scan's probe journal (none when there is no journal).

    A torn last line (an interrupted append) is left out; a complete line that is no event, or
    an event that does not follow its model, is an error naming the line.

    Parameters
    ----------
    scan : Scan
        The scan.
    """
    if not scan.has_fileset(MEASUREMENTS) or not scan.get_fileset(MEASUREMENTS).has_file(JOURNAL_FILE_ID):
        return []
    f = scan.get_fileset(MEASUREMENTS).get_file(JOURNAL_FILE_ID)
    out = []
    for n, event in enumerate(parse_journal(scan, f.read_raw())[0], 1):
        try:
            out.append(JournalEvent.model_validate(event))
        except ValidationError as err:
            raise ArtifactError(f"event {n} of {f.path} does not follow '{JOURNAL_SCHEMA}' ({first_error(err)}); "
                                f"restore it or run `leafprobe probe --fresh {scan.path}` to start over") from None
    return out


def unfinished_leaves(events: list[JournalEvent]) -> list[int]:
    """Leaves whose latest visit has a ``start`` but no ``done`` (the probe was interrupted there).

    Parameters
    ----------
    events : list of JournalEvent
        Journal events, in order (:func:`read_journal`).
    """
    state: dict[int, bool] = {}
    for e in events:
        if e.leaf_id is None:
            continue
        if e.step == "start":
            state[e.leaf_id] = False
        elif e.step == "done":
            state[e.leaf_id] = True
    return sorted(leaf for leaf, done in state.items() if not done)


def journal_line(event: JournalEvent) -> bytes:
    """One journal line (UTF-8 JSON and a newline) of ``event``.

    Parameters
    ----------
    event : JournalEvent
        The event.
    """
    return event.to_line()
