"""``leafprobe scan``: acquire the views of a scan on the configured rig (simulated by default)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config, progress_bar


@app.command("scan")
def scan(
    scan: ScanArg,
    plant: Annotated[Optional[str], typer.Option(
        "--plant", help="Plant of the digital twin: pilea, chenopodium, rosette or seedling (simulated camera only; default pilea).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated plant and sensor noise.")] = 0,
    leaves: Annotated[Optional[int], typer.Option(
        "--leaves", help="Leaf count of the simulated plant (default 9 for pilea, 11 for chenopodium, 14 for rosette, 6 for seedling).")] = None,
    views: Annotated[Optional[int], typer.Option(
        "--views", help="Total number of views, shared between the rings (default: the configured scan path, 80).")] = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Take the views around the plant (rings of views, gimbal aimed at the plant) into DB/SCAN_ID."""
    from leafprobe.acquisition import acquire_scan

    cfg = get_config(config)
    with progress_bar("scan", enabled=not json_) as progress:
        out = acquire_scan(scan, cfg, plant=plant, seed=seed, leaves=leaves, views=views, progress=progress)
    if out.replaced_unfinished:
        typer.echo(f"note: replaced the unfinished scan '{scan.name}' left by an interrupted `leafprobe scan`", err=True)
    if json_:
        emit_json(out.model_dump(mode="json", exclude_none=True))
    else:
        what = f"{out.plant} seed {out.seed}, {out.leaves} leaves, " if out.simulated else ""
        typer.echo(f"scanned {out.scan}: {what}{out.views} views in {out.seconds:.1f} s")
