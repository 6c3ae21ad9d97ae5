"""Fit score: per-view coverage and precision of the hull's projection against the masks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from leafprobe.geometry import CameraIntrinsics, CameraPose
from leafprobe.artifacts import read_cameras
from leafprobe.io import read_mask
from leafprobe.perception._fit import BAD_VIEW, fit_score
from leafprobe.perception._reconstruct import cameras_from_json
from leafprobe.store import open_scan

K = CameraIntrinsics(100, 80, 100.0, 100.0, 49.5, 39.5)


def _square_scene():
    """One camera 1 m in front of a 10 x 10 grid of 1 cm voxels (each projects to exactly 1 px):
    the hull's projection is a 10 x 10 pixel square, whose position is known exactly."""
    pose = CameraPose(np.eye(3), np.array([0.0, 0.0, 1.0]))
    # voxel centres at x, y = (i - 4.5) cm: pixel columns/rows 45..54 (u = 100 x + 49.5)
    g = (np.arange(10) - 4.5) * 0.01
    X, Y = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(100)], axis=1)
    return pose, pts


def test_exact_square_coverage_and_precision():
    """Mask = the projection: both 1. Mask shifted by 5 px: half of each covers the other.
    Mask twice as wide: coverage 1/2, precision 1."""
    pose, pts = _square_scene()
    mask = np.zeros((80, 100), dtype=bool)
    mask[35:45, 45:55] = True
    f = fit_score(pts, 0.01, mask[None], [pose], K)
    assert f.coverage[0] == pytest.approx(1.0) and f.precision[0] == pytest.approx(1.0)
    assert f.score == pytest.approx(1.0) and len(f.bad_views()) == 0

    shifted = np.zeros_like(mask)
    shifted[35:45, 50:60] = True
    f = fit_score(pts, 0.01, shifted[None], [pose], K)
    assert f.coverage[0] == pytest.approx(0.5) and f.precision[0] == pytest.approx(0.5)

    wide = np.zeros_like(mask)
    wide[35:45, 45:65] = True
    f = fit_score(pts, 0.01, wide[None], [pose], K)
    assert f.coverage[0] == pytest.approx(0.5) and f.precision[0] == pytest.approx(1.0)
    rec = f.to_dict(["v0"])
    assert rec["bad_views"] == [] and rec["views"]["v0"] == {"coverage": 0.5, "precision": 1.0}


def test_twin_fits_and_a_turned_view_is_named(sim_reconstructed_scan):
    """The twin's reconstruction fits (score >= 0.9, no bad view, written to cameras.json and the
    fileset metadata); turning one camera by 3 degrees makes exactly that view fit badly."""
    from leafprobe.io import decode_point_cloud

    scan = open_scan(sim_reconstructed_scan)
    cams = read_cameras(scan).model_dump(by_alias=True)
    assert cams["fit"]["score"] >= 0.9 and cams["fit"]["bad_views"] == []
    assert scan.get_fileset("cameras").get_metadata("fit")["score"] == cams["fit"]["score"]
    assert set(cams["fit"]["views"]) == set(cams["images"])

    ids = scan.get_fileset("images").list_files()
    poses, intr, _, _ = cameras_from_json(cams, ids)
    masks = np.stack([read_mask(scan.get_fileset("masks").get_file(i)) > 0 for i in ids])
    intr = intr.scaled(masks.shape[2] / intr.width) if intr.width != masks.shape[2] else intr
    pts = decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]
    base = fit_score(pts, 0.001, masks, poses, intr)
    assert base.score == pytest.approx(cams["fit"]["score"], abs=0.01)
    turned = list(poses)
    R = Rotation.from_euler("y", 3, degrees=True).as_matrix() @ poses[5].rotation
    turned[5] = CameraPose.look_from(poses[5].centre, R)
    f = fit_score(pts, 0.001, masks, turned, intr)
    assert f.per_view[5] < BAD_VIEW
    assert list(f.bad_views()) == [5]
