"""``reconstruct`` end to end: wall time on the real chenopodium scan, accuracy on simulated scans.

1. ``reconstruct --poses robot`` on ``chenopodium-20250729`` (79 views, 2304 x 1296, 1 mm voxels)
   with a rig configuration (``--rig``, default the test rig fitted to this scan's COLMAP model,
   ``tests/perception/data/chenopodium_rig.toml``): wall time and seconds per step (goal <= 20 s).
   The same scan is also reconstructed with its COLMAP cameras (``--poses cameras``, the test
   fixture) and the two clouds compared (median distances both ways): how far the robot
   kinematics are from SfM on this rig; once with the default carving tolerance (1 view, 1 px
   dilation) and once with the settings that absorb robot pose error (8 views, 4 px).
2. Simulated scans (the digital twin, ``--plant``, ``--scale``), one per seed of ``--seeds``:
   median distance cloud -> ground-truth surface (leaves and stems) and back, at 1 mm voxels
   with robot poses (goals <= 1 mm and <= 1.5 mm).

Args: ``--seeds 0 1 2``, ``--plant pilea``, ``--scale 0.5``, ``--rig FILE``, ``--skip-real``,
``--skip-sim``, ``--voxel-mm 1.0``.
"""

from __future__ import annotations

import argparse
import io
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cloud(scan) -> np.ndarray:
    from leafprobe.io import decode_point_cloud

    return decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]


def _real(a, tmp: Path) -> dict:
    from leafprobe.config import Config, ReconstructParams, load_config
    from leafprobe.perception import reconstruct
    from leafprobe.perception._pointcloud import cloud_surface_distances
    from leafprobe.perception._reconstruct import CAMERAS_NAME
    from leafprobe.store import CAMERAS, Database

    src = ROOT.parent / "shared" / "data" / "chenopodium-20250729"
    db = tmp / "real"
    db.mkdir()
    (db / "romidb").touch()
    shutil.copytree(src, db / src.name)
    scan = Database(db).get_scan(src.name)
    rig = load_config(a.rig).rig
    params = ReconstructParams(voxel_mm=a.voxel_mm)
    t = time.perf_counter()
    robot = reconstruct(scan, Config(reconstruct=params, rig=rig), poses="robot").to_dict()
    wall = time.perf_counter() - t
    robot_cloud = _cloud(scan)
    tuned = reconstruct(scan, Config(reconstruct=params.model_copy(update={"tolerance": 8, "dilation_px": 4}), rig=rig), poses="robot").to_dict()
    tuned_cloud = _cloud(scan)
    with scan.write_fileset(CAMERAS) as fs:
        fs.write_raw(CAMERAS_NAME, (ROOT / "tests/perception/data/chenopodium_cameras.json").read_bytes(), "json")
    sfm = reconstruct(scan, Config(reconstruct=params), rig_from="scan", poses="cameras").to_dict()
    sfm_cloud = _cloud(scan)
    d1, d2 = cloud_surface_distances(robot_cloud, sfm_cloud)
    t1, t2 = cloud_surface_distances(tuned_cloud, sfm_cloud)
    return {
        "robot_wall_s": round(wall, 2), "robot_seconds": robot["seconds"], "robot_points": robot["points"],
        "robot_bbox_mm": robot["bbox_mm"], "colmap_cameras_points": sfm["points"],
        "colmap_cameras_wall_s": sfm["seconds"]["total"],
        "robot_vs_colmap_median_mm": [round(float(np.median(d1)) * 1000, 2), round(float(np.median(d2)) * 1000, 2)],
        "robot_tol8_dil4_points": tuned["points"],
        "robot_tol8_dil4_vs_colmap_median_mm": [round(float(np.median(t1)) * 1000, 2), round(float(np.median(t2)) * 1000, 2)],
        "robot_tol8_dil4_colmap_within_2mm": round(float(np.mean(t2 < 0.002)), 3),
        "goal": "robot wall <= 20 s",
    }


def _sim(a, tmp: Path) -> dict:
    from plyfile import PlyData

    from leafprobe.config import Config, ReconstructParams
    from leafprobe.perception import reconstruct
    from leafprobe.perception._pointcloud import cloud_surface_distances, sample_surface
    from leafprobe.store import open_scan
    from leafprobe.testing import make_test_scan

    rows = []
    for seed in a.seeds:
        t = time.perf_counter()
        path = make_test_scan(tmp / f"sim{seed}", a.plant, seed, scale=a.scale)
        t_scan = time.perf_counter() - t
        scan = open_scan(path)
        summary = reconstruct(scan, Config(reconstruct=ReconstructParams(voxel_mm=a.voxel_mm)), rig_from="scan").to_dict()
        mesh = PlyData.read(io.BytesIO(scan.get_fileset("ground_truth").get_file("mesh").read_raw()))
        v = np.stack([mesh["vertex"][k] for k in "xyz"], axis=1) / 1000.0
        faces = np.stack(mesh["face"]["vertex_indices"])
        part = np.asarray(mesh["face"]["part"])
        surface = sample_surface(v, faces[(part == 1) | (part == 2)], spacing_m=2e-4)
        d1, d2 = cloud_surface_distances(_cloud(scan), surface)
        rows.append({"seed": seed, "cloud_to_gt_median_mm": round(float(np.median(d1)) * 1000, 3),
                     "gt_to_cloud_median_mm": round(float(np.median(d2)) * 1000, 3),
                     "gt_within_2mm": round(float(np.mean(d2 < 0.002)), 4),
                     "points": summary["points"], "reconstruct_s": summary["seconds"]["total"],
                     "scan_s": round(t_scan, 1)})
    c2g = [r["cloud_to_gt_median_mm"] for r in rows]
    g2c = [r["gt_to_cloud_median_mm"] for r in rows]
    return {"plant": a.plant, "scale": a.scale, "voxel_mm": a.voxel_mm, "per_seed": rows,
            "cloud_to_gt_median_mm_max": max(c2g), "gt_to_cloud_median_mm_max": max(g2c),
            "goal": "cloud->GT <= 1 mm, GT->cloud <= 1.5 mm"}


def run(args: list[str]) -> dict:
    p = argparse.ArgumentParser(prog="bench_reconstruct")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--plant", default="pilea")
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--voxel-mm", type=float, default=1.0)
    p.add_argument("--rig", type=Path, default=ROOT / "tests/perception/data/chenopodium_rig.toml")
    p.add_argument("--skip-real", action="store_true")
    p.add_argument("--skip-sim", action="store_true")
    a = p.parse_args(args)
    tmp = Path(tempfile.mkdtemp(prefix="bench-reconstruct-"))
    out: dict = {}
    try:
        if not a.skip_real:
            out["chenopodium"] = _real(a, tmp)
        if not a.skip_sim:
            out["simulated"] = _sim(a, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


if __name__ == "__main__":
    import json
    import sys

    sys.path.insert(0, str(ROOT))
    print(json.dumps(run(sys.argv[1:])))
