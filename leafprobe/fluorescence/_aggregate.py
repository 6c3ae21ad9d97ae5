"""Per-leaf and per-plant summaries of analysed measurements, with heterogeneity.

Per leaf (several locations, 5 by default): for each parameter the mean, standard deviation
(ddof = 1), coefficient of variation (std/|mean|), min, max, n and the values. Per plant: the
distribution of the stress ratio over all measurements, its heterogeneity (between-leaf CV of the
leaf means, mean within-leaf CV, and the share of variance between leaves), and the leaves that
stand out: with at least 3 leaves, a leaf whose mean stress ratio lies more than ``outlier_z``
robust standard deviations from the median of the leaf means (robust sd = 1.4826·MAD of the leaf
means, floored by the pooled within-leaf sd/√n so that identical leaves do not make a zero
denominator). A plant split into two equal groups has no outliers: its heterogeneity shows in
``between_leaf_cv`` and ``between_leaf_fraction``.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from leafprobe.errors import ArtifactError, StoreError
from leafprobe.artifacts import read_journal, unfinished_leaves

logger = logging.getLogger(__name__)

__all__ = ["aggregate_leaves", "aggregate_plant", "flag_unfinished_probes", "summary_stats", "PLANT_PARAMETERS",
           "UNFINISHED_FLAG"]

#: Flags that mean a trace did not measure a leaf (e.g. the sensor faced a stem or nothing): such
#: measurements are counted (``n_rejected``) but left out of the leaf's statistics.
REJECT_FLAGS = frozenset({"low_signal"})
#: Parameters summarised at plant level besides the stress ratio.
PLANT_PARAMETERS = ("fv_fm", "phi_psii", "npq", "qi", "etr", "etr_max", "fcurve_alpha", "fcurve_max")


def summary_stats(values: list[float]) -> dict[str, Any]:
    """Mean, std (ddof 1), cv, median, quartiles, min, max, n of finite values (None when empty)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": None, "std": None, "cv": None, "median": None, "q25": None, "q75": None,
                "min": None, "max": None}
    mean = float(v.mean())
    std = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {
        "n": int(v.size),
        "mean": mean,
        "std": std,
        "cv": std / abs(mean) if mean != 0 else None,
        "median": float(np.median(v)),
        "q25": float(np.quantile(v, 0.25)),
        "q75": float(np.quantile(v, 0.75)),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def aggregate_leaves(measurements: list[dict]) -> list[dict]:
    """Group analysed measurements by leaf.

    Parameters
    ----------
    measurements : list of dict
        Each with ``leaf_id``, ``location_index``, ``parameters`` (name to value or None),
        ``flags`` and ``error`` (None when analysed).

    Returns
    -------
    list of dict
        Sorted by leaf id: ``leaf_id``, ``n`` (analysed and kept), ``n_failed``, ``n_rejected``
        (analysed but flagged with one of :data:`REJECT_FLAGS`, left out of the statistics),
        ``locations``, ``parameters`` {name: stats + ``values``}, ``flags`` {flag: count}.
    """
    by_leaf: dict[Any, list[dict]] = {}
    for m in measurements:
        by_leaf.setdefault(m["leaf_id"], []).append(m)
    out = []
    for leaf_id in sorted(by_leaf, key=lambda x: (isinstance(x, str), x)):
        ms = by_leaf[leaf_id]
        analysed = [m for m in ms if not m.get("error")]
        ok = [m for m in analysed if not REJECT_FLAGS.intersection(m.get("flags", []))]
        names: list[str] = []
        for m in ok:
            names += [k for k in m["parameters"] if k not in names]
        params = {}
        for name in names:
            vals = [m["parameters"].get(name) for m in ok]
            st = summary_stats(vals)
            st["values"] = vals
            params[name] = st
        flags: dict[str, int] = {}
        for m in ms:
            for fl in m.get("flags", []):
                flags[fl] = flags.get(fl, 0) + 1
        out.append({
            "leaf_id": leaf_id,
            "n": len(ok),
            "n_failed": len(ms) - len(analysed),
            "n_rejected": len(analysed) - len(ok),
            "locations": [m.get("location_index") for m in ms],
            "parameters": params,
            "flags": flags,
        })
    return out


def aggregate_plant(leaves: list[dict], *, outlier_z: float = 2.5, parameter: str = "stress_ratio") -> dict:
    """Plant-level distribution and heterogeneity of the stress indicator.

    Parameters
    ----------
    leaves : list of dict
        From :func:`aggregate_leaves`.
    outlier_z : float
        Robust z threshold beyond which a leaf stands out.
    parameter : str
        The indicator (default ``stress_ratio``).

    Returns
    -------
    dict
        ``indicator``, ``n_leaves``, ``n_measurements``, ``distribution`` (stats over all
        measurements), ``heterogeneity`` {``between_leaf_cv``, ``within_leaf_cv``,
        ``between_leaf_fraction``}, ``outliers`` [{``leaf_id``, ``mean``, ``z``}], ``leaf_means``,
        ``parameters`` {name: stats of leaf means} for :data:`PLANT_PARAMETERS`.
    """
    all_vals: list[float] = []
    means, within_var, within_cv, ids, ns = [], [], [], [], []
    for lf in leaves:
        st = lf["parameters"].get(parameter)
        if not st or st["n"] == 0:
            continue
        all_vals += [v for v in st["values"] if v is not None]
        ids.append(lf["leaf_id"])
        means.append(st["mean"])
        ns.append(st["n"])
        within_var.append(st["std"] ** 2 if st["n"] > 1 else math.nan)
        if st["cv"] is not None and st["n"] > 1:
            within_cv.append(st["cv"])
    het: dict[str, float | None] = {"between_leaf_cv": None, "within_leaf_cv": None, "between_leaf_fraction": None}
    outliers = []
    if means:
        m = np.asarray(means)
        wv = np.asarray([v for v in within_var if math.isfinite(v)])
        pooled_within = float(wv.mean()) if wv.size else math.nan
        if m.size > 1:
            between = float(m.std(ddof=1))
            het["between_leaf_cv"] = between / abs(float(m.mean())) if m.mean() != 0 else None
            if math.isfinite(pooled_within):
                tot = between**2 + pooled_within
                het["between_leaf_fraction"] = between**2 / tot if tot > 0 else None
        if within_cv:
            het["within_leaf_cv"] = float(np.mean(within_cv))
        if m.size >= 3:
            med = float(np.median(m))
            mad = 1.4826 * float(np.median(np.abs(m - med)))
            for i, leaf_id in enumerate(ids):
                floor = math.sqrt(pooled_within / ns[i]) if math.isfinite(pooled_within) else 0.0
                sd = max(mad, floor, 1e-12)
                z = (m[i] - med) / sd
                if abs(z) > outlier_z:
                    outliers.append({"leaf_id": leaf_id, "mean": float(m[i]), "z": float(z)})
    plant_params = {}
    for name in PLANT_PARAMETERS:
        vals = [lf["parameters"][name]["mean"] for lf in leaves if name in lf["parameters"]]
        if vals:
            plant_params[name] = summary_stats(vals)
    return {
        "indicator": parameter,
        "n_leaves": len(leaves),
        "n_measurements": int(sum(lf["n"] for lf in leaves)),
        "distribution": summary_stats(all_vals),
        "heterogeneity": het,
        "outliers": outliers,
        "leaf_means": [{"leaf_id": i, "mean": float(v)} for i, v in zip(ids, means)],
        "parameters": plant_params,
    }


#: Flag ``analyze`` gives a leaf whose last probe visit started but did not finish.
UNFINISHED_FLAG = "probe_unfinished"


def flag_unfinished_probes(scan: Any, leaves: list[dict[str, Any]]) -> list[int]:
    """Flag, in place, analysed leaves whose probe did not finish (from the journal).

    Each leaf dict (``leaf_id``, ``flags`` {flag: count}) of an unfinished leaf gets
    ``flags[UNFINISHED_FLAG] = 1`` and ``probe_finished = False``; the others ``probe_finished =
    True``.

    Returns
    -------
    list of int
        The unfinished leaf ids (also those without an analysed trace).
    """
    try:
        unfinished = unfinished_leaves(read_journal(scan))
    except (StoreError, ArtifactError) as err:  # the flag is advice: a damaged journal must not stop the analysis
        logger.warning("%s; leaves whose probe did not finish are not flagged", err)
        unfinished = []
    for lf in leaves:
        done = lf.get("leaf_id") not in unfinished
        lf["probe_finished"] = done
        if not done:
            lf.setdefault("flags", {})[UNFINISHED_FLAG] = 1
    return unfinished
