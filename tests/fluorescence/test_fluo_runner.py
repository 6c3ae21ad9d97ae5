"""The analyze stage runner on a scan with a measurements fileset."""

from __future__ import annotations

import json

import pytest

from leafprobe.artifacts import JournalEvent, journal_line, read_analysis
from leafprobe.config import Config
from leafprobe.errors import FilesetMissingError
from leafprobe.fluorescence import analyze
from leafprobe.store import MEASUREMENTS, open_scan

LOCS = [(0.0, 0.0), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]


#: A complete journal line: leaf 0's visit is done.
_DONE = journal_line(JournalEvent(time="2026-12-17T00:00:00.000+00:00", session="s", leaf_id=0, step="done", attempt=1))

def _add(scan, leaf_id, k, trace, loc):
    md = {"leaf_id": leaf_id, "location": list(loc), "protocol": trace.protocol,
          "gap_mm": trace.metadata["gap_mm"]}
    scan.append_file(MEASUREMENTS, f"leaf{leaf_id}_loc{k}", trace.to_json().encode(), "json", metadata=md)


@pytest.fixture(scope="module")
def measured_scan(tmp_path_factory, paper_experiment):
    """Leaf 0 dark-acclimated, leaf 1 high-light (5 locations each), leaves 2-3 dark-acclimated
    copies of leaf 0, one corrupt trace, one photo and a journal (ignored)."""
    scan = open_scan(tmp_path_factory.mktemp("db") / "plant-1", create=True)
    dark, light = paper_experiment["dark-acclimated"][1], paper_experiment["high-light"][1]
    for k, (tr, loc) in enumerate(zip(dark, LOCS)):
        _add(scan, 0, k, tr, loc)
        _add(scan, 2, k, tr, loc)
        _add(scan, 3, k, tr, loc)
    for k, (tr, loc) in enumerate(zip(light, LOCS)):
        _add(scan, 1, k, tr, loc)
    bad = dark[0].to_dict()
    bad["fluorescence"] = [0] * len(bad["fluorescence"])
    scan.append_file(MEASUREMENTS, "leaf3_loc5", json.dumps(bad).encode(), "json",
                     metadata={"leaf_id": 3, "location": [0, 0]})
    scan.append_file(MEASUREMENTS, "leaf0_photo", b"\xff\xd8", "jpg")
    scan.append_file(MEASUREMENTS, "journal", _DONE, "jsonl")
    return scan


def test_analyze_writes_per_measurement_leaf_and_plant(measured_scan):
    summary = analyze(measured_scan, Config())
    assert summary.measurements == 21 and summary.failed == 1
    doc = read_analysis(measured_scan).model_dump(by_alias=True)
    assert doc["schema"] == "leafprobe.analysis/1"
    assert len(doc["measurements"]) == 21
    failed = [m for m in doc["measurements"] if m["error"]]
    assert len(failed) == 1 and "all zero" in failed[0]["error"] and failed[0]["flags"] == ["error"]
    leaves = {lf["leaf_id"]: lf for lf in doc["leaves"]}
    assert set(leaves) == {0, 1, 2, 3}
    assert leaves[0]["n"] == 5 and leaves[3]["n"] == 5 and leaves[3]["n_failed"] == 1
    sr0, sr1 = leaves[0]["parameters"]["stress_ratio"], leaves[1]["parameters"]["stress_ratio"]
    assert sr1["mean"] > sr0["mean"] and sr1["min"] > sr0["max"]
    assert 0 < sr0["cv"] < 0.1
    plant = doc["plant"]
    assert plant["n_leaves"] == 4 and plant["distribution"]["n"] == 20
    # the high-light leaf stands out among three dark-acclimated ones
    assert [o["leaf_id"] for o in plant["outliers"]] == [1]
    het = plant["heterogeneity"]
    assert het["between_leaf_fraction"] > 0.9 and het["within_leaf_cv"] < 0.05
    assert {"fv_fm", "npq", "phi_psii"} <= set(plant["parameters"])
    # no dictionary codes: they added nothing to the scalars (benchmarks/bench_histories.py)
    assert "dictionary" not in doc and not any("codes" in m for m in doc["measurements"])


def test_analyze_needs_measurements(tmp_path):
    scan = open_scan(tmp_path / "db" / "empty", create=True)
    with pytest.raises(FilesetMissingError, match="run `leafprobe probe"):
        analyze(scan, Config())
    scan.append_file(MEASUREMENTS, "journal", _DONE, "jsonl")
    with pytest.raises(FilesetMissingError, match="holds no trace file"):
        analyze(scan, Config())


def test_outliers_and_heterogeneity_on_hand_made_leaves():
    from leafprobe.fluorescence._aggregate import aggregate_leaves, aggregate_plant

    def meas(leaf, values):
        return [{"leaf_id": leaf, "location_index": k, "parameters": {"stress_ratio": v}, "flags": [], "error": None}
                for k, v in enumerate(values)]

    base = [0.20, 0.21, 0.19, 0.20, 0.20]
    ms = meas(0, base) + meas(1, base) + meas(2, base) + meas(3, [0.40, 0.41, 0.39, 0.40, 0.40])
    plant = aggregate_plant(aggregate_leaves(ms))
    assert [o["leaf_id"] for o in plant["outliers"]] == [3]
    assert plant["distribution"]["n"] == 20
    # two equal groups: heterogeneous, but no single leaf stands out
    two = meas(0, base) + meas(1, base) + meas(2, [0.40] * 5) + meas(3, [0.41] * 5)
    plant = aggregate_plant(aggregate_leaves(two))
    assert plant["outliers"] == [] and plant["heterogeneity"]["between_leaf_cv"] > 0.3
