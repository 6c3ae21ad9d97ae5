"""The artifact models on their own: versions, migration, refusals, round trips."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from pydantic import ValidationError

from leafprobe.artifacts import (JournalEvent, Leaf, LeavesFile, PlanFile, Voxels, read_leaves, read_plan,
                                 read_voxels, write_leaves, write_voxels)
from leafprobe.errors import ArtifactError, FilesetMissingError
from leafprobe.store import LEAVES, PLAN, POINTCLOUD, open_scan

LEAF = {"id": 0, "centroid_m": [0.3, 0.35, -0.2], "normal": [0.0, 0.0, 1.0], "area_m2": 0.001, "points": 50,
        "flatness": 0.1, "flags": []}


@pytest.fixture
def scan(tmp_path):
    return open_scan(tmp_path / "db" / "s", create=True)


def _put(scan, fileset, file_id, data: bytes, ext="json"):
    with scan.write_fileset(fileset) as w:
        w.write_raw(file_id, data, ext)


def test_a_bare_list_of_leaves_version_0_is_migrated_and_rewritten_with_its_schema(scan):
    _put(scan, LEAVES, "leaves", json.dumps([LEAF]).encode())
    leaves = read_leaves(scan)
    assert leaves.leaves[0].area_m2 == 0.001 and leaves.leaves[0].aim_m() == LEAF["centroid_m"]
    with scan.write_fileset(LEAVES) as w:
        write_leaves(w, leaves)
    on_disk = json.loads(scan.get_fileset(LEAVES).get_file("leaves").read_raw())
    assert on_disk["schema"] == "leafprobe.leaves/1" and on_disk["leaves"][0]["id"] == 0
    assert read_leaves(scan) == leaves


@pytest.mark.parametrize("doc, expected", [
    ({"schema": "leafprobe.leaves/2", "leaves": []}, "schema 'leafprobe.leaves/2', newer than this leafprobe reads"),
    ({"schema": "leafprobe.plan/1", "leaves": []}, "is a 'leafprobe.plan' file, not 'leafprobe.leaves'"),
    ({"schema": "leaves-1", "leaves": []}, "schema 'leaves-1' is not of the form"),
    ({"schema": "leafprobe.leaves/1", "leaves": [dict(LEAF, colour="green")]}, "leaves.0.colour: Extra inputs are not permitted"),
    ({"schema": "leafprobe.leaves/1", "leaves": [{k: v for k, v in LEAF.items() if k != "normal"}]},
     "leaves.0.normal: Field required"),
    ({"schema": "leafprobe.leaves/1", "leaves": [dict(LEAF, centroid_m=[0.3, 0.35])]}, "leaves.0.centroid_m"),
])
def test_a_wrong_leaves_json_is_refused_in_one_line_naming_the_file_and_the_fix(scan, doc, expected):
    _put(scan, LEAVES, "leaves", json.dumps(doc).encode())
    with pytest.raises(ArtifactError) as err:
        read_leaves(scan)
    message = str(err.value)
    assert expected in message and "\n" not in message
    assert message.startswith(str(scan.path / "leaves" / "leaves.json"))
    assert message.endswith(f"re-run `leafprobe segment {scan.path}`")


def test_not_json_and_missing_files_are_named(scan):
    with pytest.raises(FilesetMissingError, match="has no fileset 'plan'; run `leafprobe plan"):
        read_plan(scan)
    _put(scan, PLAN, "plan", b"{not json")
    with pytest.raises(ArtifactError, match=r"plan\.json is not valid JSON .*re-run `leafprobe plan"):
        read_plan(scan)


def test_plan_refuses_a_non_finite_waypoint_and_an_unknown_segment_kind():
    seg = {"kind": "global", "from_leaf": None, "to_leaf": 0, "to_pose": "entry", "waypoints": [[0, 0, 0], [1, 1, 1]]}
    doc = {"targets": [], "segments": [seg], "unreachable": [], "path_length_m": 1.7, "estimated_seconds": 3.0,
           "min_clearance_mm": None}
    assert PlanFile.validate_data(doc, where="p", fix="f").segments[0].kind == "global"
    bad = dict(doc, segments=[dict(seg, waypoints=[[0, 0, float("nan")], [1, 1, 1]])])
    with pytest.raises(ArtifactError, match=r"segments\.0\.waypoints\.0\.2: Input should be a finite number"):
        PlanFile.validate_data(bad, where="p", fix="f")
    with pytest.raises(ArtifactError, match=r"segments\.0\.kind"):
        PlanFile.validate_data(dict(doc, segments=[dict(seg, kind="teleport")]), where="p", fix="f")


def test_voxels_round_trip_and_an_older_archive_without_schema(scan):
    occ = np.zeros((4, 5, 6), bool)
    occ[1, 2, 3] = True
    with scan.write_fileset(POINTCLOUD) as w:
        write_voxels(w, Voxels(occupancy=occ, origin_m=[0.1, 0.2, -0.3], voxel_m=0.002))
    vox = read_voxels(scan)
    np.testing.assert_array_equal(vox.occupancy, occ)
    assert vox.origin_m == [0.1, 0.2, -0.3] and vox.voxel_m == 0.002
    buf = io.BytesIO()  # as reconstruct wrote it before the schema field
    np.savez_compressed(buf, occupancy=occ, origin_m=np.array([0.1, 0.2, -0.3]), voxel_m=np.float64(0.002))
    _put(scan, POINTCLOUD, "voxels", buf.getvalue(), "npz")
    np.testing.assert_array_equal(read_voxels(scan).occupancy, occ)


@pytest.mark.parametrize("arrays, expected", [
    ({"occupancy": np.zeros((2, 2), bool), "origin_m": np.zeros(3), "voxel_m": np.float64(0.001)}, "3-D array"),
    ({"occupancy": np.zeros((2, 2, 2), np.uint8), "origin_m": np.zeros(3), "voxel_m": np.float64(0.001)}, "boolean"),
    ({"occupancy": np.zeros((2, 2, 2), bool), "origin_m": np.zeros(3), "voxel_m": np.float64(0.0)}, "voxel_m"),
    ({"occupancy": np.zeros((2, 2, 2), bool), "origin_m": np.zeros(3)}, "voxel_m: Field required"),
    ({"occupancy": np.array([None, {}], dtype=object), "origin_m": np.zeros(3), "voxel_m": np.float64(0.001)},
     "not a readable .npz archive"),
])
def test_a_wrong_voxels_npz_is_refused(scan, arrays, expected):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _put(scan, POINTCLOUD, "voxels", buf.getvalue(), "npz")
    with pytest.raises(ArtifactError, match=expected) as err:
        read_voxels(scan)
    assert "voxels.npz" in str(err.value) and "leafprobe reconstruct" in str(err.value)


def test_models_forbid_unknown_fields_on_write():
    with pytest.raises(ValidationError, match="colour"):
        Leaf(**LEAF, colour="green")
    with pytest.raises(ValidationError, match="step"):
        JournalEvent(time="t", session="s", leaf_id=None, step="teleported", attempt=1)
    with pytest.raises(ValidationError, match="because"):
        JournalEvent(time="t", session="s", leaf_id=1, step="skipped", attempt=1, because="why not")


def test_encode_writes_the_schema_first_and_nan_as_null():
    text = LeavesFile(leaves=[Leaf(**dict(LEAF, flatness=float("nan")))]).encode().decode()
    assert text.lstrip("{\n ").startswith('"schema": "leafprobe.leaves/1"')
    assert json.loads(text)["leaves"][0]["flatness"] is None
