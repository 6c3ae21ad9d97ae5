"""Analysis of one trace (:func:`analyze_trace`) and the ``analyze`` stage runner (:func:`analyze`).

:func:`analyze_trace` resolves the protocol's windows on the trace
(:mod:`~leafprobe.fluorescence._parameters`), refuses unusable traces and flags doubtful windows
(:mod:`~leafprobe.fluorescence._flags`), computes the parameters the protocol defines, the stress
ratio (:mod:`~leafprobe.fluorescence._stress`) and the light-response curve
(:mod:`~leafprobe.fluorescence._light_curve`).

:func:`analyze` reads the scan's ``measurements`` fileset (trace files ``leaf<ID>_loc<K>`` in
``leafprobe.trace/1`` JSON, per-file metadata ``leaf_id``, ``location``, ``protocol``,
``gap_mm``), analyses every trace, aggregates per leaf and per plant
(:mod:`~leafprobe.fluorescence._aggregate`) and writes ``analysis.json`` into fileset
``analysis``. The layout is in ``docs/architecture.md``.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from leafprobe.artifacts import AnalysisFile, AnalyzeSummary, TraceMetadata, jsonable, read_trace_metadata, write_analysis
from leafprobe.errors import FilesetMissingError, InputDataError, ProtocolError, TraceError
from leafprobe.fluorescence import _parameters as P
from leafprobe.fluorescence._aggregate import aggregate_leaves, aggregate_plant, flag_unfinished_probes
from leafprobe.fluorescence._flags import PLAUSIBLE, check_trace, rise_over
from leafprobe.fluorescence._light_curve import MODELS, fit_light_curve
from leafprobe.fluorescence._protocols import FluorescenceProtocol, Window, builtin_protocols, load_protocol
from leafprobe.fluorescence._stress import stress_ratio
from leafprobe.fluorescence._trace import SATURATION_COUNTS, Trace
from leafprobe.store import ANALYSIS, MEASUREMENTS, stage
from leafprobe.config import Config

logger = logging.getLogger(__name__)

__all__ = ["TraceAnalysis", "analyze_trace", "resolve_protocol", "analyze", "MEASUREMENT_FILE_RE",
           "ANALYSIS_SCHEMA"]

#: File ids of trace files in the ``measurements`` fileset.
MEASUREMENT_FILE_RE = re.compile(r"^leaf(?P<leaf>[A-Za-z0-9\-]+)_loc(?P<loc>\d+)$")
#: Schema tag of ``analysis.json``.
ANALYSIS_SCHEMA = AnalysisFile.SCHEMA


@dataclass
class TraceAnalysis:
    """Result of :func:`analyze_trace`.

    Parameters
    ----------
    protocol : str
        Protocol name.
    parameters : dict of str to float or None
        Parameters the protocol defines; ``None`` where a window is unusable (see ``flags``). F
        values in counts:

        - ``fo``, ``fm``, ``fv_fm`` (Fv/Fm after ``fm_dark_s`` seconds of dark: 25 s in
          ``stress``, *not* a dark-adapted Fv/Fm), ``fm_dark_s``;
        - ``fs``, ``fm_prime``, ``phi_psii``, ``par_umol`` (the actinic light of the Fs phase),
          ``retr`` (ΦPSII·PAR), ``etr`` (ΦPSII·PAR·absorptance·0.5, µmol e⁻ m⁻² s⁻¹), ``npq``
          (Fm/Fm' - 1, flagged ``npq_quenched_fm`` when Fm is itself quenched);
        - ``fo_prime`` (measured when the protocol has a ``fo_prime`` window, as ``stress-v2``;
          else Oxborough-Baker; see ``fo_prime_source``), ``fvp_fmp``, ``qp``, ``ql``,
          ``qn``, ``phi_no``, ``phi_npq``; ``npq_t`` only from a measured Fo';
        - with an Fm'' flash (``stress-v2``): ``fm_pp``, ``qi`` = Fm/Fm'' - 1 and ``qe`` = NPQ -
          qI (Fm'' after 60 s of dark: ``qi`` holds every quenching that has not relaxed by then),
          ``fvpp_fmpp`` = (Fm'' - F_dark)/Fm'';
        - ``stress_ratio``, ``f_post1``, ``f_dark``;
        - ``light-curve-etr`` (a flash after each step): Platt ``etr_alpha`` (e⁻/photon),
          ``etr_max``, ``etr_ik``, ``etr_beta`` and Eilers-Peeters ``etr_ep_alpha``,
          ``etr_ep_max``, ``etr_ep_ik``, fitted on ETR;
        - ``light-curve`` (pulses without flash): the same fits on the closure curve F̄/Fo - 1,
          named ``fcurve_alpha``, ``fcurve_max``, ``fcurve_ik``, ``fcurve_beta``,
          ``fcurve_ep_alpha``, ``fcurve_ep_max``, ``fcurve_ep_ik`` (not ETR).
    windows : dict of str to dict
        Each window's phase, time span (s), number of samples, statistic and value.
    flags : list of str
        Quality flags (see :mod:`leafprobe.fluorescence._flags`).
    light_curve : dict or None
        ``kind`` ``"etr"`` (per step PAR, Fs, Fm', ΦPSII, NPQ, response = ETR) or ``"closure"``
        (per pulse PAR, mean F, response F̄/Fo - 1), and the fits.
    light_curve_fits : dict
        Per light-curve model, its fit (parameters, AIC, failure flags).
    fo_prime_source : {"measured", "calculated"} or None
        Where ``fo_prime`` comes from: a ``fo_prime`` window of the protocol, or Oxborough-Baker.
    """

    protocol: str
    parameters: dict[str, float | None]
    windows: dict[str, dict]
    flags: list[str]
    light_curve: dict | None = None
    light_curve_fits: dict = field(default_factory=dict, repr=False)
    fo_prime_source: str | None = None

    def to_dict(self) -> dict:
        return {
            "protocol": self.protocol,
            "parameters": dict(self.parameters),
            "flags": list(self.flags),
            "windows": self.windows,
            "light_curve": self.light_curve,
            "fo_prime_source": self.fo_prime_source,
        }


def resolve_protocol(trace: Trace, protocol: FluorescenceProtocol | str | None = None) -> FluorescenceProtocol:
    """The protocol to analyse ``trace`` with: the argument, else the trace's embedded
    ``protocol_spec``, else the built-in protocol named by ``trace.protocol``.

    Raises
    ------
    ProtocolError
        No protocol can be found.
    """
    if protocol is not None:
        return load_protocol(protocol)
    spec = trace.metadata.get("protocol_spec")
    if isinstance(spec, dict):
        return FluorescenceProtocol.from_dict(spec, source="trace metadata 'protocol_spec'")
    if trace.protocol in builtin_protocols():
        return load_protocol(trace.protocol)
    raise ProtocolError(
        f"the trace does not say which protocol produced it (protocol {trace.protocol!r}); give one "
        f"({', '.join(builtin_protocols())} or a .toml file)"
    )


def _clean(v: float) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


def analyze_trace(trace: Trace, protocol: FluorescenceProtocol | str | None = None, *,
                  saturation_counts: float = SATURATION_COUNTS, min_signal_counts: float = 300.0,
                  light_curve_models: tuple[str, ...] = MODELS, absorptance: float = 0.84,
                  ambient_dark_max_umol: float = 5.0) -> TraceAnalysis:
    """Compute the fluorescence parameters of one raw trace.

    Parameters
    ----------
    trace : Trace
        The raw trace (counts).
    protocol : FluorescenceProtocol or str, optional
        The protocol; default: see :func:`resolve_protocol`.
    saturation_counts : float
        Detector ceiling; samples at or above it are clipped.
    min_signal_counts : float
        Below this flash peak (or trace maximum) the trace is flagged ``low_signal``.
    light_curve_models : tuple of str
        Models fitted to a light curve (``"platt"``, ``"eilers-peeters"``).
    absorptance : float
        Leaf absorptance of the ETR formula ETR = ΦPSII·PAR·absorptance·0.5 (0.84: Björkman &
        Demmig 1987).
    ambient_dark_max_umol : float
        A "dark" phase whose mean ambient PAR (the trace's ``ambient_par_umol`` series) exceeds
        this is flagged ``ambient_light:<phase>``, µmol m⁻² s⁻¹.

    Returns
    -------
    TraceAnalysis

    Raises
    ------
    TraceError
        NaN samples, a constant (all-zero) trace, or a trace too short for the protocol.
    ProtocolError
        No protocol given or embedded.

    Examples
    --------
    >>> import numpy as np
    >>> from leafprobe.fluorescence import load_protocol, analyze_trace
    >>> from leafprobe.sim.leaf_model import simulate_trace
    >>> from leafprobe.sim.physiology import sample_leaf_physiology
    >>> leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    >>> trace = simulate_trace(leaf, load_protocol("stress"), rng=np.random.default_rng(1))
    >>> res = analyze_trace(trace)
    >>> 0.80 < res.parameters["fv_fm"] < 0.85, res.flags
    (True, [])
    """
    proto = resolve_protocol(trace, protocol)
    phases = P.phase_indices(trace, proto)
    check_trace(trace, proto, phases)
    f = trace.fluorescence
    flags: list[str] = []
    clipped_mask = f >= saturation_counts
    if clipped_mask.any():
        flags.append("clipped")
    wins = P.default_windows(proto)
    values: dict[str, P.WindowValue] = {k: P.evaluate_window(k, w, trace, proto, phases) for k, w in wins.items()}
    unusable: set[str] = set()
    for name, wv in values.items():
        if wv.indices.size < 3:
            flags.append(f"few_samples:{name}")
            unusable.add(name)
        elif clipped_mask[wv.indices].any():
            flags.append(f"clipped:{name}")
            unusable.add(name)
    win = {k: (v.value if k not in unusable else math.nan) for k, v in values.items()}

    # Quality of flashes and dark windows.
    for k, ph in enumerate(proto.phases):
        idx = phases[k]
        if ph.kind != "flash" or idx.size < 10:
            continue
        tail = idx[int(math.floor(0.8 * idx.size)):]
        rise, se = rise_over(trace.time_s[tail], f[tail])
        level = float(np.mean(f[tail]))
        if np.isfinite(rise) and rise > 0.005 * level and rise > 3 * se and not clipped_mask[tail].any():
            flags.append(f"flash_not_saturating:{ph.name}")
    for name in ("fo", "f_dark"):
        wv = values.get(name)
        if wv is None or name in unusable:
            continue
        rise, se = rise_over(trace.time_s[wv.indices], f[wv.indices])
        if np.isfinite(rise) and abs(rise) > 0.03 * abs(wv.value) and abs(rise) > 3 * se:
            flags.append(f"drift:{name}")
    peaks = [win[k] for k in ("fm", "fm_prime") if k in win and np.isfinite(win[k])]
    if (max(peaks) if peaks else float(np.max(f))) < min_signal_counts:
        flags.append("low_signal")

    # Ambient light in the "dark" phases (the sensor's ambient channel, where the trace has it).
    amb = trace.extra.get("ambient_par_umol")
    if amb is not None:
        for k, ph in enumerate(proto.phases):
            if ph.kind == "dark" and phases[k].size and float(np.mean(amb[phases[k]])) > ambient_dark_max_umol:
                flags.append(f"ambient_light:{ph.name}")

    # Parameters the protocol defines.
    fo_prime_source = None
    g = lambda k: win.get(k, math.nan)  # noqa: E731
    par: dict[str, float] = {}
    for k in ("fo", "fm", "fs", "fm_prime", "f_post1", "f_dark", "fm_pp"):
        if k in wins:
            par[k] = g(k)
    if "fo" in wins and "fm" in wins:
        # Fv/Fm after the protocol's dark (25 s in `stress`): fm_dark_s says how long that was.
        par["fv_fm"] = P.fv_fm(g("fo"), g("fm"))
        par["fm_dark_s"] = _dark_before(proto, wins["fm"].phase)
    if "fs" in wins and "fm_prime" in wins:
        par["phi_psii"] = P.phi_psii(g("fs"), g("fm_prime"))
        par_umol = proto.phases[proto.phase_index(wins["fs"].phase)].actinic_umol
        par["par_umol"] = par_umol
        par["retr"] = par["phi_psii"] * par_umol
        par["etr"] = P.etr(par["phi_psii"], par_umol, absorptance)
        if np.isfinite(g("fs")) and np.isfinite(g("fm_prime")) and g("fm_prime") < g("fs"):
            flags.append("fm_prime_below_fs")
    if "fm" in wins and "fm_prime" in wins:
        par["npq"] = P.npq(g("fm"), g("fm_prime"))
        if "fo" in wins:
            measured = "fo_prime" in wins
            fop = g("fo_prime") if measured else P.fo_prime_calculated(g("fo"), g("fm"), g("fm_prime"))
            fo_prime_source = "measured" if measured else "calculated"
            par["fo_prime"] = fop
            par["fvp_fmp"] = P.fvp_fmp(fop, g("fm_prime"))
            if measured:  # NPQ(T) only from a measured Fo' (a calculated one makes it circular)
                par["npq_t"] = P.npq_t(g("fm_prime"), fop)
            par["qn"] = P.qn(g("fo"), g("fm"), fop, g("fm_prime"))
            if "fs" in wins:
                par["qp"] = P.qp(g("fs"), g("fm_prime"), fop)
                par["ql"] = P.ql(g("fs"), g("fm_prime"), fop)
                par["phi_no"] = P.phi_no(g("fo"), g("fm"), g("fs"), fop, g("fm_prime"))
                par["phi_npq"] = P.phi_npq(g("fo"), g("fm"), g("fs"), fop, g("fm_prime"))
        if "fm_pp" in wins:
            par["qi"] = P.npq(g("fm"), g("fm_pp"))
            par["qe"] = par["npq"] - par["qi"]
            if "f_dark" in wins:  # Fv''/Fm'' (PlantCV's Fv''/Fm''): Fo'' = F at the end of the dark
                par["fvpp_fmpp"] = P.fv_fm(g("f_dark"), g("fm_pp"))
    if "fm" in wins and "fm_prime" in wins and np.isfinite(par.get("npq", math.nan)):
        # Fm after a short dark in a leaf that was in the light is itself quenched (qE, qZ): NPQ
        # against it is underestimated. Evidence: Fv/Fm well below a dark-adapted leaf's 0.83
        # after a dark shorter than 15 min, or an Fm'' that recovers above Fm.
        short_dark = par.get("fm_dark_s", math.inf) < DARK_ADAPTED_S
        low = np.isfinite(par.get("fv_fm", math.nan)) and par["fv_fm"] < QUENCHED_FV_FM
        recovered = np.isfinite(par.get("fm_pp", math.nan)) and par["fm_pp"] > 1.02 * g("fm")
        if (short_dark and low) or recovered:
            flags.append("npq_quenched_fm")
    if all(k in wins for k in ("fo", "fm", "f_post1")) and len(_etr_steps(proto)) < 4:
        par["stress_ratio"] = stress_ratio(g("fo"), g("fm"), g("f_post1"))
    for name, (lo, hi) in PLAUSIBLE.items():
        v = par.get(name)
        if v is not None and np.isfinite(v) and not lo < v < hi:
            flags.append(f"implausible:{name}")
    parameters = {k: _clean(v) for k, v in par.items()}

    # Light curves.
    light_curve = None
    fits: dict = {}
    pulses = [k for k, ph in enumerate(proto.phases) if ph.kind == "pulse"]
    steps = _etr_steps(proto)
    if len(steps) >= 4:
        light_curve, fits = _etr_curve(trace, proto, phases, steps, g("fm"), absorptance, clipped_mask, flags,
                                       light_curve_models)
        parameters.update(_fit_outputs(fits, "etr"))
    elif pulses:
        light_curve, fits = _light_curve(trace, proto, phases, pulses, g("fo"), clipped_mask, flags,
                                         light_curve_models)
        parameters.update(_fit_outputs(fits, "fcurve"))
    return TraceAnalysis(
        protocol=proto.name,
        parameters=parameters,
        windows={k: v.to_dict() for k, v in values.items()},
        flags=sorted(set(flags), key=flags.index),
        light_curve=light_curve,
        light_curve_fits=fits,
        fo_prime_source=fo_prime_source,
    )


#: Dark time that counts as dark adaptation, s (15 min; reference §2).
DARK_ADAPTED_S = 900.0
#: Fv/Fm below which an Fm after a short dark is taken as quenched.
QUENCHED_FV_FM = 0.78


def _dark_before(proto: FluorescenceProtocol, phase_name: str) -> float:
    """Seconds of uninterrupted dark before phase ``phase_name``."""
    k = proto.phase_index(phase_name)
    total = 0.0
    while k > 0 and proto.phases[k - 1].kind == "dark":
        total += proto.phases[k - 1].duration_s
        k -= 1
    return total


def _fit_outputs(fits: dict, prefix: str) -> dict[str, float | None]:
    """Platt (``<prefix>_alpha, _max, _ik, _beta``) and Eilers-Peeters (``<prefix>_ep_alpha,
    _ep_max, _ep_ik``) results as flat parameters."""
    pl, ep = fits.get("platt"), fits.get("eilers-peeters")
    return {
        f"{prefix}_alpha": _clean(pl.alpha) if pl else None,
        f"{prefix}_max": _clean(pl.pmax) if pl else None,
        f"{prefix}_ik": _clean(pl.ik) if pl else None,
        f"{prefix}_beta": _clean(pl.beta) if pl else None,
        f"{prefix}_ep_alpha": _clean(ep.alpha) if ep else None,
        f"{prefix}_ep_max": _clean(ep.pmax) if ep else None,
        f"{prefix}_ep_ik": _clean(ep.ik) if ep else None,
    }


def _etr_steps(proto: FluorescenceProtocol) -> list[tuple[int, int]]:
    """(actinic phase, flash phase) pairs: each lit step ended by a saturating flash."""
    return [(k - 1, k) for k, ph in enumerate(proto.phases)
            if ph.kind == "flash" and k > 0 and proto.phases[k - 1].kind == "actinic"]


def _etr_curve(trace: Trace, proto: FluorescenceProtocol, phases: list, steps: list[tuple[int, int]], fm: float,
               absorptance: float, clipped_mask: np.ndarray, flags: list[str],
               models: tuple[str, ...]) -> tuple[dict, dict]:
    """Per step Fs (last 3 s, or last half, of the light), Fm' (flash peak), ΦPSII, ETR and NPQ;
    Platt and Eilers-Peeters fitted on ETR with the robust soft-L1 loss."""
    par_umol, fs_v, fmp_v, phi, etr, npq_v, used = [], [], [], [], [], [], []
    for ka, kf in steps:
        name = proto.phases[ka].name
        span = min(3.0, proto.phases[ka].duration_s / 2.0)
        ws = P.evaluate_window("fs", Window(phase=name, seconds=(-span, 0.0)), trace, proto, phases)
        wf = P.evaluate_window("fm_prime", Window(phase=proto.phases[kf].name, samples=(0, 10**9), stat="peak"),
                               trace, proto, phases)
        if ws.indices.size < 3 or wf.indices.size < 3:
            flags.append(f"few_samples:{name}")
            continue
        if clipped_mask[ws.indices].any() or clipped_mask[wf.indices].any():
            flags.append(f"clipped:{name}")
            continue
        y = float(P.phi_psii(ws.value, wf.value))
        par_umol.append(proto.phases[ka].actinic_umol)
        fs_v.append(ws.value)
        fmp_v.append(wf.value)
        phi.append(y)
        etr.append(float(P.etr(y, proto.phases[ka].actinic_umol, absorptance)))
        npq_v.append(float(P.npq(fm, wf.value)) if np.isfinite(fm) else math.nan)
        used.append(name)
    lc: dict[str, Any] = {
        "kind": "etr",
        "steps": used,
        "intensity_umol": par_umol,
        "fs": [round(v, 3) for v in fs_v],
        "fm_prime": [round(v, 3) for v in fmp_v],
        "phi_psii": [round(v, 5) for v in phi],
        "npq": [None if not np.isfinite(v) else round(v, 5) for v in npq_v],
        "response": [round(v, 4) for v in etr],
        "response_kind": f"ETR = phi_psii * PAR * {absorptance:g} * 0.5, umol e- m-2 s-1",
        "fits": {},
        "best": None,
    }
    fits = _fit_models(np.asarray(par_umol), np.asarray(etr), models, lc, flags, what="ETR light-curve",
                       loss="soft_l1")
    return lc, fits


def _light_curve(trace: Trace, proto: FluorescenceProtocol, phases: list, pulses: list[int], fo: float,
                 clipped_mask: np.ndarray, flags: list[str], models: tuple[str, ...]) -> tuple[dict, dict]:
    intensity, f_mean, used = [], [], []
    for k in pulses:
        idx = phases[k]
        name = proto.phases[k].name
        if idx.size == 0:
            continue
        if clipped_mask[idx].any():
            flags.append(f"clipped:{name}")
            continue
        intensity.append(proto.phases[k].actinic_umol)
        f_mean.append(float(np.mean(trace.fluorescence[idx])))
        used.append(name)
    lc: dict[str, Any] = {
        "kind": "closure",
        "pulses": used,
        "intensity_umol": intensity,
        "f_mean": [round(v, 3) for v in f_mean],
        "response": None,
        "response_kind": "f_mean / fo - 1 (PSII closure against the electron sinks; not ETR)",
        "fits": {},
        "best": None,
    }
    if not np.isfinite(fo) or fo <= 0:
        flags.append("light_curve_no_fo")
        return lc, {}
    y = np.asarray(f_mean) / fo - 1.0
    lc["response"] = [round(float(v), 5) for v in y]
    return lc, _fit_models(np.asarray(intensity), y, models, lc, flags, what="light-curve")


def _fit_models(x: np.ndarray, y: np.ndarray, models: tuple[str, ...] | list[str], lc: dict, flags: list[str], *, what: str,
                **fit_options: Any) -> dict:
    """Fit every light-curve model; record each fit in ``lc["fits"]`` and the lowest-AIC one as
    ``lc["best"]``; a model that cannot be fitted adds ``light_curve_fit_failed:<model>`` to ``flags``."""
    fits: dict = {}
    for model in models:
        try:
            fit = fit_light_curve(x, y, model=model, **fit_options)
        except InputDataError as err:
            logger.info("%s fit %s failed: %s", what, model, err)
            flags.append(f"light_curve_fit_failed:{model}")
            continue
        fits[model] = fit
        lc["fits"][model] = fit.to_dict()
    if fits:
        lc["best"] = min(fits, key=lambda m: fits[m].aic)
    return fits


def _measurement(filename: str, location_index: int, raw: bytes, md: TraceMetadata,
                 protocol: FluorescenceProtocol | None, *, source: str, **settings: float) -> dict[str, Any]:
    """One trace file's entry of ``analysis.json``: its parameters, or why it could not be analysed.

    ``protocol`` overrides the trace's own; ``settings`` are :func:`analyze_trace`'s thresholds.
    """
    entry: dict[str, Any] = {"file": filename, "leaf_id": md.leaf_id, "location_index": location_index,
                             "location": md.location, "gap_mm": md.gap_mm}
    try:
        trace = Trace.from_json(raw, source=source)
        if protocol is not None:
            proto = protocol
        elif "protocol_spec" in trace.metadata or trace.protocol in builtin_protocols():
            proto = resolve_protocol(trace)
        else:
            proto = resolve_protocol(trace, md.protocol)
        res = analyze_trace(trace, proto, **settings)
        entry.update(protocol=res.protocol, parameters=res.parameters, flags=res.flags,
                     windows=res.windows, fo_prime_source=res.fo_prime_source, error=None)
        if res.light_curve is not None:
            entry["light_curve"] = res.light_curve
    except (TraceError, ProtocolError) as err:
        logger.warning("%s: %s", filename, err)
        entry.update(protocol=md.protocol, parameters={}, flags=["error"], windows={}, error=str(err))
    return entry


# ------------------------------------------------------------------------------- stage runner
@stage("analyze")
def analyze(scan: Any, config: Config, *, progress: Callable[[int, int], None] | None = None) -> AnalyzeSummary:
    """The ``analyze`` stage: analyse every trace of ``measurements``, write ``analysis.json``.

    Parameters
    ----------
    scan : leafprobe.store.Scan
        The scan; it must hold a ``measurements`` fileset with trace files
        ``leaf<ID>_loc<K>`` (see ``docs/architecture.md``).
    config : leafprobe.config.Config
        The effective configuration; its ``[analyze]`` section is used.
    progress : callable(done, total), optional
        Called after each trace.

    Returns
    -------
    AnalyzeSummary
        Also printed by ``leafprobe analyze --json``.

    Raises
    ------
    FilesetMissingError
        No ``measurements`` fileset (run ``leafprobe probe`` first), or it holds no trace file.
    """
    params = config.analyze
    if not scan.has_fileset(MEASUREMENTS):
        raise FilesetMissingError(
            f"scan '{scan.id}' has no fileset '{MEASUREMENTS}'; run `leafprobe probe {scan.path}` first"
        )
    files = [fi for fi in scan.get_fileset(MEASUREMENTS).get_files()
             if MEASUREMENT_FILE_RE.match(fi.id) and fi.ext == "json"]
    if not files:
        raise FilesetMissingError(
            f"fileset '{MEASUREMENTS}' of scan '{scan.id}' holds no trace file (leaf<ID>_loc<K>.json); "
            f"run `leafprobe probe {scan.path}` first"
        )
    override = load_protocol(params.protocol) if params.protocol else None
    settings = {"saturation_counts": params.saturation_counts, "min_signal_counts": params.min_signal_counts,
                "absorptance": params.absorptance, "ambient_dark_max_umol": params.ambient_dark_max_umol}
    measurements: list[dict] = []
    for n, fi in enumerate(files, 1):
        location_index = int(MEASUREMENT_FILE_RE.match(fi.id).group("loc"))
        measurements.append(_measurement(fi.filename, location_index, fi.read_raw(), read_trace_metadata(fi),
                                         override, source=str(fi.path), **settings))
        if progress is not None:
            progress(n, len(files))
    leaves = aggregate_leaves(measurements)
    flag_unfinished_probes(scan, leaves)  # leaves whose probe did not finish (journal)
    plant = aggregate_plant(leaves, outlier_z=params.outlier_z)
    doc = {
        "schema": ANALYSIS_SCHEMA,
        "scan": scan.id,
        "params": params.model_dump(mode="json"),
        "measurements": measurements,
        "leaves": leaves,
        "plant": plant,
    }
    analysis = AnalysisFile.model_validate(jsonable(doc))
    with scan.write_fileset(ANALYSIS, metadata={"schema": ANALYSIS_SCHEMA, "params": params.model_dump(mode="json")}) as w:
        write_analysis(w, analysis)
    return AnalyzeSummary.of(analysis)

