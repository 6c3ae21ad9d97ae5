"""Every artifact a full twin run writes follows its schema; the viewer and the probe refuse a
malformed one with a one-line message."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from leafprobe.artifacts import (AnalysisFile, CamerasFile, LeavesFile, PlanFile, TrueCamerasFile, TrueLeavesFile,
                                 read_analysis, read_cameras, read_journal, read_leaves, read_photo_metadata,
                                 read_plan, read_scan_record, read_trace_metadata, read_true_cameras,
                                 read_true_leaves, read_voxels)
from leafprobe.cli import app
from leafprobe.errors import ArtifactError
from leafprobe.fluorescence import Trace
from leafprobe.store import MEASUREMENTS, open_scan
from leafprobe.testing import make_measured_scan
from leafprobe.viewer import load_scan_view

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    """A pilea taken through every stage on the twin (24 views, half resolution)."""
    return make_measured_scan(tmp_path_factory.mktemp("contracts"), "pilea", 3, views=24)


def test_every_artifact_of_every_stage_follows_its_schema(measured):
    scan = open_scan(measured)
    # each JSON file carries the version its model writes (nothing was migrated)
    for model in (TrueLeavesFile, TrueCamerasFile, CamerasFile, LeavesFile, PlanFile, AnalysisFile):
        raw = json.loads(scan.get_fileset(model.FILESET).get_file(model.FILE_ID).read_raw())
        assert raw["schema"] == model.SCHEMA, model.__name__
    record = read_scan_record(scan)
    assert record.schema_ == "leafprobe.scan/1" and record.plant.kind == "pilea" and record.acquisition is None
    truth, leaves, plan = read_true_leaves(scan), read_leaves(scan), read_plan(scan)
    assert len(read_true_cameras(scan).cameras) == 24 and len(read_cameras(scan).images) == 24
    assert read_voxels(scan).occupancy.any()
    assert len(truth.leaves) >= len(leaves.leaves) >= 3
    assert {t.leaf_id for t in plan.targets} <= {leaf.id for leaf in leaves.leaves}
    analysis = read_analysis(scan)
    traces = photos = 0
    for f in scan.get_fileset(MEASUREMENTS).get_files():
        if f.ext == "json":
            md = read_trace_metadata(f)
            assert md.leaf_id in {t.leaf_id for t in plan.targets}
            Trace.from_json(f.read_raw(), source=str(f.path))
            traces += 1
        elif f.ext == "jpg":
            read_photo_metadata(f)
            photos += 1
    events = read_journal(scan)
    assert traces == len(analysis.measurements) == sum(e.step == "trace" for e in events) > 0
    assert photos == sum(e.step in ("photo", "stereo") for e in events) > 0
    assert events[0].step == "session-start" and events[0].schema_ == "leafprobe.journal/1"


def _copy(measured, tmp_path):
    shutil.copytree(measured.parent, tmp_path / "db")
    return open_scan(tmp_path / "db" / measured.name)


def _rewrite(scan, model, change) -> None:
    fs = scan.get_fileset(model.FILESET)
    doc = json.loads(fs.get_file(model.FILE_ID).read_raw())
    change(doc)
    with scan.write_fileset(model.FILESET, metadata=fs.get_metadata()) as w:
        for f in fs.get_files():
            w.write_raw(f.id, json.dumps(doc).encode() if f.id == model.FILE_ID else f.read_raw(), f.ext)


def _one_line(err) -> str:
    message = str(err.value)
    assert "\n" not in message
    return message


def test_the_viewer_refuses_a_malformed_leaves_json_and_plan_json(measured, tmp_path):
    scan = _copy(measured, tmp_path)
    load_scan_view(scan)  # as written: fine
    _rewrite(scan, PlanFile, lambda doc: doc["targets"][0].pop("sensor"))
    with pytest.raises(ArtifactError) as err:
        load_scan_view(scan)
    message = _one_line(err)
    assert "plan/plan.json does not follow 'leafprobe.plan/1' (targets.0.sensor: Field required)" in message
    assert message.endswith(f"re-run `leafprobe plan {scan.path}`")
    _rewrite(scan, LeavesFile, lambda doc: doc["leaves"][0].update(centroid_m="middle"))
    with pytest.raises(ArtifactError, match=r"leaves\.json does not follow .*leaves\.0\.centroid_m") as err:
        load_scan_view(scan)
    _one_line(err)


def test_the_probe_refuses_a_malformed_plan_before_anything_moves(measured, tmp_path):
    scan = _copy(measured, tmp_path)
    before = len(read_journal(scan))
    _rewrite(scan, PlanFile, lambda doc: doc["targets"][0]["sensor"].update(position=[0.3, 0.35]))
    r = CliRunner().invoke(app, ["probe", str(scan.path), "--json"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    line = r.stderr.strip()
    assert "\n" not in line and line.startswith("error: ")
    assert "plan.json does not follow 'leafprobe.plan/1' (targets.0.sensor.position: List should have at least 3 items" \
        in line and "re-run `leafprobe plan" in line and line.endswith("nothing was moved")
    assert len(read_journal(open_scan(scan.path))) == before  # no session was even started
