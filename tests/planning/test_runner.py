"""The stage runner and the CLI on a scan holding the upstream formats (leaves.json, PointCloud.ply, voxels.npz)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from leafprobe import io
from leafprobe.artifacts import Leaf, LeavesFile, PlanSummary, Voxels, read_plan, write_leaves, write_voxels
from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.errors import ArtifactError, FilesetMissingError
from leafprobe.planning import plan
from leafprobe.planning._plan import PLAN_KEYS, read_occupancy
from leafprobe.store import LEAVES, PLAN, POINTCLOUD, open_scan


def _scan(tmp_path, make_twin, *, voxels=True, leaves=None, cloud=True):
    plant, _, pts = make_twin("pilea", 0, 9)
    scan = open_scan(tmp_path / "db" / "pilea-0", create=True)
    entries = leaves if leaves is not None else [_leaf(l, points=100, flatness=0.9) for l in plant.leaves]
    with scan.write_fileset(LEAVES) as w:
        write_leaves(w, LeavesFile(leaves=entries))
    if cloud:
        with scan.write_fileset(POINTCLOUD) as w:
            w.write_raw("PointCloud", io.encode_point_cloud(pts), "ply")
            if voxels:
                vox = 0.002
                origin = pts.min(axis=0)
                idx = np.floor((pts - origin) / vox + 0.5).astype(int)
                occ = np.zeros(idx.max(axis=0) + 1, dtype=bool)
                occ[tuple(idx.T)] = True
                write_voxels(w, Voxels(occupancy=occ, origin_m=origin.tolist(), voxel_m=vox))
    return scan, plant


def _leaf(truth, **fields) -> Leaf:
    """A ``leaves.json`` record at a true leaf of the twin."""
    return Leaf(id=truth.id, centroid_m=list(truth.centroid_m), normal=list(truth.normal), area_m2=truth.area_m2,
                **fields)


def test_runner_writes_plan_json_and_png(tmp_path, make_twin):
    scan, plant = _scan(tmp_path, make_twin)
    cfg = Config()
    summary = plan(scan, cfg, order="optimal", plot=True)
    result = read_plan(scan).model_dump(mode="json", by_alias=True)
    assert summary == PlanSummary.of(read_plan(scan))  # the runner sums up what it wrote
    assert summary.targets == [t["leaf_id"] for t in result["targets"]] and summary.segments == len(result["segments"])
    fs = scan.get_fileset(PLAN)
    files = {f.filename: f for f in fs.get_files()}
    assert set(files) == {"plan.json", "plan.png"}
    on_disk = json.loads(files["plan.json"].read_text())
    assert tuple(on_disk) == PLAN_KEYS or set(on_disk) == set(PLAN_KEYS)
    assert files["plan.png"].read_raw()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fs.get_metadata("occupancy_source") == "voxels"
    assert len(result["targets"]) + len(result["unreachable"]) == len(plant.leaves)
    assert result["min_clearance_mm"] is not None and result["min_clearance_mm"] >= 0


def test_occupancy_sources(tmp_path, make_twin):
    scan, _ = _scan(tmp_path, make_twin, voxels=False)
    occ, source, cloud = read_occupancy(scan)
    assert source == "pointcloud" and len(occ) > 1000 and cloud.shape[1] == 3
    scan2, plant = _scan(tmp_path / "b", make_twin, cloud=False)
    assert read_occupancy(scan2)[1] == "none"
    from leafprobe.acquisition._scan import mesh_to_ply
    from leafprobe.store import GROUND_TRUTH

    with scan2.write_fileset(GROUND_TRUTH) as w:
        w.write_raw("mesh", mesh_to_ply(plant.mesh.vertices, plant.mesh.faces, plant.face_leaf_id,
                                        plant.face_part), "ply")
    occ, source, pts = read_occupancy(scan2)
    assert source == "ground_truth"
    assert np.allclose(pts.min(axis=0), plant.mesh.bounds[0], atol=1e-3)


def test_bad_input_still_writes_a_plan(tmp_path, make_twin, caplog):
    plant, _, _ = make_twin("pilea", 0, 9)
    top = max(plant.leaves, key=lambda l: l.centroid_m[2])  # the top leaf is free above
    leaves = [_leaf(top),
              Leaf(id=7, centroid_m=[0.375, 0.35, -0.5], normal=[0, 0, 1], area_m2=1e-3),
              Leaf(id=8, centroid_m=[0.40, 0.36, -0.2], normal=[0, 0, 0], area_m2=1e-3)]
    scan, _ = _scan(tmp_path, make_twin, leaves=leaves)
    cfg = Config()
    plan(scan, cfg)
    result = read_plan(scan).model_dump(mode="json", by_alias=True)
    reasons = {u["leaf_id"]: u["reason"] for u in result["unreachable"]}
    assert reasons == {7: "below_plant", 8: "invalid_normal"}
    assert [t["leaf_id"] for t in result["targets"]] == [top.id]
    assert "below the plant base" in caplog.text and "is NaN, infinite or zero" in caplog.text
    # no leaves at all: an empty plan, with a warning
    scan2, _ = _scan(tmp_path / "e", make_twin, leaves=[])
    plan(scan2, cfg)
    empty = read_plan(scan2).model_dump(mode="json", by_alias=True)
    assert empty["targets"] == [] and empty["segments"] == []
    assert "lists no leaves" in caplog.text
    assert scan2.has_fileset(PLAN)


def test_a_malformed_leaves_json_is_refused_in_one_line(tmp_path, make_twin):
    scan, _ = _scan(tmp_path, make_twin, leaves=[])
    with scan.write_fileset(LEAVES) as w:  # a leaf without its centroid
        w.write_raw("leaves", json.dumps([{"id": 9, "normal": [0, 0, 1], "area_m2": 1e-3}]).encode(), "json")
    with pytest.raises(ArtifactError) as err:
        plan(scan, Config())
    message = str(err.value)
    assert "\n" not in message and "leaves.json" in message and "leaves.0.centroid_m" in message
    assert "leafprobe segment" in message
    assert not scan.has_fileset(PLAN)


def test_missing_leaves_names_the_command(tmp_path):
    scan = open_scan(tmp_path / "db" / "s", create=True)
    with pytest.raises(FilesetMissingError, match="leafprobe segment"):
        plan(scan, Config())


def test_cli(tmp_path, make_twin):
    scan, plant = _scan(tmp_path, make_twin)
    r = CliRunner().invoke(app, ["plan", str(scan.path), "--order", "baseline", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["targets"] == sorted(out["targets"])
    assert scan.get_fileset(PLAN).has_file("plan")
    bad = CliRunner().invoke(app, ["plan", str(tmp_path / "db" / "nope")])
    assert bad.exit_code == 2 and "unknown scan id" in bad.output
