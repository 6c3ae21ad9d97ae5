"""``leafprobe segment`` and ``leafprobe evaluate``: find the leaves, score them against the truth."""

from __future__ import annotations

from typing import Annotated

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config, progress_bar
from leafprobe.store import open_scan


@app.command("segment")
def segment_cmd(scan: ScanArg, config: ConfigOption = None, json_: JsonOption = False) -> None:  # numpydoc ignore=PR01
    """Find the leaves in a reconstructed scan: writes fileset 'leaves' (leaves.json, segmented.ply)."""
    from leafprobe.perception import segment

    cfg = get_config(config)
    s = open_scan(scan)
    with progress_bar("segment", enabled=not json_) as tick:
        summary = segment(s, cfg, progress=tick)
    if json_:
        emit_json({"scan": str(s.path), **summary.model_dump(mode="json")})
        return
    from leafprobe.artifacts import read_leaves

    leaves = read_leaves(s).leaves
    typer.echo(f"{summary.leaves} leaves in {summary.points} points ({summary.seconds:.1f} s)")
    for w in summary.warnings:
        typer.echo(f"warning: {w}", err=True)
    for leaf in leaves:
        c = [round(v * 1000, 1) for v in leaf.centroid_m]
        n = [round(v, 3) for v in leaf.normal]
        typer.echo(f"  leaf {leaf.id:2d}: centroid {c} mm, normal {n}, area {leaf.area_m2 * 1e4:.1f} cm2"
                   f"{', ' + ', '.join(leaf.flags) if leaf.flags else ''}")


@app.command("evaluate")
def evaluate_cmd(
    scan: ScanArg,
    min_area_cm2: Annotated[float, typer.Option("--min-area-cm2", help="True leaves below this area (cm2) do not count against recall.")] = 4.0,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Score a segmented simulated scan against its ground truth (Hungarian match within 15 mm)."""
    from leafprobe.perception import EVALUATION_KEYS, evaluate

    result = evaluate(open_scan(scan), min_area_cm2=min_area_cm2)
    out = {k: result[k] for k in EVALUATION_KEYS}
    if json_:
        emit_json(out)
        return
    for k in EVALUATION_KEYS:
        v = out[k]
        typer.echo(f"{k:26s} {v:.3f}" if isinstance(v, float) else f"{k:26s} {v}")
