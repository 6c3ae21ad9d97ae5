"""``leafprobe advise``: where to mount leaf sensors, from a scan's measured stress map."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from leafprobe.cli._app import JsonOption, app, emit_json
from leafprobe.errors import InputDataError
from leafprobe.store import open_scan

#: Flags of a trace that did not measure the leaf (left out, as in the plant summary).
_REJECT = ("error", "low_signal")


def _leaf_maps(scan: Any, indicator: str) -> tuple[list[Any], list[list[float]], list[list[dict]]]:
    """Per leaf: id, the indicator per location, and the rows (location, position) of analysis.json."""
    from leafprobe.fluorescence import export_rows

    by_leaf: dict[Any, list[dict]] = {}
    for row in export_rows(scan):
        flags = (row.get("flags") or "").split(";")
        if any(f in _REJECT for f in flags):
            continue
        v = row.get(indicator)
        if v is None or not math.isfinite(float(v)):
            continue
        by_leaf.setdefault(row["leaf"], []).append(row)
    ids = sorted(by_leaf, key=lambda x: (isinstance(x, str), x))
    return ids, [[float(r[indicator]) for r in by_leaf[i]] for i in ids], [by_leaf[i] for i in ids]


def advice(scan: Any, n_devices: int, indicator: str = "stress_ratio") -> dict:
    """The placement advice for a scan as a JSON-ready dict (see :func:`leafprobe.sampling.advise_placement`)."""
    from leafprobe.sampling import advise_placement

    ids, values, rows = _leaf_maps(scan, indicator)
    if len(ids) < 2:
        raise InputDataError(f"scan '{scan.id}' has {len(ids)} analysed leaf with a {indicator}; advice needs at "
                             f"least two (run `leafprobe probe` and `leafprobe analyze` on more leaves)")
    p = advise_placement(values, n_devices)
    rank = {int(i): r for r, i in enumerate(sorted(range(len(ids)), key=lambda i: p.leaf_means[i]))}
    others = [int(j) for j in p.leaves]
    out = []
    for i, k in zip(p.leaves, p.locations):
        i, k = int(i), int(k)
        row = rows[i][k]
        pct = 100.0 * (rank[i] + 0.5) / len(ids)
        within = float(p.leaf_within_sd[i])
        mates = [str(ids[j]) for j in others if j != i]
        n_loc = len(values[i])
        spread_txt = (f"its {n_loc} locations differ by sd {within:.2g} (the plant's leaves by "
                      f"{p.plant_spread:.2g}), so this point stands for the leaf") if n_loc > 1 else "measured at one location"
        reason = (f"mean {indicator} {p.leaf_means[i]:.3g} sits at the plant's {pct:.0f}th percentile of "
                  f"{len(ids)} leaves; {spread_txt}")
        if mates:
            reason += f"; with leaf {', '.join(mates)} it reproduces the plant's mean and spread"
        point = [row.get(c) for c in ("x_mm", "y_mm", "z_mm")]
        out.append({"leaf_id": ids[i], "location": row.get("location"), "point_mm": None if None in point else point,
                    indicator: float(row[indicator]), "leaf_mean": float(p.leaf_means[i]),
                    "leaf_within_sd": within, "reason": reason})
    return {
        "scan": scan.id, "indicator": indicator, "devices": n_devices, "measured_leaves": len(ids),
        "plant": {"mean": p.plant_mean, "between_leaf_sd": p.plant_spread},
        "chosen": {"mean": p.chosen_mean, "between_leaf_sd": None if math.isnan(p.chosen_spread) else p.chosen_spread},
        "loss": p.loss, "leaves": out,
    }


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
