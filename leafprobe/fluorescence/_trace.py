"""The fluorescence :class:`Trace` and its file formats.

Three formats are read (:func:`read_trace` / :func:`parse_trace` detect which):

``leafprobe.trace/1`` (JSON, leafprobe's own; written by :meth:`Trace.to_json`)::

    {"schema": "leafprobe.trace/1",
     "protocol": "stress",                       # protocol name
     "units": {"time_s": "s", "fluorescence": "count", "actinic_umol": "umol m-2 s-1"},
     "time_s": [...], "fluorescence": [...], "actinic_umol": [...],
     "phase": [...],                             # protocol phase index per sample, or null
     "extra": {"fluo_630_ref": [...]},           # optional per-sample series
     "metadata": {...}}                          # free JSON: leaf_id, location, gap_mm,
                                                 # protocol_spec (the full protocol), source, ...

``ambit.trace/3`` (JSON, the Ambit firmware's measurement value; reference §5.5): the fluorescence
is ``series.fluo_630_signal`` (counts; ``t0``/``dt`` or an explicit ``t``), the phases come from
``protocol.segments[*].pulses``; actinic intensities in µmol m⁻² s⁻¹ come from a matching
:class:`~leafprobe.fluorescence.FluorescenceProtocol` when one is given (the firmware only knows
LED bytes), else NaN.

CSV: a header naming the columns (``time_s`` or ``time`` in s, or ``time_ms``; ``fluorescence``,
``fluorescence_counts`` or ``counts``; optional ``actinic_umol`` and ``phase``), or no header and
two columns, time (s) and fluorescence (counts).

A MultispeQ ``data_raw`` JSON (the shared example trace) is read as well: samples spaced by
``protocol.pulse_distance_us``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from leafprobe._json import json_default
from leafprobe.errors import TraceError
from leafprobe.fluorescence._protocols import DEFAULT_TICK_FACTOR, FluorescenceProtocol

logger = logging.getLogger(__name__)

__all__ = ["Trace", "read_trace", "parse_trace", "TRACE_SCHEMA", "AMBIT_SCHEMA", "SATURATION_COUNTS"]

#: Schema tag of leafprobe's own trace JSON.
TRACE_SCHEMA = "leafprobe.trace/1"
#: Schema tag of the Ambit firmware's JSON measurement.
AMBIT_SCHEMA = "ambit.trace/3"
#: 16-bit detector ceiling, counts.
SATURATION_COUNTS = 65535


@dataclass(frozen=True, eq=False)
class Trace:
    """A raw fluorescence trace: one value per measuring-light pulse.

    Parameters
    ----------
    time_s : (N,) float64 array_like
        Sample times, s from the protocol start, strictly increasing.
    fluorescence : (N,) float64 array_like
        Fluorescence signal, detector counts (modulated measuring light, lit - dark). NaN is
        allowed here but refused by the analysis.
    actinic_umol : (N,) float64 array_like, optional
        Actinic intensity during each sample, µmol m⁻² s⁻¹ (NaN if unknown). Default: NaN.
    protocol : str
        Name of the protocol that produced the trace.
    phase : (N,) int array_like, optional
        Index of the protocol phase of each sample; None when unknown (the analysis then assigns
        phases from the protocol's durations).
    metadata : dict
        JSON-serialisable information (leaf id, location, gap, device, ``protocol_spec``, ...).
    extra : dict of str to (N,) ndarray
        Other per-sample series (reference channel, ambient light).

    Raises
    ------
    TraceError
        Arrays of different lengths, not 1-D, empty, or times not strictly increasing.
    """

    time_s: NDArray[np.float64]
    fluorescence: NDArray[np.float64]
    actinic_umol: NDArray[np.float64] | None = None
    protocol: str = ""
    phase: NDArray[np.int64] | None = None
    metadata: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=np.float64)
        f = np.asarray(self.fluorescence, dtype=np.float64)
        if t.ndim != 1 or f.ndim != 1:
            raise TraceError(f"trace arrays must be 1-D, got time {t.shape} and fluorescence {f.shape}")
        if t.size == 0:
            raise TraceError("trace is empty: it holds no sample")
        if t.shape != f.shape:
            raise TraceError(f"trace has {t.size} times but {f.size} fluorescence values")
        if not np.all(np.isfinite(t)):
            raise TraceError("trace times must be finite numbers")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            bad = int(np.argmin(np.diff(t) > 0))
            raise TraceError(f"trace times must increase strictly; sample {bad + 1} ({t[bad + 1]} s) does not")
        a = np.full(t.shape, np.nan) if self.actinic_umol is None else np.asarray(self.actinic_umol, dtype=np.float64)
        if a.shape != t.shape:
            raise TraceError(f"trace has {t.size} samples but {a.size} actinic values")
        ph = None
        if self.phase is not None:
            ph = np.asarray(self.phase)
            if ph.shape != t.shape or not np.issubdtype(ph.dtype, np.integer):
                raise TraceError(f"trace phase must be {t.size} integers, got {ph.shape} {ph.dtype}")
            ph = ph.astype(np.int64)
        extra = {}
        for k, v in dict(self.extra).items():
            v = np.asarray(v, dtype=np.float64)
            if v.shape != t.shape:
                raise TraceError(f"extra series '{k}' has {v.size} values for {t.size} samples")
            extra[k] = v
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "fluorescence", f)
        object.__setattr__(self, "actinic_umol", a)
        object.__setattr__(self, "phase", ph)
        object.__setattr__(self, "metadata", dict(self.metadata))
        object.__setattr__(self, "extra", extra)

    def __len__(self) -> int:
        return int(self.time_s.size)

    def __repr__(self) -> str:
        return (f"Trace(protocol={self.protocol!r}, {len(self)} samples, "
                f"{self.time_s[-1] - self.time_s[0]:.3g} s)")

    def with_metadata(self, **items: Any) -> "Trace":
        """A copy with ``items`` merged into the metadata."""
        md = dict(self.metadata)
        md.update(items)
        return replace(self, metadata=md)

    # ----------------------------------------------------------------------- leafprobe JSON
    def to_dict(self) -> dict:
        """The ``leafprobe.trace/1`` mapping."""
        return {
            "schema": TRACE_SCHEMA,
            "protocol": self.protocol,
            "units": {"time_s": "s", "fluorescence": "count", "actinic_umol": "umol m-2 s-1"},
            "time_s": [round(float(v), 6) for v in self.time_s],
            "fluorescence": [_num(v) for v in self.fluorescence],
            "actinic_umol": [_num(v) for v in self.actinic_umol],
            "phase": None if self.phase is None else [int(v) for v in self.phase],
            "extra": {k: [_num(x) for x in v] for k, v in self.extra.items()},
            "metadata": self.metadata,
        }

    def to_json(self) -> str:
        """The trace as ``leafprobe.trace/1`` JSON text."""
        return json.dumps(self.to_dict(), separators=(",", ":"), default=json_default)

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "trace") -> "Trace":
        """Parse a ``leafprobe.trace/1`` mapping.

        Raises
        ------
        TraceError
            Wrong schema, missing or malformed arrays.
        """
        if not isinstance(data, dict) or data.get("schema") != TRACE_SCHEMA:
            got = data.get("schema") if isinstance(data, dict) else type(data).__name__
            raise TraceError(f"{source}: not a {TRACE_SCHEMA} trace (schema {got!r})")
        try:
            return cls(
                time_s=_array(data["time_s"], f"{source}: time_s"),
                fluorescence=_array(data["fluorescence"], f"{source}: fluorescence"),
                actinic_umol=None if data.get("actinic_umol") is None else _array(data["actinic_umol"], f"{source}: actinic_umol"),
                protocol=str(data.get("protocol", "")),
                phase=None if data.get("phase") is None else np.asarray(data["phase"], dtype=np.int64),
                metadata=dict(data.get("metadata") or {}),
                extra={k: _array(v, f"{source}: extra.{k}") for k, v in (data.get("extra") or {}).items()},
            )
        except KeyError as err:
            raise TraceError(f"{source}: missing key {err.args[0]!r}") from None

    @classmethod
    def from_json(cls, text: str | bytes, *, source: str = "trace") -> "Trace":
        """Parse ``leafprobe.trace/1`` JSON text."""
        return cls.from_dict(_loads(text, source), source=source)

    # ------------------------------------------------------------------------- Ambit JSON
    @classmethod
    def from_ambit_json(cls, data: dict | str | bytes, *, protocol: FluorescenceProtocol | None = None,
                        source: str = "ambit trace") -> "Trace":
        """Parse an Ambit ``ambit.trace/3`` measurement.

        Parameters
        ----------
        data : dict or str or bytes
            The parsed or raw JSON value.
        protocol : FluorescenceProtocol, optional
            The protocol that was run. When its phases match the segments one to one, phase
            names and actinic intensities (µmol m⁻² s⁻¹) are taken from it.

        Raises
        ------
        TraceError
            Wrong schema, missing fluorescence series, inconsistent lengths.
        """
        if not isinstance(data, dict):
            data = _loads(data, source)
        if data.get("schema") != AMBIT_SCHEMA:
            raise TraceError(f"{source}: not an {AMBIT_SCHEMA} measurement (schema {data.get('schema')!r})")
        series = data.get("series") or {}
        sig = series.get("fluo_630_signal")
        if not isinstance(sig, dict) or "v" not in sig:
            raise TraceError(f"{source}: no 'series.fluo_630_signal.v' fluorescence series")
        v = _array(sig["v"], f"{source}: fluo_630_signal.v")
        t = _series_time(sig, v.size, f"{source}: fluo_630_signal")
        proto = data.get("protocol") or {}
        segments = proto.get("segments") or []
        phase = None
        actinic = np.full(v.shape, np.nan)
        if segments:
            counts = [int(s.get("pulses", 0)) for s in segments]
            if sum(counts) == v.size:
                phase = np.repeat(np.arange(len(counts)), counts)
                if protocol is not None and len(protocol.phases) == len(counts):
                    actinic = np.repeat([p.actinic_umol for p in protocol.phases], counts).astype(float)
            else:
                logger.warning("%s: segments hold %d points but the series %d; phases unknown",
                               source, sum(counts), v.size)
        extra = {}
        for key, s in series.items():
            if key == "fluo_630_signal" or not isinstance(s, dict) or "v" not in s:
                continue
            vals = np.asarray(s["v"], dtype=float)
            if vals.size == v.size:
                extra[key] = vals
        md = {
            "source": "ambit",
            "sensor_id": data.get("sensor_id"),
            "device": data.get("device"),
            "tick_factor": proto.get("tick_factor", DEFAULT_TICK_FACTOR),
            "segments": segments,
        }
        if protocol is not None:
            md["protocol_spec"] = protocol.to_dict()
        return cls(time_s=t, fluorescence=v, actinic_umol=actinic,
                   protocol=protocol.name if protocol is not None else str(data.get("protocol_name", "")),
                   phase=phase, metadata=md, extra=extra)

    def to_ambit_dict(self, *, sensor_id: str = "00:00:00:00:00:00", device: str = "leafprobe-sim",
                      segments: list[dict] | None = None) -> dict:
        """This trace as an ``ambit.trace/3`` mapping (for the simulated sensor).

        ``segments`` defaults to one per run of equal ``phase`` with ``pulses`` and the actinic
        intensity in µmol m⁻² s⁻¹ under ``actinic_umol`` (the device layer replaces them by LED
        bytes).
        """
        if segments is None:
            segments = []
            ph = self.phase if self.phase is not None else np.zeros(len(self), dtype=np.int64)
            starts = np.flatnonzero(np.r_[True, np.diff(ph) != 0])
            ends = np.r_[starts[1:], len(self)]
            for a, b in zip(starts, ends):
                dt = float(np.median(np.diff(self.time_s[a:b]))) if b - a > 1 else 0.0
                tick = float(self.metadata.get("tick_factor", DEFAULT_TICK_FACTOR))
                segments.append({"pulses": int(b - a), "freq": round(tick / dt) if dt > 0 else 1,
                                 "actinic_umol": _num(self.actinic_umol[a])})
        series = {"fluo_630_signal": {"u": "count", "t": [round(float(x), 4) for x in self.time_s],
                                      "v": [_num(x) for x in self.fluorescence]}}
        for k, v in self.extra.items():
            series[k] = {"u": "count", "t": series["fluo_630_signal"]["t"], "v": [_num(x) for x in v]}
        return {
            "schema": AMBIT_SCHEMA,
            "sensor_id": sensor_id,
            "device": device,
            "time": {"duration_ms": int(round(1000 * float(self.time_s[-1] - self.time_s[0])))},
            "protocol": {"segments": segments,
                         "tick_factor": float(self.metadata.get("tick_factor", DEFAULT_TICK_FACTOR))},
            "series": series,
        }

    # ---------------------------------------------------------------------------------- CSV
    @classmethod
    def from_csv(cls, text: str, *, protocol: FluorescenceProtocol | None = None, source: str = "csv trace") -> "Trace":
        """Parse a CSV trace (see the module docstring for the columns).

        Raises
        ------
        TraceError
            No time or fluorescence column, a non-numeric cell, or fewer than one row.
        """
        rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        if not rows:
            raise TraceError(f"{source}: the CSV holds no rows")
        header = [c.strip().lower() for c in rows[0]]
        has_header = any(not _is_number(c) for c in header)
        if has_header:
            body = rows[1:]
            cols = {name: i for i, name in enumerate(header)}
            t_col, t_scale = None, 1.0
            for name, scale in (("time_s", 1.0), ("time", 1.0), ("t", 1.0), ("time_ms", 1e-3)):
                if name in cols:
                    t_col, t_scale = cols[name], scale
                    break
            f_col = next((cols[n] for n in ("fluorescence", "fluorescence_counts", "counts", "f") if n in cols), None)
            if t_col is None or f_col is None:
                raise TraceError(
                    f"{source}: CSV header {header} needs a time column (time_s, time or time_ms) and a "
                    f"fluorescence column (fluorescence, fluorescence_counts or counts)"
                )
            a_col = cols.get("actinic_umol")
            p_col = cols.get("phase")
        else:
            body, t_col, t_scale, f_col, a_col, p_col = rows, 0, 1.0, 1, None, None
        if not body:
            raise TraceError(f"{source}: the CSV has a header but no data rows")
        try:
            t = np.array([float(r[t_col]) for r in body]) * t_scale
            f = np.array([float(r[f_col]) for r in body])
            a = np.array([float(r[a_col]) for r in body]) if a_col is not None else None
        except (ValueError, IndexError) as err:
            raise TraceError(f"{source}: non-numeric or missing cell in the CSV ({err})") from None
        phase = None
        if p_col is not None and all(_is_int(r[p_col]) for r in body):
            phase = np.array([int(r[p_col]) for r in body], dtype=np.int64)
        md: dict[str, Any] = {"source": "csv"}
        if protocol is not None:
            md["protocol_spec"] = protocol.to_dict()
        return cls(time_s=t, fluorescence=f, actinic_umol=a, protocol=protocol.name if protocol else "",
                   phase=phase, metadata=md)

    def to_csv(self) -> str:
        """CSV with header ``time_s,fluorescence,actinic_umol[,phase]``."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(["time_s", "fluorescence", "actinic_umol"] + (["phase"] if self.phase is not None else []))
        for i in range(len(self)):
            row = [f"{self.time_s[i]:.6f}", f"{self.fluorescence[i]:g}", f"{self.actinic_umol[i]:g}"]
            if self.phase is not None:
                row.append(str(int(self.phase[i])))
            w.writerow(row)
        return out.getvalue()

    # ---------------------------------------------------------------------------- MultispeQ
    @classmethod
    def from_multispeq(cls, data: dict, *, protocol: FluorescenceProtocol | None = None,
                       source: str = "multispeq trace") -> "Trace":
        """Parse a MultispeQ ``data_raw`` JSON (``protocol.pulses``, ``pulse_distance_us``)."""
        raw = _array(data.get("data_raw"), f"{source}: data_raw")
        proto = data.get("protocol") or {}
        pulses = [int(p) for p in proto.get("pulses", [raw.size])]
        dist = proto.get("pulse_distance_us", [10000] * len(pulses))
        if sum(pulses) != raw.size or len(dist) != len(pulses):
            raise TraceError(f"{source}: pulses {pulses} do not add up to {raw.size} samples")
        dt = np.repeat(np.asarray(dist, dtype=float) * 1e-6, pulses)
        t = np.concatenate([[0.0], np.cumsum(dt)[:-1]])
        phase = np.repeat(np.arange(len(pulses)), pulses)
        actinic = np.full(raw.shape, np.nan)
        if protocol is not None and len(protocol.phases) == len(pulses):
            actinic = np.repeat([p.actinic_umol for p in protocol.phases], pulses).astype(float)
        md: dict[str, Any] = {"source": "multispeq", "device": data.get("device"),
                              "light_intensity_umol_m2_s": data.get("light_intensity_umol_m2_s")}
        if protocol is not None:
            md["protocol_spec"] = protocol.to_dict()
        return cls(time_s=t, fluorescence=raw, actinic_umol=actinic,
                   protocol=protocol.name if protocol else "", phase=phase, metadata=md)


def parse_trace(content: str | bytes, *, protocol: FluorescenceProtocol | None = None,
                source: str = "trace") -> Trace:
    """Parse trace text in any supported format (leafprobe JSON, ``ambit.trace/3``, MultispeQ
    JSON, CSV).

    Parameters
    ----------
    content : str or bytes
        File content.
    protocol : FluorescenceProtocol, optional
        The protocol that produced the trace (gives phases and actinic intensities to formats
        that lack them).
    source : str
        Name used in error messages.

    Raises
    ------
    TraceError
        The content is in no supported format or is malformed.
    """
    if isinstance(content, bytes):
        try:
            content = content.decode("utf-8")
        except UnicodeDecodeError:
            raise TraceError(f"{source}: not UTF-8 text") from None
    stripped = content.lstrip()
    if stripped.startswith("{"):
        data = _loads(stripped, source)
        schema = data.get("schema")
        if schema == TRACE_SCHEMA:
            trace = Trace.from_dict(data, source=source)
            if protocol is not None:
                trace = replace(trace, protocol=protocol.name,
                                metadata={**trace.metadata, "protocol_spec": protocol.to_dict()})
            return trace
        if schema == AMBIT_SCHEMA:
            return Trace.from_ambit_json(data, protocol=protocol, source=source)
        if "data_raw" in data:
            return Trace.from_multispeq(data, protocol=protocol, source=source)
        raise TraceError(
            f"{source}: unknown JSON trace (schema {schema!r}); expected {TRACE_SCHEMA}, {AMBIT_SCHEMA} "
            f"or a MultispeQ data_raw object"
        )
    return Trace.from_csv(content, protocol=protocol, source=source)


def read_trace(path: str | Path, *, protocol: FluorescenceProtocol | None = None) -> Trace:
    """Read a trace file in any supported format (see :func:`parse_trace`).

    Parameters
    ----------
    path : str or Path
        The trace file (leafprobe JSON, ``ambit.trace/3``, CSV or MultispeQ).
    protocol : FluorescenceProtocol, optional
        The protocol of a format that does not carry it (CSV).

    Raises
    ------
    TraceError
        The file is missing or not a trace.
    """
    path = Path(path)
    try:
        content = path.read_bytes()
    except FileNotFoundError:
        raise TraceError(f"trace file '{path}' does not exist") from None
    except IsADirectoryError:
        raise TraceError(f"'{path}' is a folder, not a trace file") from None
    return parse_trace(content, protocol=protocol, source=str(path))


# ------------------------------------------------------------------------------------ helpers
def _loads(text: str | bytes, source: str) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise TraceError(f"{source}: not valid JSON ({err})") from None


def _array(values: Any, what: str) -> NDArray[np.float64]:
    if not isinstance(values, (list, tuple, np.ndarray)):
        raise TraceError(f"{what} must be a list of numbers, got {type(values).__name__}")
    try:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    except (TypeError, ValueError):
        raise TraceError(f"{what} holds a non-numeric value") from None


def _series_time(s: dict, n: int, what: str) -> NDArray[np.float64]:
    if "t" in s:
        t = _array(s["t"], f"{what}.t")
        if t.size != n:
            raise TraceError(f"{what}: {t.size} times for {n} values")
        return t
    if "dt" in s:
        return float(s.get("t0", 0.0)) + float(s["dt"]) * np.arange(n)
    raise TraceError(f"{what}: no time base ('t' or 't0'/'dt')")


def _num(v: float) -> float | None:
    v = float(v)
    if not math.isfinite(v):
        return None
    return int(v) if v.is_integer() and abs(v) < 2**53 else round(v, 6)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _is_int(s: str) -> bool:
    try:
        int(s)
        return True
    except ValueError:
        return False
