"""The whole pipeline in one call: what ``leafprobe demo`` runs on the simulated robot.

scan -> reconstruct -> segment -> plan -> probe -> analyze, each stage through its own runner
(the same ones the sub-commands call), each reading what the previous wrote into the scan. On a
simulated scan the result is compared with the digital twin's truth: the leaves found against the
true leaves, and each measured leaf's stress ratio against its true physiological state.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable

from leafprobe.config import Config
from leafprobe.io import read_json
from leafprobe.store import ANALYSIS, GROUND_TRUTH, MEASUREMENTS, open_scan

logger = logging.getLogger(__name__)

__all__ = ["run_pipeline", "STAGES"]

#: The stages, in order.
STAGES = ("scan", "reconstruct", "segment", "plan", "probe", "analyze")

Progress = Callable[[str, int, int], None]


def run_pipeline(scan_path: str | Path, config: Config, *, plant: str = "pilea", seed: int = 0,
                 leaves: int | None = None, views: int | None = None,
                 progress: Progress | None = None) -> dict[str, Any]:
    """Run every stage on a new scan ``DB/SCAN_ID`` and summarise what the robot found.

    Parameters
    ----------
    scan_path : str or Path
        The new scan, ``DB/SCAN_ID`` (must not exist).
    config : Config
        The effective configuration (the default is the simulated rig).
    plant, seed, leaves, views
        The simulated plant and the number of views (see ``leafprobe scan``).
    progress : callable, optional
        ``progress(stage, done, total)``.

    Returns
    -------
    dict
        ``scan``, ``seconds`` per stage, each stage's summary, and ``leaves``: per measured leaf its
        ``stress_ratio``, ``fv_fm`` and, on a simulated scan, the true ``state``. When no leaf
        could be probed safely, ``analyze`` is None and ``leaves`` empty.
    """
    from leafprobe.acquisition import acquire_scan, run_probe
    from leafprobe.fluorescence import analyze
    from leafprobe.perception import evaluate, reconstruct, segment
    from leafprobe.planning import plan

    def tick(stage: str) -> Callable[..., None]:
        def update(*args: Any) -> None:
            if progress is not None and len(args) >= 2:
                progress(stage, int(args[-2]), int(args[-1]))
        return update

    seconds: dict[str, float] = {}
    out: dict[str, Any] = {"scan": str(scan_path)}

    def timed(stage: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        result = fn()
        seconds[stage] = round(time.perf_counter() - t0, 2)
        logger.info("%s done in %.1f s", stage, seconds[stage])
        return result

    out["scan_summary"] = timed("scan", lambda: acquire_scan(scan_path, config, plant=plant, seed=seed,
                                                           leaves=leaves, views=views, progress=tick("scan")))
    scan = open_scan(scan_path)
    out["reconstruct"] = timed("reconstruct", lambda: reconstruct(scan, config.reconstruct, config.rig,
                                                                  progress=tick("reconstruct")))
    out["segment"] = timed("segment", lambda: segment(scan, config.segment, progress=tick("segment")))
    if scan.has_fileset(GROUND_TRUTH):
        out["evaluate"] = evaluate(scan)
    plan_doc = timed("plan", lambda: plan(scan, config.plan, config.rig, plot=True, progress=tick("plan")))
    out["plan"] = {"targets": len(plan_doc["targets"]), "unreachable": plan_doc["unreachable"],
                   "path_length_m": plan_doc["path_length_m"], "estimated_seconds": plan_doc["estimated_seconds"]}
    out["probe"] = timed("probe", lambda: run_probe(scan_path, config, progress=tick("probe")))
    out["seconds"] = seconds
    if not out["probe"]["traces"]:
        logger.warning("no leaf could be probed safely (%d unreachable): nothing to analyse",
                       len(plan_doc["unreachable"]))
        out["analyze"] = None
        out["leaves"] = []
        return out
    out["analyze"] = timed("analyze", lambda: analyze(scan, config.analyze, progress=tick("analyze")))
    out["leaves"] = _leaf_table(scan)
    return out


def _leaf_table(scan: Any) -> list[dict[str, Any]]:
    """Per measured leaf: the analysis' means and, for a simulated scan, the true state."""
    analysis = read_json(scan.get_fileset(ANALYSIS).get_file("analysis"))
    probe_hits: dict[int, int] = {}
    truth: dict[int, str] = {}
    if scan.has_fileset(GROUND_TRUTH):
        truth = {int(leaf["id"]): leaf["physiology"]["state"]
                 for leaf in read_json(scan.get_fileset(GROUND_TRUTH).get_file("leaves"))}
        # which true leaf the simulated sensor faced, per found leaf (majority over locations)
        votes: dict[int, Counter] = {}
        for f in scan.get_fileset(MEASUREMENTS).get_files():
            lid = f.get_metadata("leaf_id")
            if lid is None or f.ext != "json":
                continue
            hit = json.loads(f.read_raw()).get("metadata", {}).get("sim_leaf_id")
            votes.setdefault(int(lid), Counter())[hit] += 1
        probe_hits = {lid: c.most_common(1)[0][0] for lid, c in votes.items()}
    rows = []
    for leaf in analysis.get("leaves", []):
        lid = int(leaf["leaf_id"])
        p = leaf.get("parameters", {})
        row = {"leaf_id": lid, "n": leaf.get("n"),
               "stress_ratio": (p.get("stress_ratio") or {}).get("mean"),
               "fv_fm": (p.get("fv_fm") or {}).get("mean"), "flags": leaf.get("flags", [])}
        true_leaf = probe_hits.get(lid)
        if truth:
            row["true_leaf"] = true_leaf
            row["state"] = truth.get(true_leaf) if true_leaf is not None else None
        rows.append(row)
    return rows
