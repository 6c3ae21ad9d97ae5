"""Chlorophyll fluorescence: protocols, traces, parameters, light curves, stress indicator.

Public API (implementations in private modules):

- protocols as data: :class:`FluorescenceProtocol` (:class:`Phase`, :class:`Window`),
  :func:`load_protocol` (built-ins ``stress`` and ``light-curve``, or a user TOML file);
- traces: :class:`Trace` (leafprobe JSON, ``ambit.trace/3``, CSV, MultispeQ), :func:`read_trace`,
  :func:`parse_trace`;
- the CSV export (:func:`export_rows`, :func:`write_csv`) and plots (:func:`plot_traces`,
  :func:`plot_light_curve`, :func:`save_figure`; matplotlib imported when a plot is drawn);
- analysis: :func:`analyze_trace` → :class:`TraceAnalysis` (Fo, Fm, Fv/Fm, Fs, Fm', ΦPSII, NPQ,
  NPQ(T), qP, qL, stress ratio, light-curve fits, flags); :func:`fit_light_curve`;
  :func:`stress_ratio`;
- the stage runner :func:`analyze` (``leafprobe analyze DB/SCAN_ID``).

The formulas of the standard parameters are in :mod:`leafprobe.fluorescence._parameters`
(``fv_fm``, ``phi_psii``, ``npq``, ...), importable from here as :data:`formulas`. Simulated
traces (the Kitajima-Butler leaf and the sensor model) come from the twin's side,
:func:`leafprobe.sim.leaf_model.simulate_trace`: this package analyses traces, whatever made them.
"""

from leafprobe.fluorescence import _parameters as formulas
from leafprobe.fluorescence._protocols import (DEFAULT_TICK_FACTOR, FluorescenceProtocol, Phase, Window,
                                               builtin_protocols, load_protocol)
from leafprobe.fluorescence._trace import SATURATION_COUNTS, Trace, parse_trace, read_trace
from leafprobe.fluorescence._light_curve import LightCurveFit, fit_light_curve
from leafprobe.fluorescence._stress import stress_ratio
from leafprobe.fluorescence._analyze import TraceAnalysis, analyze, analyze_trace
from leafprobe.fluorescence._export import export_rows, write_csv
from leafprobe.fluorescence._plot import plot_light_curve, plot_traces, save_figure

__all__ = [
    "FluorescenceProtocol",
    "Phase",
    "Window",
    "load_protocol",
    "builtin_protocols",
    "DEFAULT_TICK_FACTOR",
    "Trace",
    "read_trace",
    "parse_trace",
    "SATURATION_COUNTS",
    "analyze_trace",
    "TraceAnalysis",
    "fit_light_curve",
    "LightCurveFit",
    "stress_ratio",
    "analyze",
    "formulas",
    "export_rows",
    "write_csv",
    "plot_traces",
    "plot_light_curve",
    "save_figure",
]
