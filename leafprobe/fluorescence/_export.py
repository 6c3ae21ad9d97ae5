"""Export analysed measurements as a table a PAM or PhotosynQ user reads: one row per trace.

:func:`export_rows` reads a scan's ``analysis/analysis.json`` (written by ``leafprobe analyze``),
the ``measurements`` fileset (per-trace metadata: leaf, location, offset) and its journal (the
time each trace was stored), and the ``leaves`` fileset (leaf centroids); :func:`write_csv`
writes the rows with :data:`COLUMNS` as the header, each column named with its unit,
``name [unit]`` (``[-]`` for dimensionless). Empty cells are values the analysis could not give
(an unusable window, a parameter the protocol does not define).

Position: the leaf's centroid plus the location's offset (the sensor's aim point on the leaf),
world frame, mm. Time: UTC ISO-8601 when the trace was stored. ``Fv/Fm`` is the value after
``Fm dark`` seconds of dark (25 s in the ``stress`` protocol: not a dark-adapted Fv/Fm).
"""

from __future__ import annotations

import csv
import io as _io
import math
from typing import Any, Iterable, TextIO

from leafprobe.artifacts import read_analysis, read_journal, read_leaves, read_trace_metadata
from leafprobe.errors import FilesetMissingError
from leafprobe.store import ANALYSIS, LEAVES, MEASUREMENTS

__all__ = ["COLUMNS", "export_rows", "write_csv", "header"]

#: (header name, unit, row key) of every exported column, in order.
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("scan", "-", "scan"),
    ("leaf", "-", "leaf"),
    ("location", "-", "location"),
    ("x", "mm", "x_mm"),
    ("y", "mm", "y_mm"),
    ("z", "mm", "z_mm"),
    ("time", "UTC ISO-8601", "time"),
    ("protocol", "-", "protocol"),
    ("Fo", "counts", "fo"),
    ("Fm", "counts", "fm"),
    ("Fv/Fm", "-", "fv_fm"),
    ("Fm dark", "s", "fm_dark_s"),
    ("Fs", "counts", "fs"),
    ("Fm'", "counts", "fm_prime"),
    ("PhiPSII", "-", "phi_psii"),
    ("NPQ", "-", "npq"),
    ("qP", "-", "qp"),
    ("qL", "-", "ql"),
    ("ETR", "umol e- m-2 s-1", "etr"),
    ("PAR", "umol m-2 s-1", "par_umol"),
    ("Fo'", "counts", "fo_prime"),
    ("Fo' source", "-", "fo_prime_source"),
    ("Fm''", "counts", "fm_pp"),
    ("qE", "-", "qe"),
    ("qI", "-", "qi"),
    ("stress ratio", "-", "stress_ratio"),
    ("flags", "-", "flags"),
)
_PARAMS = ("fo", "fm", "fv_fm", "fm_dark_s", "fs", "fm_prime", "phi_psii", "npq", "qp", "ql", "etr", "par_umol",
           "fo_prime", "fm_pp", "qe", "qi", "stress_ratio")


def header() -> list[str]:
    """Column headers ``name [unit]``."""
    return [f"{name} [{unit}]" for name, unit, _ in COLUMNS]


def export_rows(scan: Any) -> list[dict[str, Any]]:
    """One dict per analysed measurement of ``scan`` (keys: the third item of :data:`COLUMNS`).

    Parameters
    ----------
    scan : Scan
        A scan with the filesets ``measurements`` and ``analysis``.

    Raises
    ------
    FilesetMissingError
        The scan has no analysis (run ``leafprobe analyze DB/SCAN_ID`` first).
    """
    if not scan.has_fileset(ANALYSIS) or not scan.get_fileset(ANALYSIS).has_file("analysis"):
        raise FilesetMissingError(
            f"scan '{scan.id}' has no analysis; run `leafprobe analyze {scan.path}` first"
        )
    doc = read_analysis(scan)
    offsets: dict[str, list[float]] = {}
    if scan.has_fileset(MEASUREMENTS):
        for fi in scan.get_fileset(MEASUREMENTS).get_files():
            if fi.ext == "json":
                off = read_trace_metadata(fi).offset_m
                if off is not None:
                    offsets[fi.filename] = off
    times = {f"{ev.file}.json": ev.time for ev in read_journal(scan) if ev.step == "trace" and ev.file}
    centroids: dict[Any, list[float]] = {}
    if scan.has_fileset(LEAVES) and scan.get_fileset(LEAVES).has_file("leaves"):
        centroids = {leaf.id: leaf.centroid_m for leaf in read_leaves(scan).leaves}
    rows = []
    for m in doc.measurements:
        p = m.parameters
        row: dict[str, Any] = {
            "scan": scan.id, "leaf": m.leaf_id, "location": m.location_index,
            "time": times.get(m.file, ""), "protocol": m.protocol or "",
            "fo_prime_source": m.fo_prime_source or "",
            "flags": ";".join(m.flags),
        }
        c, off = centroids.get(m.leaf_id), offsets.get(m.file)
        for j, key in enumerate(("x_mm", "y_mm", "z_mm")):
            row[key] = round(1000.0 * (float(c[j]) + (float(off[j]) if off else 0.0)), 3) if c else None
        for key in _PARAMS:
            row[key] = p.get(key)
        rows.append(row)
    return rows


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def write_csv(rows: Iterable[dict[str, Any]], out: TextIO | None = None) -> str:
    """Write ``rows`` as CSV (header :func:`header`); returns the text when ``out`` is None.

    Parameters
    ----------
    rows : iterable of dict
        Rows from :func:`export_rows`.
    out : file-like, optional
        Text stream written to (default: the text is returned).
    """
    buf = out if out is not None else _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header())
    for r in rows:
        w.writerow([_cell(r.get(key)) for _, _, key in COLUMNS])
    return buf.getvalue() if out is None else ""
