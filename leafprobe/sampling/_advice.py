"""The placement advice as a user reads it: leaves, points and reasons, from a scan's measured map.

:func:`placement_advice` takes one row per analysed measurement (the rows of
:func:`leafprobe.fluorescence.export_rows`-style dicts: ``leaf``, ``location``, ``flags``
(``;``-separated), ``x_mm``/``y_mm``/``z_mm`` and the indicator), runs
:func:`advise_placement` and explains each chosen leaf. Both ``leafprobe advise`` and the viewer
show this dict.
"""

from __future__ import annotations

import math
from typing import Any

from leafprobe.errors import InputDataError
from leafprobe.sampling._placement import advise_placement

__all__ = ["placement_advice", "REJECT_FLAGS"]

#: Flags of a trace that did not measure the leaf (left out, as in the plant summary).
REJECT_FLAGS = ("error", "low_signal")


def _leaf_maps(rows: list[dict[str, Any]], indicator: str) -> tuple[list[Any], list[list[float]], list[list[dict]]]:
    """Per leaf: id, the indicator per usable location, and those rows."""
    by_leaf: dict[Any, list[dict]] = {}
    for row in rows:
        flags = (row.get("flags") or "").split(";")
        if any(f in REJECT_FLAGS for f in flags):
            continue
        v = row.get(indicator)
        if v is None or not math.isfinite(float(v)):
            continue
        by_leaf.setdefault(row["leaf"], []).append(row)
    ids = sorted(by_leaf, key=lambda x: (isinstance(x, str), x))
    return ids, [[float(r[indicator]) for r in by_leaf[i]] for i in ids], [by_leaf[i] for i in ids]


def placement_advice(rows: list[dict[str, Any]], n_devices: int, indicator: str = "stress_ratio",
                     scan_id: str = "") -> dict[str, Any]:
    """Where ``n_devices`` leaf-mounted sensors best represent the plant, as a JSON-ready dict.

    Parameters
    ----------
    rows : list of dict
        One per analysed measurement (module docstring); flagged or non-finite ones are left out.
    n_devices : int
        Number of sensors, 1 .. the number of measured leaves.
    indicator : str
        The row key of the indicator.
    scan_id : str
        Named in the result and in the error.

    Returns
    -------
    dict
        ``scan``, ``indicator``, ``devices``, ``measured_leaves``, ``plant`` and ``chosen``
        (``mean``, ``between_leaf_sd``), ``loss`` and ``leaves``: per chosen leaf ``leaf_id``,
        ``location``, ``point_mm`` (world frame, millimetres, or None), its value, ``leaf_mean``,
        ``leaf_within_sd`` and ``reason``.

    Raises
    ------
    InputDataError
        Fewer than two measured leaves, or ``n_devices`` out of range.
    """
    ids, values, by_leaf = _leaf_maps(rows, indicator)
    if len(ids) < 2:
        raise InputDataError(f"scan '{scan_id}' has {len(ids)} analysed leaf with a {indicator}; advice needs at "
                             f"least two (run `leafprobe probe` and `leafprobe analyze` on more leaves)")
    p = advise_placement(values, n_devices)
    rank = {int(i): r for r, i in enumerate(sorted(range(len(ids)), key=lambda i: p.leaf_means[i]))}
    others = [int(j) for j in p.leaves]
    out = []
    for i, k in zip(p.leaves, p.locations):
        i, k = int(i), int(k)
        row = by_leaf[i][k]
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
        "scan": scan_id, "indicator": indicator, "devices": n_devices, "measured_leaves": len(ids),
        "plant": {"mean": p.plant_mean, "between_leaf_sd": p.plant_spread},
        "chosen": {"mean": p.chosen_mean, "between_leaf_sd": None if math.isnan(p.chosen_spread) else p.chosen_spread},
        "loss": p.loss, "leaves": out,
    }
