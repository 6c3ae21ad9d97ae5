"""``leafprobe segment`` / ``leafprobe evaluate`` through CliRunner on the simulated pilea scan."""

from __future__ import annotations

import json
import shutil

from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.artifacts import read_leaves
from leafprobe.io import read_point_cloud
from leafprobe.store import open_scan

EVAL_KEYS = ["leaves_true", "leaves_found", "matched", "precision", "recall", "f1",
             "centroid_error_mm_median", "centroid_error_mm_max", "normal_error_deg_median",
             "normal_error_deg_max"]


def test_segment_then_evaluate(sim_reconstructed_scan, tmp_path):
    db = tmp_path / "db"
    db.mkdir()
    (db / "romidb").touch()
    path = db / sim_reconstructed_scan.name
    shutil.copytree(sim_reconstructed_scan, path)
    runner = CliRunner()
    r = runner.invoke(app, ["segment", str(path), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    scan = open_scan(path)
    leaves = read_leaves(scan).leaves
    assert out["leaves"] == len(leaves) >= 8
    seg = read_point_cloud(scan.get_fileset("leaves").get_file("segmented"))
    assert len(seg["label"]) == out["points"]

    r = runner.invoke(app, ["evaluate", str(path), "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout.strip().splitlines()[-1])
    assert list(ev) == EVAL_KEYS
    assert ev["f1"] >= 0.9 and ev["centroid_error_mm_median"] <= 3.0 and ev["normal_error_deg_median"] <= 8.0
    r = runner.invoke(app, ["evaluate", str(path), "--min-area-cm2", "0"])
    assert r.exit_code == 0 and "leaves_true" in r.stdout


def test_errors_are_one_line(sim_scan, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["segment", str(sim_scan)])  # scanned, not reconstructed
    assert r.exit_code == 2 and "run `leafprobe reconstruct" in r.output
    r = runner.invoke(app, ["evaluate", str(sim_scan), "--min-area-cm2", "-1"])
    assert r.exit_code == 2 and "min-area-cm2" in r.output
    r = runner.invoke(app, ["evaluate", str(sim_scan)])
    assert r.exit_code == 2 and "no fileset 'leaves'" in r.output
