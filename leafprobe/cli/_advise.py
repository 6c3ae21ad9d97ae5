"""``leafprobe advise``: where to mount leaf sensors, from a scan's measured stress map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from leafprobe.cli._app import JsonOption, app, emit_json
from leafprobe.fluorescence import export_rows
from leafprobe.sampling import placement_advice
from leafprobe.store import open_scan


def advice(scan: Any, n_devices: int, indicator: str = "stress_ratio") -> dict:
    """The placement advice for a scan as a JSON-ready dict (:func:`leafprobe.sampling.placement_advice`
    of its analysed measurements)."""
    return placement_advice(export_rows(scan), n_devices, indicator, scan.id)


@app.command("advise")
def advise_cmd(  # numpydoc ignore=PR01
    path: Annotated[Path, typer.Argument(help="An analysed scan (DB/SCAN_ID).")],
    devices: Annotated[int, typer.Option("--devices", help="Number of leaf-mounted sensors to place.")] = 3,
    json_: JsonOption = False,
) -> None:
    """Name the leaves (and the point on each) where N leaf-mounted sensors would best represent the
    plant's stress map (its mean and between-leaf spread), with the reason, from analysis.json."""
    doc = advice(open_scan(path), devices)
    if json_:
        emit_json(doc)
        return
    typer.echo(f"plant: {doc['measured_leaves']} leaves, {doc['indicator']} mean {doc['plant']['mean']:.3g}, "
               f"between-leaf sd {doc['plant']['between_leaf_sd']:.3g}")
    for lf in doc["leaves"]:
        where = "" if lf["point_mm"] is None else " at (" + ", ".join(f"{c:.1f}" for c in lf["point_mm"]) + ") mm"
        typer.echo(f"leaf {lf['leaf_id']} location {lf['location']}{where}: {lf['reason']}")
