"""Self-calibration of robot poses from silhouettes: a perturbed twin rig and a perturbed real rig."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pytest

from leafprobe.artifacts import read_cameras
from leafprobe.config import Config, RigConfig, ReconstructParams, load_config
from leafprobe.io import decode_point_cloud
from leafprobe.perception import reconstruct
from leafprobe.perception._reconstruct import CAMERAS_NAME
from leafprobe.store import CAMERAS, open_scan

DATA = Path(__file__).parent / "data"


def _perturb(rig: RigConfig, pan: float = 3.0, tilt: float = 4.0, roll: float = 2.0) -> RigConfig:
    k = rig.kinematics
    kin = k.model_copy(update={"pan_zero_deg": k.pan_zero_deg + pan, "tilt_zero_deg": k.tilt_zero_deg + tilt,
                               "camera_roll_deg": k.camera_roll_deg + roll})
    return rig.model_copy(update={"kinematics": kin})


def _cloud(scan):
    return decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]


def _gt_surface(scan):
    from plyfile import PlyData

    from leafprobe.perception._pointcloud import sample_surface

    mesh = PlyData.read(io.BytesIO(scan.get_fileset("ground_truth").get_file("mesh").read_raw()))
    v = np.stack([mesh["vertex"][k] for k in "xyz"], axis=1) / 1000.0
    faces = np.stack(mesh["face"]["vertex_indices"])
    part = np.asarray(mesh["face"]["part"])
    return sample_surface(v, faces[(part == 1) | (part == 2)], spacing_m=3e-4)


@pytest.mark.slow
def test_perturbed_twin_rig_is_recovered(tmp_path):
    """The twin's rig with pan zero +3, tilt +4 and roll +2 degrees: the robot poses fit badly, the
    self-calibration brings pan zero, tilt and roll back (within 0.5, 1 and 1 degree), the fit
    score above the good-fit mark and the cloud onto the plant (median <= 1.5 mm both ways)."""
    from leafprobe.perception._pointcloud import cloud_surface_distances
    from leafprobe.testing import make_test_scan

    path = make_test_scan(tmp_path, "pilea", 1, views=48, scale=0.5)
    scan = open_scan(path)
    true_rig = RigConfig.model_validate(scan.get_metadata("leafprobe")["rig"])
    params = ReconstructParams(colmap_fallback=False)
    summary = reconstruct(scan, Config(reconstruct=params, rig=_perturb(true_rig)), poses="robot")
    assert summary.cameras_source == "robot_selfcal"
    sc = summary.self_calibration
    k = true_rig.kinematics
    assert abs(sc["pan_zero_deg"] - k.pan_zero_deg) <= 0.5, sc
    assert abs(sc["tilt_zero_deg"] - k.tilt_zero_deg) <= 1.0, sc
    assert abs(sc["camera_roll_deg"] - k.camera_roll_deg) <= 1.0, sc
    assert summary.fit["score"] >= 0.85 and summary.fit["fits"]
    d_cloud, d_gt = cloud_surface_distances(_cloud(scan), _gt_surface(scan))
    assert np.median(d_cloud) <= 1.5e-3 and np.median(d_gt) <= 1.5e-3, (np.median(d_cloud), np.median(d_gt))


def _copy_scan(shared: Path, tmp_path: Path) -> Path:
    db = tmp_path / "db"
    db.mkdir(parents=True, exist_ok=True)
    (db / "romidb").touch()
    dst = db / shared.name
    shutil.copytree(shared, dst)
    return dst


@pytest.mark.slow
def test_perturbed_real_rig_self_calibrates(shared_data, tmp_path):
    """chenopodium-20250729 at half resolution with its rig perturbed (pan zero +3, tilt +4, roll
    +2 degrees): without self-calibration no plant or a bad fit; with it the fit passes
    reconstruct.fit_min, pan zero comes back within 0.5 degree and most of the cloud lies within
    2 mm of the cloud carved from the scan's COLMAP cameras."""
    from scipy.spatial import cKDTree

    from leafprobe.errors import InputDataError

    rig = _perturb(load_config(DATA / "chenopodium_rig.toml").rig)
    params = ReconstructParams(image_scale=0.5, colmap_fallback=False)
    ref_scan = open_scan(_copy_scan(shared_data / "chenopodium-20250729", tmp_path / "ref"))
    with ref_scan.write_fileset(CAMERAS) as fs:
        fs.write_raw(CAMERAS_NAME, (DATA / "chenopodium_cameras.json").read_bytes(), "json")
    reconstruct(ref_scan, Config(reconstruct=params), rig_from="scan", poses="cameras")
    ref = _cloud(ref_scan)

    scan = open_scan(_copy_scan(shared_data / "chenopodium-20250729", tmp_path / "robot"))
    try:
        raw = reconstruct(scan, Config(reconstruct=params.model_copy(update={"self_calibrate": "never"}), rig=rig), poses="robot")
        assert raw.fit["score"] < params.fit_min
    except InputDataError as err:
        assert "no plant" in str(err)
    summary = reconstruct(scan, Config(reconstruct=params, rig=rig), poses="robot")
    assert summary.cameras_source == "robot_selfcal"
    assert summary.fit["score"] >= params.fit_min
    sc = summary.self_calibration
    assert abs(sc["pan_zero_deg"] - (rig.kinematics.pan_zero_deg - 3.0)) <= 0.5, sc
    cloud = _cloud(scan)
    near = cKDTree(ref).query(cloud)[0] <= 2e-3
    assert near.mean() >= 0.8, near.mean()
    assert len(cloud) >= 0.6 * len(ref), (len(cloud), len(ref))
    stored = read_cameras(scan)
    assert stored.source == "robot_selfcal" and stored.self_calibration["pan_zero_deg"] == sc["pan_zero_deg"]


def test_per_view_rotation_finds_a_roll_and_a_shift():
    """A view whose mask is the other views' hull turned 0.6 degrees about the principal point and
    moved (+3, -2) px: one round's search (roll candidates 0.5 degrees apart) returns that roll
    within 0.2 degrees (less than half the spacing; later rounds halve it) and the shift within
    1 px, with a positive gain; an aligned view gets no correction worth making."""
    from scipy import ndimage

    from leafprobe.perception._selfcal import _best_rotation

    H, W, cx, cy = 240, 320, 160.0, 120.0
    proj = np.zeros((H, W), dtype=np.uint8)
    proj[60:180, 150:160] = 1  # a stem
    proj[60:80, 100:230] = 1   # a leaf pair
    proj[150:170, 180:240] = 1  # a side leaf
    angle = np.radians(0.6)
    c, s = np.cos(angle), np.sin(angle)
    # mask(x') = proj(R^-1 (x' - t - c) + c): pixel x of proj goes to R (x - c) + c + t
    matrix = np.array([[c, -s], [s, c]])  # (row, col): the inverse of the rotation by +angle
    t = np.array([-2.0, 3.0])  # (dv, du)
    centre = np.array([cy, cx])
    offset = centre - matrix @ (centre + t)
    mask = (ndimage.affine_transform(proj.astype(float), matrix, offset=offset, order=1) > 0.5).astype(np.uint8)
    rolls = np.radians(np.linspace(-1.0, 1.0, 5))
    du, dv, roll, gain = _best_rotation(proj, mask, 12, cx, cy, rolls)
    assert abs(np.degrees(roll) - 0.6) < 0.2 and abs(du - 3.0) <= 1.0 and abs(dv + 2.0) <= 1.0 and gain > 0.05
    du, dv, roll, gain = _best_rotation(proj, proj.copy(), 12, cx, cy, rolls)
    assert abs(np.degrees(roll)) < 0.15 and abs(du) <= 0.5 and abs(dv) <= 0.5 and gain < 0.01
