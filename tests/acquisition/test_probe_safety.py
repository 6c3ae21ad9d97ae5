"""The probe refuses what it must not do: a bad plan (before any move), a crafted index, and it
keeps an append-only journal that analyze reads to flag leaves whose probe did not finish."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from leafprobe.acquisition import probe
from leafprobe.acquisition._journal import JOURNAL_FILE_ID, Journal, read_events
from leafprobe.artifacts import read_journal, unfinished_leaves
from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.errors import DeviceError, InputDataError
from leafprobe.fluorescence import analyze, load_protocol
from leafprobe.artifacts import read_analysis, read_plan, read_true_leaves
from leafprobe.store import MEASUREMENTS, PLAN, open_scan

CFG = Config.model_validate({"probe": {"locations": 2, "settle_s": 0.0}, "rig": {"intrinsics": {
    "width": 410, "height": 308, "fx": 325.0, "fy": 325.0, "cx": 204.625, "cy": 153.625}}})
TOML = ("[probe]\nlocations = 2\nsettle_s = 0\n[rig.intrinsics]\nwidth = 410\nheight = 308\n"
        "fx = 325.0\nfy = 325.0\ncx = 204.625\ncy = 153.625\n")


def _rewrite_plan(scan, change) -> None:
    doc = read_plan(scan).model_dump(by_alias=True)
    change(doc)
    md = scan.get_fileset(PLAN).get_metadata()
    with scan.write_fileset(PLAN, metadata=md) as w:
        w.write_raw("plan", json.dumps(doc).encode(), "json")  # json.dumps writes NaN as the token NaN


def _second_leaf_global(doc) -> tuple[int, dict]:
    leaf = doc["targets"][1]["leaf_id"]
    k, seg = next((k, s) for k, s in enumerate(doc["segments"]) if s["kind"] == "global" and s.get("to_leaf") == leaf)
    return k, seg


#: True leaf centroids of the scan (leaf id -> [x, y, z] m), filled by the test.
_TRUTH: dict = {}


def _into_the_plant(doc):
    """A waypoint of the second leaf's incoming move through the first leaf's centroid."""
    _, seg = _second_leaf_global(doc)
    seg["waypoints"][len(seg["waypoints"]) // 2] = _TRUTH[doc["targets"][0]["leaf_id"]]


@pytest.mark.parametrize("fault, message", [
    ("nan", r"plan\.json does not follow 'leafprobe\.plan/1' \(segments\.\d+\.waypoints\.3\.1: Input should be a finite number\); re-run `leafprobe plan"),
    ("outside", r"waypoint \d+ of segment \d+ \(global to entry\) of leaf \d+ puts the CNC at .* outside the workspace"),
    ("plant", r"segment \d+ \(global to entry\) of leaf \d+ (passes \d+ mm from the plant|crosses the plant's keep-out)"),
    ("approach", r"segment \d+ \(approach to photo\) of leaf \d+ passes \d+ mm from the plant"),
])
def test_a_bad_plan_is_refused_before_anything_moves(scan, twin_rig, fault, message):
    truth = read_true_leaves(scan).model_dump()["leaves"]
    _TRUTH.update({int(leaf["id"]): leaf["centroid_m"] for leaf in truth})

    def change(doc):
        _, seg = _second_leaf_global(doc)
        if fault == "nan":
            seg["waypoints"][3][1] = math.nan
        elif fault == "outside":
            seg["waypoints"][3] = [5.0, 0.2, -0.1]
        elif fault == "plant":
            _into_the_plant(doc)
        else:  # the first leaf's approach through the leaf farthest from it (outside its exempt ball)
            target = doc["targets"][0]["leaf_id"]
            c = np.asarray(_TRUTH[target])
            far = max(_TRUTH.values(), key=lambda v: np.linalg.norm(np.asarray(v) - c))
            seg = next(s for s in doc["segments"] if s["kind"] == "approach" and s["from_leaf"] == target)
            seg["waypoints"][-1] = far

    _rewrite_plan(scan, change)
    rig = twin_rig(scan, CFG)
    with rig:
        t0 = rig.clock.time()
        with pytest.raises(InputDataError, match=message):
            probe(scan, rig, kinematics=CFG.rig.kinematics.to_kinematics(), protocol=load_protocol("stress"),
                  locations=2, settle_s=0.0, clock=rig.clock)
        assert not rig.cnc.is_homed  # the sim CNC never moved: not even homed
        assert rig.clock.time() == t0
        np.testing.assert_allclose(rig.cnc.backend.get_position(), rig.cnc.backend.home_position)  # below the frontend, which refuses an unhomed read
    assert read_events(scan) == []  # nothing started
    r = CliRunner().invoke(app, ["probe", str(scan.path), "--json"])
    assert r.exit_code == 2 and "Traceback" not in r.output and "nothing was moved" in r.stderr


def test_a_crafted_index_cannot_make_probe_delete_outside_the_scan(scan, tmp_path):
    """Today: the probe replaces leaf<ID>_photo and unlinks the file its old entry names."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    leaf = read_plan(scan).targets[0].leaf_id
    index = json.loads((scan.path / "files.json").read_text())
    index["filesets"].append({"id": MEASUREMENTS, "files": [{"id": f"leaf{leaf}_photo", "file": str(victim)}]})
    (scan.path / "files.json").write_text(json.dumps(index))
    cfg = tmp_path / "c.toml"
    cfg.write_text(TOML)
    r = CliRunner().invoke(app, ["probe", str(scan.path), "--leaves", str(leaf), "--config", str(cfg), "--json"])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and len(r.stderr.strip().splitlines()) == 1
    assert f"scan '{scan.id}': files.json is not a valid scan index" in r.stderr
    assert victim.read_text() == "precious"


def test_journal_is_append_only_and_analyze_flags_unfinished_leaves(scan, twin_rig):
    rig = twin_rig(scan, CFG, fail_at=4)  # the 2nd location of the 2nd leaf
    with rig:
        with pytest.raises(DeviceError):
            probe(scan, rig, kinematics=CFG.rig.kinematics.to_kinematics(), protocol=load_protocol("stress"),
                  locations=2, settle_s=0.0, clock=rig.clock)
    targets = [t.leaf_id for t in read_plan(scan).targets]
    events = read_events(scan)
    assert unfinished_leaves(read_journal(scan)) == [targets[1]]
    path = scan.path / MEASUREMENTS / f"{JOURNAL_FILE_ID}.jsonl"
    before, inode = path.read_bytes(), path.stat().st_ino
    # a torn last line (a crash in the middle of an append) is ignored, then cut off by the next writer
    with open(path, "ab") as fh:
        fh.write(b'{"time": "2026-12-17T00:00:00Z", "ses')
    assert read_events(scan) == events
    journal = Journal.open(scan, "next")
    journal.record("session-start", planned=[])
    after = path.read_bytes()
    assert after.startswith(before) and after.count(b"\n") == before.count(b"\n") + 1
    assert path.stat().st_ino == inode  # appended in place, never rewritten through a new file
    assert read_events(scan)[-1]["session"] == "next"
    # analyze flags the interrupted leaf
    summary = analyze(scan, Config())
    doc = read_analysis(open_scan(scan.path)).model_dump(by_alias=True)
    flags = {lf["leaf_id"]: lf for lf in doc["leaves"]}
    assert flags[targets[1]]["flags"].get("probe_unfinished") == 1 and not flags[targets[1]]["probe_finished"]
    assert "probe_unfinished" not in flags[targets[0]]["flags"] and flags[targets[0]]["probe_finished"]
    assert summary.measurements == 3
    # a damaged line before the end is corruption, not a torn append
    data = path.read_bytes().split(b"\n")
    data[1] = b"garbage"
    path.write_bytes(b"\n".join(data))
    with pytest.raises(Exception, match="line 2 of the probe journal"):
        read_events(scan)
    assert os.path.exists(path)
