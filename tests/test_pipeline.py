"""`leafprobe demo`: the whole pipeline on the twin, and whether it finds the stressed leaves."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.pipeline import STAGE_NAMES as STAGES

#: Half-resolution camera and 40 views so that the whole pipeline runs in well under a minute.
FAST = """
[rig.intrinsics]
width = 820
height = 616
fx = 650.0
fy = 650.0
cx = 409.75
cy = 307.75
[probe]
locations = 2
settle_s = 0
"""


def test_demo_runs_every_stage_and_separates_stressed_leaves(tmp_path):
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    r = CliRunner().invoke(app, ["demo", str(tmp_path / "db"), "--seed", "3", "--views", "40",
                                 "--scan-id", "demo", "--config", str(cfg), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(out["seconds"]) == set(STAGES)
    assert out["evaluate"]["recall"] >= 0.8, out["evaluate"]
    rows = out["leaves"]
    # every found leaf is measured, refused by the planner with a reason, or skipped at the leaf
    # with a flag (the stereo check found no leaf where it should be)
    flagged = out["probe"]["flagged"]
    assert len(rows) + len(out["plan"]["unreachable"]) + len(flagged) == out["evaluate"]["leaves_found"]
    assert all(u["reason"] for u in out["plan"]["unreachable"])
    assert set(flagged.values()) <= {"no_leaf_at_target", "leaf_moved"}
    assert len(out["probe"]["measured"]) == len(out["plan"]["targets"]) - len(flagged)
    # none off the leaf: every trace faced one true leaf at a true gap of 1-6 mm
    scan_dir = tmp_path / "db" / "demo"
    by_leaf = {}
    for f in sorted((scan_dir / "measurements").glob("leaf*_loc*.json")):
        meta = json.loads(f.read_text())["metadata"]
        by_leaf.setdefault(f.name.split("_")[0], []).append(meta)
    assert len(by_leaf) == len(out["probe"]["measured"])
    for leaf, metas in by_leaf.items():
        hit = {m["sim_leaf_id"] for m in metas}
        assert len(hit) == 1 and None not in hit and -1 not in hit, (leaf, metas)
        assert all(1.0 <= m["sim_gap_mm"] <= 6.0 for m in metas), (leaf, metas)
    assert len(rows) >= 0.5 * out["evaluate"]["leaves_true"]
    assert all(row["stress_ratio"] is not None for row in rows)
    assert all(row["true_leaf"] is not None for row in rows), "the sensor faced no leaf at some target"
    by_state = {s: [row["stress_ratio"] for row in rows if row["state"] == s]
                for s in ("dark-acclimated", "high-light")}
    assert by_state["dark-acclimated"] and by_state["high-light"]
    assert max(by_state["dark-acclimated"]) < min(by_state["high-light"]), by_state
    scan = tmp_path / "db" / "demo"
    for fileset in ("images", "masks", "cameras", "pointcloud", "leaves", "plan", "measurements", "analysis"):
        assert (scan / fileset).is_dir(), fileset
    assert np.isfinite(out["plan"]["path_length_m"])
