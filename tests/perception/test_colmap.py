"""COLMAP structure from motion aligned onto the robot poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from leafprobe.errors import InputDataError
from leafprobe.geometry import CameraIntrinsics, CameraPose, HeadKinematics
from leafprobe.perception._calibrate import scan_views
from leafprobe.perception._colmap import align_poses, colmap_cameras, scan_pairs, umeyama
from leafprobe.perception._poses import robot_cameras
from leafprobe.store import open_scan

INTR = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)


def test_umeyama_recovers_a_similarity() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(12, 3))
    R = Rotation.from_euler("xyz", [10, -40, 75], degrees=True).as_matrix()
    dst = 0.37 * src @ R.T + [1.0, -2.0, 0.5]
    s, R_est, t = umeyama(src, dst)
    assert s == pytest.approx(0.37)
    assert np.allclose(R_est, R) and np.allclose(t, [1.0, -2.0, 0.5])
    s1, _, _ = umeyama(src, src @ R.T, with_scale=False)
    assert s1 == 1.0


def test_umeyama_refuses_degenerate_points() -> None:
    with pytest.raises(InputDataError, match="at least 3"):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(InputDataError, match="collinear"):
        umeyama(line, line)


def test_scan_pairs_follow_the_scan_order_and_close_the_circle() -> None:
    theta = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    centres = np.stack([np.cos(theta), np.sin(theta), np.zeros(8)], axis=1)
    pairs = scan_pairs(centres, overlap=1, nearest=0)
    assert pairs == [(i, i + 1) for i in range(7)]
    pairs = scan_pairs(centres, overlap=1, nearest=2)
    assert (0, 7) in pairs  # the neighbours across the start of the circle
    assert len(pairs) == 8 and all(i < j for i, j in pairs)


def test_align_poses_puts_a_model_in_the_cnc_frame_and_flags_outliers() -> None:
    n = 24
    approx = np.array([[375 + 300 * np.cos(a), 350 + 300 * np.sin(a), 0.0, np.degrees(a + np.pi) - 90, 0.0]
                       for a in np.linspace(0, 2 * np.pi, n, endpoint=False)])
    truth = robot_cameras(approx, HeadKinematics(pan_zero_rad=np.pi / 2, tilt_zero_rad=-0.5))
    # the model frame: x_model = (Q^T (x_world - T)) / s  for a known similarity
    s, Q, T = 0.2, Rotation.from_euler("zyx", [30, 20, -10], degrees=True).as_matrix(), np.array([0.4, 0.1, -0.3])
    model = [CameraPose(p.rotation @ Q, (p.translation + p.rotation @ T) / s) for p in truth]
    model[7] = None
    prior = np.array([p.centre for p in truth])
    prior[3] += [0.02, 0.0, 0.0]  # a bad prior
    scale, _, _, poses, residuals = align_poses(model, prior, inlier_m=0.005)
    assert scale == pytest.approx(s, rel=1e-6)
    assert poses[7] is None and np.isnan(residuals[7])
    assert residuals[3] == pytest.approx(0.02, abs=1e-6)
    good = [i for i in range(n) if i not in (3, 7)]
    assert np.max(residuals[good]) < 1e-9
    for i in good:
        assert np.allclose(poses[i].rotation, truth[i].rotation) and np.allclose(poses[i].centre, truth[i].centre)


# ------------------------------------------------------------------------------ bad input, fast
def _priors(n: int) -> list[CameraPose]:
    return [CameraPose.look_from([0.1 * i, 0, 0], np.eye(3)) for i in range(n)]


def test_colmap_refuses_bad_input(tmp_path) -> None:
    img = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(InputDataError, match="no images"):
        colmap_cameras([], [], INTR)
    with pytest.raises(InputDataError, match="3 images but 2 prior poses"):
        colmap_cameras([img] * 3, _priors(2), INTR)
    with pytest.raises(InputDataError, match="prior poses missing for views \\[1\\]"):
        colmap_cameras([img] * 3, [_priors(1)[0], None, _priors(1)[0]], INTR)
    with pytest.raises(InputDataError, match="different sizes"):
        colmap_cameras([img, img, np.zeros((40, 64, 3), np.uint8)], _priors(3), INTR)
    with pytest.raises(InputDataError, match="uint8"):
        colmap_cameras([img, img, img.astype(float)], _priors(3), INTR)
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"\xff\xd8\xff not a jpeg")
    with pytest.raises(InputDataError, match="not a readable image"):
        colmap_cameras([bad] * 3, _priors(3), INTR)
    with pytest.raises(InputDataError, match="does not exist"):
        colmap_cameras([tmp_path / "missing.jpg"] * 3, _priors(3), INTR)
    with pytest.raises(InputDataError, match="camera_model"):
        colmap_cameras([img] * 3, _priors(3), INTR, camera_model="FISHEYE")


def test_colmap_reports_images_without_features(tmp_path) -> None:
    """Black images: nothing to match, a clear error, no model."""
    img = np.zeros((96, 128, 3), np.uint8)
    with pytest.raises(InputDataError, match="share too few features"):
        colmap_cameras([img] * 4, _priors(4), CameraIntrinsics(128, 96, 100, 100, 63.5, 47.5),
                       workdir=tmp_path / "w")


# ---------------------------------------------------------------------------- a real scan subset
def test_colmap_on_real_views(real_plant_subset, colmap_subset_workdir) -> None:
    """20 views of romi-real_plant at 720 px: all registered, aligned within a few mm of the robot.

    Same options as the `calibrate` test, so the two share one COLMAP model (``reuse=True``).
    """
    paths, approx = scan_views(open_scan(real_plant_subset))
    priors = robot_cameras(approx, HeadKinematics())  # the default rig, as `calibrate` starts from
    default_camera = CameraIntrinsics(1640, 1232, 1300.0, 1300.0, 819.5, 615.5)
    res = colmap_cameras(paths, priors, default_camera, camera_model="RADIAL", max_image_size=720,
                         workdir=colmap_subset_workdir, reuse=True)
    assert res.registered.all()
    assert (res.intrinsics.width, res.intrinsics.height) == (1440, 1080)
    assert 1000 < res.intrinsics.fx < 1350
    assert np.nanmedian(res.residuals_m) < 0.005
    assert np.array_equal(res.excluded, ~(res.residuals_m <= 0.005))
    assert res.scale > 0 and res.points > 500 and res.reprojection_error_px < 1.5
    # seen from above, the aligned cameras look at the plant axis (ROMI circle centre (375, 375) mm)
    for pose in res.poses:
        to_plant = (np.array([0.375, 0.375]) - pose.centre[:2])
        fwd = pose.forward[:2]
        cos = to_plant @ fwd / np.linalg.norm(to_plant) / np.linalg.norm(fwd)
        assert cos > np.cos(np.radians(10))
    again = colmap_cameras(paths, priors, default_camera, camera_model="RADIAL", max_image_size=720,
                           workdir=colmap_subset_workdir, reuse=True)
    assert again.reused
    assert np.allclose(again.residuals_m, res.residuals_m)
