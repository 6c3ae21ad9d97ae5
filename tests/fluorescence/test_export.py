"""`leafprobe export`: one CSV row per analysed measurement, every column with its unit."""

from __future__ import annotations

import csv
import json
from datetime import datetime

import numpy as np
import pytest
from typer.testing import CliRunner

from leafprobe.artifacts import Leaf, LeavesFile, write_leaves
from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.fluorescence import analyze, load_protocol
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sim.physiology import sample_leaf_physiology
from leafprobe.store import LEAVES, MEASUREMENTS, open_scan

EXPECTED = ["scan [-]", "leaf [-]", "location [-]", "x [mm]", "y [mm]", "z [mm]", "time [UTC ISO-8601]",
            "protocol [-]", "Fo [counts]", "Fm [counts]", "Fv/Fm [-]", "Fm dark [s]", "Fs [counts]",
            "Fm' [counts]", "PhiPSII [-]", "NPQ [-]", "qP [-]", "qL [-]", "ETR [umol e- m-2 s-1]",
            "PAR [umol m-2 s-1]", "Fo' [counts]", "Fo' source [-]", "Fm'' [counts]", "qE [-]", "qI [-]",
            "stress ratio [-]", "flags [-]"]
NUMERIC = ["x [mm]", "y [mm]", "z [mm]", "Fo [counts]", "Fm [counts]", "Fv/Fm [-]", "Fm dark [s]", "Fs [counts]",
           "Fm' [counts]", "PhiPSII [-]", "NPQ [-]", "qP [-]", "qL [-]", "ETR [umol e- m-2 s-1]",
           "PAR [umol m-2 s-1]", "Fo' [counts]", "stress ratio [-]"]
CENTROIDS = {0: [0.30, 0.35, -0.20], 1: [0.33, 0.36, -0.18]}


def _scan(path, protocols):
    scan = open_scan(path, create=True)
    rng = np.random.default_rng(5)
    events = []
    for leaf_id, history in ((0, "dark-acclimated"), (1, "high-light")):
        leaf = sample_leaf_physiology(history, rng)
        for k, name in enumerate(protocols):
            tr = simulate_trace(leaf, load_protocol(name), rng=rng)
            fid = f"leaf{leaf_id}_loc{k}"
            scan.append_file(MEASUREMENTS, fid, tr.to_json().encode(), "json", {
                "leaf_id": leaf_id, "location": k, "offset_m": [0.001 * k, -0.002, 0.0], "protocol": name})
            events.append({"time": f"2026-12-17T01:0{leaf_id}:{10 + k}.000+00:00", "session": "s", "leaf_id": leaf_id,
                           "step": "trace", "attempt": 1, "location": k, "file": fid})
    scan.append_file(MEASUREMENTS, "journal", "".join(json.dumps(e) + "\n" for e in events).encode(), "jsonl")
    with scan.write_fileset(LEAVES) as w:
        write_leaves(w, LeavesFile(leaves=[Leaf(id=i, centroid_m=c, normal=[0, 0, 1], area_m2=1e-3)
                                           for i, c in CENTROIDS.items()]))
    analyze(scan, Config())
    return scan


def test_export_csv_has_every_column_with_its_unit(tmp_path):
    _scan(tmp_path / "db" / "plant-1", ["stress", "stress-v2"])
    out = tmp_path / "out.csv"
    r = CliRunner().invoke(app, ["export", str(tmp_path / "db" / "plant-1"), "--format", "csv", "--out", str(out),
                                 "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.strip().splitlines()[-1])["rows"] == 4
    with open(out, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == EXPECTED
        rows = list(reader)
    assert len(rows) == 4
    for row in rows:
        assert row["scan [-]"] == "plant-1" and row["leaf [-]"] in ("0", "1") and row["location [-]"] in ("0", "1")
        assert row["protocol [-]"] in ("stress", "stress-v2")
        for col in NUMERIC:
            float(row[col])  # every one is a number for these protocols
        assert datetime.fromisoformat(row["time [UTC ISO-8601]"]).tzinfo is not None
        leaf, loc = int(row["leaf [-]"]), int(row["location [-]"])
        c = CENTROIDS[leaf]
        assert float(row["x [mm]"]) == pytest.approx(1000 * (c[0] + 0.001 * loc))
        assert float(row["y [mm]"]) == pytest.approx(1000 * (c[1] - 0.002))
        assert float(row["Fm dark [s]"]) == 25.0
        assert 0 < float(row["Fv/Fm [-]"]) < 0.9 and 0 < float(row["PhiPSII [-]"]) < 0.85
        assert float(row["ETR [umol e- m-2 s-1]"]) == pytest.approx(
            float(row["PhiPSII [-]"]) * float(row["PAR [umol m-2 s-1]"]) * 0.84 * 0.5, rel=1e-4)
        v2 = row["protocol [-]"] == "stress-v2"
        assert row["Fo' source [-]"] == ("measured" if v2 else "calculated")
        for col in ("Fm'' [counts]", "qE [-]", "qI [-]"):
            assert (row[col] != "") == v2
            if v2:
                float(row[col])
        assert ("npq_quenched_fm" in row["flags [-]"].split(";")) == (leaf == 1)


def test_export_a_whole_database_and_errors(tmp_path):
    _scan(tmp_path / "db" / "a", ["stress"])
    _scan(tmp_path / "db" / "b", ["stress-v2"])
    open_scan(tmp_path / "db" / "empty", create=True)
    runner = CliRunner()
    r = runner.invoke(app, ["export", str(tmp_path / "db")])
    assert r.exit_code == 0, r.output
    rows = list(csv.reader(r.stdout.splitlines()))
    assert rows[0] == EXPECTED and len(rows) == 1 + 4
    assert {row[0] for row in rows[1:]} == {"a", "b"}
    r = runner.invoke(app, ["export", str(tmp_path / "db" / "empty")])
    assert r.exit_code == 2 and "leafprobe analyze" in r.output
    r = runner.invoke(app, ["export", str(tmp_path / "db" / "a"), "--format", "xlsx"])
    assert r.exit_code == 2 and "csv" in r.output
