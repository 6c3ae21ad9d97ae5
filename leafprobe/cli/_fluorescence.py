"""``leafprobe analyze`` and ``leafprobe trace simulate|analyze``: fluorescence analysis."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config, new_typer, progress_bar
from leafprobe.errors import ConfigError
from leafprobe.store import open_scan

trace_app = new_typer("Simulate or analyse one fluorescence trace file.")
app.add_typer(trace_app, name="trace")

ProtocolOpt = Annotated[
    Optional[str],
    typer.Option("--protocol", help="Protocol: built-in name (stress, light-curve) or a TOML file."),
]


@app.command("analyze")
def analyze_cmd(scan: ScanArg, config: ConfigOption = None, json_: JsonOption = False) -> None:  # numpydoc ignore=PR01
    """Analyse every trace of the scan's measurements; write analysis.json (fileset analysis)."""
    from leafprobe.fluorescence import analyze

    cfg = get_config(config)
    sc = open_scan(scan)
    with progress_bar("analyze", enabled=not json_) as progress:
        summary = analyze(sc, cfg, progress=progress)
    if json_:
        emit_json(summary.model_dump(mode="json"))
        return
    dist = summary.plant.distribution
    typer.echo(f"{summary.measurements} traces ({summary.failed} failed), "
               f"{len(summary.leaves)} leaves -> {sc.path / 'analysis' / 'analysis.json'}")
    for lf in summary.leaves:
        typer.echo(f"  leaf {lf.leaf_id}: n={lf.n} stress_ratio={_fmt(lf.stress_ratio)}")
    typer.echo(f"plant stress_ratio mean={_fmt(dist.mean)} cv={_fmt(dist.cv)}; "
               f"outliers: {[o.leaf_id for o in summary.plant.outliers]}")


@trace_app.command("simulate")
def simulate_cmd(  # numpydoc ignore=PR01
    out: Annotated[Path, typer.Option("--out", help="Output file (.json leafprobe trace, .csv, or --format ambit).")],
    state: Annotated[str, typer.Option("--state", help="Light history: dark-acclimated, moderate-light, high-light, high-light-recovery or shade.")] = "dark-acclimated",
    protocol: ProtocolOpt = "stress",
    seed: Annotated[int, typer.Option("--seed", help="Random seed (leaf and noise).")] = 0,
    gap_mm: Annotated[float, typer.Option("--gap-mm", help="Sensor-to-leaf gap, mm (0-5).")] = 2.0,
    angle_deg: Annotated[float, typer.Option("--angle-deg", help="Angle to the leaf normal, degrees.")] = 0.0,
    noise: Annotated[float, typer.Option("--noise", help="Noise multiplier (0 = noise-free).")] = 1.0,
    ambient_umol: Annotated[float, typer.Option("--ambient-umol", help="Ambient light at the leaf in every phase, umol m-2 s-1.")] = 0.0,
    fmt: Annotated[str, typer.Option("--format", help="json (leafprobe.trace/1), csv or ambit (ambit.trace/3).")] = "",
    json_: JsonOption = False,
) -> None:
    """Write a simulated raw trace (same format as a measured one)."""
    import numpy as np

    from leafprobe.fluorescence import load_protocol

    from leafprobe.sim.leaf_model import simulate_trace
    from leafprobe.sim.leaf_model import true_parameters
    from leafprobe.sim.physiology import STATES, sample_leaf_physiology

    if state not in STATES and state != "light-stressed":
        raise ConfigError(f"--state {state!r} is not one of {list(STATES)}")
    if not 0 <= gap_mm <= 10:
        raise ConfigError(f"--gap-mm {gap_mm} is outside 0-10 mm")
    if not 0 <= ambient_umol <= 3000:
        raise ConfigError(f"--ambient-umol {ambient_umol} is outside 0-3000 umol m-2 s-1")
    fmt = fmt or ("csv" if out.suffix.lower() == ".csv" else "json")
    if fmt not in ("json", "csv", "ambit"):
        raise ConfigError(f"--format {fmt!r} is not one of json, csv, ambit")
    proto = load_protocol(protocol or "stress")
    rng = np.random.default_rng(seed)
    leaf = sample_leaf_physiology(state, rng)
    trace = simulate_trace(leaf, proto, gap_m=gap_mm / 1000.0, angle_rad=math.radians(angle_deg), rng=rng,
                           noise=noise, ambient_umol=ambient_umol)
    trace = trace.with_metadata(seed=seed, physiology=leaf)
    if fmt == "json":
        text = trace.to_json()
    elif fmt == "csv":
        text = trace.to_csv()
    else:
        text = json.dumps(trace.to_ambit_dict())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    truth = true_parameters(leaf, proto)
    summary = {"out": str(out), "format": fmt, "protocol": proto.name, "state": state, "seed": seed,
               "samples": len(trace), "duration_s": float(trace.time_s[-1]), "truth": truth}
    if json_:
        emit_json(summary)
    else:
        typer.echo(f"wrote {len(trace)} samples ({proto.name}, {state}) to {out}")


@trace_app.command("analyze")
def analyze_trace_cmd(  # numpydoc ignore=PR01
    file: Annotated[Path, typer.Argument(help="Trace file: leafprobe JSON, ambit.trace/3 JSON, MultispeQ JSON or CSV.")],
    protocol: ProtocolOpt = None,
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Also save a PNG plot of the trace.")] = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:
    """Print the fluorescence parameters of one trace (fv_fm, phi_psii, npq, stress_ratio, ...) and flags."""
    from leafprobe.fluorescence import analyze_trace, load_protocol, read_trace

    cfg = get_config(config).analyze
    proto = load_protocol(protocol) if protocol else None
    trace = read_trace(file, protocol=proto)
    res = analyze_trace(trace, proto, saturation_counts=cfg.saturation_counts,
                        min_signal_counts=cfg.min_signal_counts, absorptance=cfg.absorptance,
                        ambient_dark_max_umol=cfg.ambient_dark_max_umol)
    if plot is not None:
        from leafprobe.fluorescence import plot_light_curve, plot_traces, save_figure

        save_figure(plot_traces([trace], [res], labels=[file.name], title=f"{file.name} ({res.protocol})"), plot)
        if res.light_curve and res.light_curve.get("response") is not None:
            save_figure(plot_light_curve(res, title=file.name), plot.with_name(plot.stem + "_light_curve.png"))
    if json_:
        emit_json({"file": str(file), "protocol": res.protocol, **res.parameters, "flags": res.flags,
                   "windows": res.windows, "light_curve": res.light_curve})
        return
    typer.echo(f"{file} ({res.protocol})")
    for k, v in res.parameters.items():
        typer.echo(f"  {k:<13} {_fmt(v)}")
    typer.echo(f"  flags         {', '.join(res.flags) or '-'}")


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"
