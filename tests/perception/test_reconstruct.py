"""The reconstruct stage runner: simulated accuracy, real scans, and bad input that writes nothing."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from leafprobe.config import Config, ReconstructParams
from leafprobe.errors import ConfigError, InputDataError
from leafprobe.geometry import CameraIntrinsics
from leafprobe.artifacts import read_cameras, read_voxels
from leafprobe.io import decode_point_cloud, encode_jpeg, read_mask
from leafprobe.perception import reconstruct, robot_cameras
from leafprobe.perception._pointcloud import cloud_surface_distances, sample_surface
from leafprobe.perception._reconstruct import CAMERAS_NAME, cameras_from_json
from leafprobe.store import CAMERAS, Database, open_scan

DATA = Path(__file__).parent / "data"
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


# ------------------------------------------------------------------------------ helpers
def _save_picture(points_m: np.ndarray, path: Path, title: str) -> None:
    """Three orthographic views of a cloud (top, front, side), coloured by height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = points_m * 1000
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5))
    for ax, (i, j, name) in zip(axes, [(0, 1, "top (x, y)"), (0, 2, "front (x, z)"), (1, 2, "side (y, z)")]):
        ax.scatter(p[:, i], p[:, j], s=0.3, c=p[:, 2], cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel(f"{'xyz'[i]} mm")
        ax.set_ylabel(f"{'xyz'[j]} mm")
    fig.suptitle(f"{title}: {len(p)} points")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _consistency(points, poses, intr, masks, voxel_m):
    """Per point: fraction of the views seeing it (in frame) whose mask holds it; per view: the
    fraction of mask pixels covered by the projected cloud (splats of the voxel's size)."""
    from scipy import ndimage

    inside = np.zeros(len(points))
    seen = np.zeros(len(points))
    coverage = []
    h, w = masks[0].shape
    for pose, mask in zip(poses, masks):
        uv, depth = pose.project(points, intr)
        ui = np.floor(uv + 0.5).astype(np.int64)
        ok = (depth > 0) & (ui[:, 0] >= 0) & (ui[:, 0] < w) & (ui[:, 1] >= 0) & (ui[:, 1] < h)
        seen += ok
        inside[ok] += mask[ui[ok, 1], ui[ok, 0]]
        splat = np.zeros((h, w), dtype=bool)
        splat[ui[ok, 1], ui[ok, 0]] = True
        r = max(1, int(math.ceil(intr.fx * voxel_m / float(np.median(depth[ok])))))
        splat = ndimage.binary_dilation(splat, iterations=r)
        coverage.append((splat & mask).sum() / max(mask.sum(), 1))
    frac = np.divide(inside, seen, out=np.zeros_like(inside), where=seen > 0)
    return frac, np.array(coverage)


def _copy_scan(shared: Path, tmp_path: Path) -> Path:
    db = tmp_path / "db"
    db.mkdir()
    (db / "romidb").touch()
    dst = db / shared.name
    shutil.copytree(shared, dst)
    return dst


# ------------------------------------------------------------------------------ simulated
def test_simulated_scan_accuracy_and_outputs(sim_reconstructed_scan):
    """1 mm voxels, robot poses: median cloud->GT <= 1 mm and GT->cloud <= 1.5 mm; the filesets
    follow docs/architecture.md."""
    from plyfile import PlyData

    scan = open_scan(sim_reconstructed_scan)
    assert {"masks", "cameras", "pointcloud"} <= set(scan.list_filesets())
    images = scan.get_fileset("images").list_files()
    assert scan.get_fileset("masks").list_files() == images

    ply_file = scan.get_fileset("pointcloud").get_file("PointCloud")
    raw = ply_file.read_raw()
    assert b"comment units mm" in raw[:400]
    cloud = decode_point_cloud(raw)
    assert len(cloud["points"]) > 5000
    np.testing.assert_allclose(np.linalg.norm(cloud["normals"], axis=1), 1.0, atol=1e-4)

    vox = read_voxels(scan)
    assert vox.occupancy.dtype == bool and vox.occupancy.ndim == 3
    assert vox.voxel_m == pytest.approx(0.001)
    assert len(vox.origin_m) == 3

    cams = read_cameras(scan).model_dump(by_alias=True)
    rec = cams["images"][images[0]]
    assert rec["camera_model"]["model"] == "OPENCV" and len(rec["rotmat"]) == 3 and len(rec["tvec"]) == 3
    assert rec["excluded"] is False
    # tvec is in mm: the camera centre is about 0.3 m from the plant axis
    poses, intr, _, _ = cameras_from_json(cams, images)
    assert 0.2 < np.linalg.norm(poses[0].centre[:2] - [0.375, 0.35]) < 0.45

    gt = scan.get_fileset("ground_truth").get_file("mesh")
    mesh = PlyData.read(io.BytesIO(gt.read_raw()))
    v = np.stack([mesh["vertex"][k] for k in "xyz"], axis=1) / 1000.0
    faces = np.stack(mesh["face"]["vertex_indices"])
    part = np.asarray(mesh["face"]["part"])
    surface = sample_surface(v, faces[(part == 1) | (part == 2)], spacing_m=3e-4)  # leaves, stems
    d_cloud, d_gt = cloud_surface_distances(cloud["points"], surface)
    assert np.median(d_cloud) <= 1.0e-3
    assert np.median(d_gt) <= 1.5e-3
    _save_picture(cloud["points"], ARTIFACTS / "reconstruct_sim_pilea.png",
                  f"simulated pilea, median {np.median(d_cloud) * 1e3:.2f} / {np.median(d_gt) * 1e3:.2f} mm")


# ------------------------------------------------------------------------------ real scans
@pytest.mark.parametrize("name,cameras,params", [
    ("chenopodium-20250729", "chenopodium_cameras.json", dict(image_scale=0.5)),
    ("romi-real_plant", "romi-real_plant_cameras.json", dict(dilation_px=2, tolerance=2)),
])
def test_real_scan_cloud_is_the_plant(shared_data, tmp_path, name, cameras, params):
    """Whole plant, little else: >= 95 % of the points project inside the masks of >= 90 % of
    the views that see them, and the cloud's projection covers the masks. Cameras: the scan's
    COLMAP model aligned onto the robot poses (tests/perception/data), reused as fileset 'cameras'."""
    path = _copy_scan(shared_data / name, tmp_path)
    scan = open_scan(path)
    with scan.write_fileset(CAMERAS) as fs:
        fs.write_raw(CAMERAS_NAME, (DATA / cameras).read_bytes(), "json")
    summary = reconstruct(scan, Config(reconstruct=ReconstructParams(**params)), rig_from="scan", poses="cameras")
    assert summary.points > 3000 and summary.views_used >= 50

    cloud = decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]
    _save_picture(cloud, ARTIFACTS / f"reconstruct_{name}.png", name)
    ids = scan.get_fileset("images").list_files()
    poses, intr, excluded, _ = cameras_from_json(read_cameras(scan), ids)
    masks_fs = scan.get_fileset("masks")
    use = [i for i in range(len(ids)) if not excluded[i]][::2]
    masks = [read_mask(masks_fs.get_file(ids[i])) for i in use]
    h, w = masks[0].shape
    intr = intr.scaled(w / intr.width) if intr.width != w else intr
    frac, coverage = _consistency(cloud, [poses[i] for i in use], intr, masks, summary.voxel_m)
    assert np.mean(frac >= 0.9) >= 0.95
    assert np.median(coverage) >= 0.8, coverage.round(2)
    # the plant stands below the camera ring
    assert np.all(cloud[:, 2] < 0.12)


# ------------------------------------------------------------------------------ bad input
MINI_K = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
MINI_CENTRE = np.array([0.375, 0.35, -0.2])


def _mini_scan(tmp_path: Path, *, views: int = 12, mutate=None) -> Path:
    """A tiny scan of a green ball on black, with a recorded rig (pan zero 0, 25 mm optic offset)."""
    from leafprobe.config import KinematicsConfig
    from leafprobe.geometry import aim_angles

    kin_cfg = KinematicsConfig()
    kin = kin_cfg.to_kinematics()
    db = Database(tmp_path / "db", create=True)
    scan = db.create_scan("mini", metadata={"leafprobe": {"intrinsics": MINI_K.to_colmap(),
                                                          "kinematics": kin_cfg.model_dump(mode="json")}})
    rows = []
    for i in range(views):
        th = 2 * math.pi * i / views
        c = MINI_CENTRE + [0.3 * math.cos(th), 0.3 * math.sin(th), 0.2 if i % 2 else 0.0]
        pan, tilt = aim_angles(c, MINI_CENTRE)
        rows.append([c[0] * 1000, c[1] * 1000, c[2] * 1000, math.degrees(pan), math.degrees(tilt)])
    poses = robot_cameras(rows, kin)
    vv, uu = np.mgrid[0:MINI_K.height, 0:MINI_K.width]
    images = []
    for pose in poses:
        d = np.stack([(uu - MINI_K.cx) / MINI_K.fx, (vv - MINI_K.cy) / MINI_K.fy, np.ones(uu.shape)], -1) @ pose.rotation
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        oc = pose.centre - MINI_CENTRE
        b = d @ oc
        hit = b * b - (oc @ oc - 0.03 ** 2) >= 0
        img = np.zeros((MINI_K.height, MINI_K.width, 3), dtype=np.uint8)
        img[hit] = (50, 170, 40)
        images.append(img)
    items = [{"id": f"{i:05d}_rgb", "data": encode_jpeg(images[i]), "md": {
        "approximate_pose": rows[i], "channel": "rgb", "shot_id": f"{i:05d}"}} for i in range(views)]
    if mutate:
        mutate(items)
    with scan.write_fileset("images") as fs:
        for it in items:
            fs.write_raw(it["id"], it["data"], "jpg", metadata=it["md"])
    return scan.path


def test_mini_scan_reconstructs(tmp_path):
    scan = open_scan(_mini_scan(tmp_path))
    summary = reconstruct(scan, Config(reconstruct=ReconstructParams(voxel_mm=2.0, dilation_px=0)), rig_from="scan")
    pts = decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]
    r = np.linalg.norm(pts - MINI_CENTRE, axis=1)
    assert summary.views_used == 12 and abs(np.median(r) - 0.03) < 0.003


def _black(items):
    items[3]["data"] = encode_jpeg(np.zeros((120, 160, 3), dtype=np.uint8))


def _bigger(items):
    items[5]["data"] = encode_jpeg(np.zeros((240, 320, 3), dtype=np.uint8))


def _no_pose(items):
    del items[2]["md"]["approximate_pose"]


def _corrupt(items):
    items[4]["data"] = items[4]["data"][:200] + b"\x00garbage" * 10


@pytest.mark.parametrize("mutate,params,error,match", [
    (_black, {}, InputDataError, r"show no plant .*'00003_rgb'"),
    (_bigger, {}, InputDataError, r"differ in size: .*'00005_rgb' is 320 x 240"),
    (_no_pose, {}, InputDataError, r"no approximate_pose .*'00002_rgb'"),
    (_corrupt, {}, InputDataError, r"00004_rgb.* not a readable image"),
    (None, {"bbox_m": ((0.0, 0.05), (0.0, 0.05), (-0.05, 0.0))}, InputDataError, "contains no plant"),
    (None, {"voxel_mm": 0.05}, InputDataError, r"needs about .* GB.*--voxel-mm"),
])
def test_bad_input_is_refused_and_writes_nothing(tmp_path, mutate, params, error, match):
    path = _mini_scan(tmp_path, mutate=mutate)
    before = sorted(p.relative_to(path) for p in path.rglob("*"))
    with pytest.raises(error, match=match):
        reconstruct(open_scan(path), Config(reconstruct=ReconstructParams(voxel_mm=params.pop("voxel_mm", 2.0), **params)), rig_from="scan")
    assert open_scan(path).list_filesets() == ["images"]
    assert sorted(p.relative_to(path) for p in path.rglob("*")) == before


def test_scan_without_rig_needs_a_configuration(tmp_path, shared_data):
    scan = open_scan(_copy_scan(shared_data / "romi-real_plant", tmp_path))
    with pytest.raises(ConfigError, match="--config RIG.toml"):
        reconstruct(scan, Config(), rig_from="scan")
    with pytest.raises(ConfigError, match="unknown pose source"):
        reconstruct(scan, Config(), rig_from="scan", poses="sfm")


def test_cli_reconstruct_json(tmp_path):
    from typer.testing import CliRunner

    from leafprobe.cli import app

    path = _mini_scan(tmp_path)
    result = CliRunner().invoke(app, ["reconstruct", str(path), "--voxel-mm", "2", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["points"] > 100 and out["voxel_mm"] == 2.0 and out["views_used"] == 12
    assert set(out["seconds"]) >= {"masks", "cameras", "carve", "pointcloud", "total"}
    assert (path / out["ply"]).is_file()
    bad = CliRunner().invoke(app, ["reconstruct", str(path), "--poses", "sfm"])
    assert bad.exit_code == 2 and "--poses must be one of" in bad.output


def test_cameras_json_missing_an_image_is_a_clear_error():
    from leafprobe.errors import InputDataError
    from leafprobe.geometry import CameraIntrinsics, CameraPose, rotation_from_boresight
    from leafprobe.perception._reconstruct import cameras_from_json

    pose = CameraPose.look_from([0.1, 0.2, 0.0], rotation_from_boresight(0.3, -0.4))
    intr = CameraIntrinsics(100, 80, 90.0, 90.0, 49.5, 39.5)
    data = {"source": "robot", "images": {"00000_rgb": {"camera_model": intr.to_colmap(), **pose.to_romi()}}}
    poses, got, excluded, res = cameras_from_json(data, ["00000_rgb"])
    np.testing.assert_allclose(poses[0].centre, [0.1, 0.2, 0.0], atol=1e-12)
    assert got == intr and not excluded[0] and np.isnan(res[0])
    with pytest.raises(InputDataError, match="no camera for 1 image.*'00001_rgb'"):
        cameras_from_json(data, ["00000_rgb", "00001_rgb"])


def test_cli_reconstructs_romi_virtual_plant_from_its_image_cameras(shared_data, tmp_path):
    """An imported ROMI virtual scan (no cameras fileset; exact cameras in each image's metadata)
    reconstructs from the command line with --poses cameras: the cloud lies inside ROMI's bounding
    box, fits the masks (score >= 0.8), and the cameras written are ROMI's."""
    from typer.testing import CliRunner

    from leafprobe.cli import app

    path = _copy_scan(shared_data / "romi-virtual_plant", tmp_path)
    result = CliRunner().invoke(app, ["reconstruct", str(path), "--poses", "cameras", "--voxel-mm", "0.25", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["cameras_source"] == "romi_metadata" and out["bbox_source"] == "romi_bounding_box"
    assert out["views_used"] == 18 and out["points"] > 5000
    assert out["fit"]["score"] >= 0.8 and out["fit"]["fits"]
    scan = open_scan(path)
    cloud = decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"] * 1000
    bb = json.loads((path / "metadata" / "images.json").read_text())["bounding_box"]
    for axis, name in enumerate("xyz"):
        assert bb[name][0] - 1 <= cloud[:, axis].min() and cloud[:, axis].max() <= bb[name][1] + 1
    md = json.loads((path / "metadata" / "images" / "00003_rgb.json").read_text())["camera"]
    cams = read_cameras(scan).model_dump(by_alias=True)
    np.testing.assert_allclose(cams["images"]["00003_rgb"]["tvec"], md["tvec"], atol=1e-9)


def test_poses_cameras_without_any_cameras_is_a_clear_error(tmp_path):
    from leafprobe.errors import FilesetMissingError

    scan = open_scan(_mini_scan(tmp_path))
    with pytest.raises(FilesetMissingError, match="no fileset 'cameras' and image .* has no 'camera'"):
        reconstruct(scan, Config(), rig_from="scan", poses="cameras")
