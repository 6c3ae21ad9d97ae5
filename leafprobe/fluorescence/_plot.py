"""Plots of traces and light curves (matplotlib, imported only here, without pyplot state)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from leafprobe.fluorescence._analyze import TraceAnalysis
    from leafprobe.fluorescence._trace import Trace

__all__ = ["plot_traces", "plot_light_curve", "save_figure"]

_WINDOW_COLOURS = {"fo": "tab:blue", "fm": "tab:red", "f_post1": "tab:purple", "fs": "tab:green",
                   "fm_prime": "tab:orange", "f_dark": "tab:gray"}


def plot_traces(traces: Sequence["Trace"], analyses: Sequence["TraceAnalysis | None"] | None = None, *,
                labels: Sequence[str] | None = None, normalise: bool = False, title: str = "") -> "Figure":
    """Fluorescence against time, with the analysis windows shaded and the actinic light below.

    Parameters
    ----------
    traces : sequence of Trace
    analyses : sequence of TraceAnalysis or None, optional
        Windows to mark (same order as ``traces``).
    labels : sequence of str, optional
        Legend labels.
    normalise : bool
        Divide each trace by its ``fm`` window (or its maximum) to compare shapes.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 6), layout="constrained")
    ax, ax_l = fig.subplots(2, 1, sharex=True, height_ratios=[4, 1])
    analyses = list(analyses) if analyses is not None else [None] * len(traces)
    for i, tr in enumerate(traces):
        res = analyses[i] if i < len(analyses) else None
        scale = 1.0
        if normalise:
            fm = (res.parameters.get("fm") if res is not None else None) or float(np.max(tr.fluorescence))
            scale = 1.0 / fm
        label = labels[i] if labels is not None else f"trace {i}"
        line, = ax.plot(tr.time_s, tr.fluorescence * scale, lw=0.8, label=label)
        if res is not None:
            for name, w in res.windows.items():
                if w.get("value") is None or w.get("start_s") is None:
                    continue
                ax.hlines(w["value"] * scale, w["start_s"], max(w["stop_s"], w["start_s"] + 0.3),
                          colors=_WINDOW_COLOURS.get(name, "k"), lw=2.5)
                if i == 0:
                    ax.text(w["stop_s"] + 0.5, w["value"] * scale, name, fontsize=7,
                            color=_WINDOW_COLOURS.get(name, "k"), va="center")
    ax.set_ylabel("F / Fm" if normalise else "fluorescence (counts)")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    tr0 = traces[0]
    ax_l.step(tr0.time_s, tr0.actinic_umol, where="post", color="goldenrod")
    ax_l.set_yscale("symlog", linthresh=10)
    ax_l.set_ylabel("actinic\n(µmol m⁻² s⁻¹)")
    ax_l.set_xlabel("time (s)")
    return fig


def plot_light_curve(analysis: "TraceAnalysis", *, title: str = "") -> "Figure":
    """Light-response points (F̄/Fo - 1 against intensity) and the fitted models.

    Parameters
    ----------
    analysis : TraceAnalysis
        A light-curve trace's analysis.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        The analysis holds no light curve.
    """
    from matplotlib.figure import Figure

    lc = analysis.light_curve
    if not lc or lc.get("response") is None:
        raise ValueError("this analysis has no light curve (protocol without pulses or without Fo)")
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    x = np.asarray(lc["intensity_umol"], dtype=float)
    y = np.asarray(lc["response"], dtype=float)
    ax.plot(x, y, "ko", label="mean F per pulse")
    xx = np.geomspace(min(10.0, x.min() / 2), x.max() * 1.2, 300)
    for model, fit in analysis.light_curve_fits.items():
        ax.plot(xx, fit.predict(xx), label=(f"{model}: α={fit.alpha:.3g}±{fit.se.get('alpha', np.nan):.2g}, "
                                            f"max={fit.pmax:.3g}±{fit.se.get('pmax', np.nan):.2g}, "
                                            f"Ik={fit.ik:.0f}, R²={fit.r2:.4f}"))
    ax.set_xscale("log")
    ax.set_xlabel("pulse intensity (µmol m⁻² s⁻¹, log scale)")
    ax.set_ylabel("F̄ / Fo − 1")
    ax.legend(fontsize=8, loc="lower right")
    if title:
        ax.set_title(title)
    return fig


def save_figure(fig: "Figure", path: str | Path, *, dpi: int = 110) -> Path:
    """Write a figure as PNG (creating the folder).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        PNG file written.
    dpi : int
        Resolution, dots per inch.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
