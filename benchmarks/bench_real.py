"""Robot poses with silhouette self-calibration on the shared real scans, against COLMAP cameras.

``python benchmarks/run.py real [--json] [--scans NAME ...] [--no-perturbed] [--voxel-mm 1.0]``

For each scan: chenopodium-20250729 with the rig fitted to the stored COLMAP cameras of
chenopodium-20250728 (``leafprobe.perception._calibrate.fit_kinematics``, the calibrate path), the
reverse for chenopodium-20250728, and romi-real_plant with its own rig file
(``tests/perception/data/romi-real_plant_rig.toml``); each once as is and once with the rig
deliberately perturbed (pan zero +3 deg, fixed tilt +4 deg, roll +2 deg, mount offset +5 mm in x).
``leafprobe reconstruct --poses robot`` runs with the default parameters (COLMAP fallback off, so
the figure is the self-calibration's; ``would_fall_back`` says whether the CLI would have run
COLMAP). The reference is the cloud carved with the same parameters from the scan's stored COLMAP
cameras (``tests/perception/data/*_cameras.json``, aligned onto the robot poses; their excluded
views left out).

Figures per case: ``fit_score``, ``seconds`` (wall) and ``cpu_seconds`` (process CPU over all
threads; on this shared 2-core machine the wall time is several times the CPU time), ``points``,
``points_kept`` (= points / reference points; goal >= 0.9), ``c2c_median_mm`` (robot cloud ->
reference, reference -> robot; goal <= 0.8 both) and the same after removing the best translation
(``c2c_median_mm_shifted``: a constant shift of every camera, such as the +5 mm mount offset, is a
change of frame that silhouettes cannot see), and the refined rig.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from leafprobe.config import Config, IntrinsicsConfig, KinematicsConfig, ReconstructParams, RigConfig, load_config
from leafprobe.io import decode_point_cloud
from leafprobe.perception import reconstruct
from leafprobe.perception._calibrate import fit_kinematics
from leafprobe.perception._reconstruct import CAMERAS_NAME, cameras_from_json
from leafprobe.store import CAMERAS, open_scan

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
TESTDATA = ROOT / "tests" / "perception" / "data"

CAMERAS_OF = {
    "chenopodium-20250729": "chenopodium_cameras.json",
    "chenopodium-20250728": "chenopodium-20250728_cameras.json",
    "romi-real_plant": "romi-real_plant_cameras.json",
}
RIG_FROM = {"chenopodium-20250729": "chenopodium-20250728", "chenopodium-20250728": "chenopodium-20250729"}


def _approx(scan) -> tuple[list[str], np.ndarray]:
    files = [f for f in scan.get_fileset("images").get_files() if f.get_metadata("channel", "rgb") == "rgb"]
    return [f.id for f in files], np.array([f.get_metadata("approximate_pose") for f in files], dtype=float)


def _rig_from_cameras(other: Path, cameras_json: Path) -> RigConfig:
    """Rig fitted to another scan's stored COLMAP cameras (the calibrate path without COLMAP)."""
    scan = open_scan(other)
    ids, approx = _approx(scan)
    poses, intr, excluded, _ = cameras_from_json(json.loads(cameras_json.read_text()), ids)
    fit = fit_kinematics(approx, [None if e else p for p, e in zip(poses, excluded)], optic_offset_m=0.0)
    k = fit.kinematics
    kin = KinematicsConfig(mount_offset_m=tuple(k.mount_offset_m), optic_offset_m=k.optic_offset_m,
                           pan_zero_deg=math.degrees(k.pan_zero_rad), pan_sign=k.pan_sign,
                           tilt_zero_deg=math.degrees(k.tilt_zero_rad), camera_roll_deg=math.degrees(k.camera_roll_rad),
                           pan_axis_tilt_deg=tuple(math.degrees(v) for v in k.pan_axis_tilt_rad))
    ic = IntrinsicsConfig(width=intr.width, height=intr.height, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy,
                          k1=intr.k1, k2=intr.k2, p1=intr.p1, p2=intr.p2)
    return RigConfig(kinematics=kin, intrinsics=ic)


def perturbed(rig: RigConfig) -> RigConfig:
    """The rig with pan zero +3 deg, fixed tilt +4 deg, roll +2 deg and mount offset +5 mm (x)."""
    k = rig.kinematics
    mount = list(k.mount_offset_m)
    mount[0] += 0.005
    kin = k.model_copy(update={"pan_zero_deg": k.pan_zero_deg + 3.0, "tilt_zero_deg": k.tilt_zero_deg + 4.0,
                               "camera_roll_deg": k.camera_roll_deg + 2.0, "mount_offset_m": tuple(mount)})
    return rig.model_copy(update={"kinematics": kin})


def _copy(name: str, tmp: Path, sub: str) -> Path:
    db = tmp / sub / "db"
    db.mkdir(parents=True, exist_ok=True)
    (db / "romidb").touch()
    dst = db / name
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(DATA / name, dst)
    return dst


def _cloud(scan) -> np.ndarray:
    return decode_point_cloud(scan.get_fileset("pointcloud").get_file("PointCloud").read_raw())["points"]


def compare(a: np.ndarray, b: np.ndarray, shift: bool = False) -> tuple[float, float, list[float]]:
    """Median nearest-neighbour distances a -> b and b -> a (mm); with ``shift``, after moving ``a``
    by the translation that best lays it on ``b`` (a few rounds of trimmed closest points)."""
    from scipy.spatial import cKDTree

    tb = cKDTree(b)
    t = np.zeros(3)
    if shift:
        for _ in range(15):
            d, j = tb.query(a + t)
            keep = d <= np.percentile(d, 80)
            t = t + np.median(b[j[keep]] - (a + t)[keep], axis=0)
    d1 = tb.query(a + t)[0]
    d2 = cKDTree(a + t).query(b)[0]
    return float(np.median(d1) * 1000), float(np.median(d2) * 1000), [round(float(v) * 1000, 2) for v in t]


def pictures(scan, ref: np.ndarray, pts: np.ndarray, path: Path, title: str) -> None:
    """Four views' images with their written masks (cleaned by the spatial prior), and the cloud of
    robot poses (green) over the COLMAP-camera cloud (magenta) from the side and from above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from leafprobe.io import read_image, read_mask

    masks = list(scan.get_fileset("masks").get_files())
    images = scan.get_fileset("images")
    pick = [masks[int(i)] for i in np.linspace(0, len(masks) - 1, 4).round()]
    fig, axes = plt.subplots(2, 4, figsize=(20, 8.5))
    for ax, f in zip(axes[0], pick):
        img = read_image(images.get_file(f.id)).astype(float) / 255
        m = read_mask(f)
        over = img * 0.45
        over[m] = 0.3 * img[m] + 0.7 * np.array([0.1, 1.0, 0.2])
        ax.imshow(over)
        ax.set_title(f"{f.id}: mask {int(m.sum())} px (green)")
        ax.axis("off")
    views = [("x", "z", 0, 2), ("y", "z", 1, 2), ("x", "y", 0, 1)]
    for ax, (a, b, i, j) in zip(axes[1], views):
        ax.scatter(ref[:, i] * 1000, ref[:, j] * 1000, s=0.2, c="m", alpha=0.35, label=f"COLMAP cameras ({len(ref)})")
        ax.scatter(pts[:, i] * 1000, pts[:, j] * 1000, s=0.2, c="g", alpha=0.35, label=f"robot poses ({len(pts)})")
        ax.set_xlabel(f"{a} (mm)")
        ax.set_ylabel(f"{b} (mm)")
        ax.set_aspect("equal")
    axes[1][0].legend(markerscale=20, loc="upper left")
    from scipy.spatial import cKDTree

    d = cKDTree(ref).query(pts)[0] * 1000
    sc = axes[1][3].scatter(pts[:, 0] * 1000, pts[:, 2] * 1000, s=0.3, c=np.minimum(d, 5.0), cmap="viridis")
    axes[1][3].set_aspect("equal")
    axes[1][3].set_title("robot cloud: distance to the COLMAP cloud (mm, x-z)")
    fig.colorbar(sc, ax=axes[1][3])
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def run(args: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="bench_real")
    ap.add_argument("--scans", nargs="*", default=list(CAMERAS_OF))
    ap.add_argument("--no-perturbed", action="store_true")
    ap.add_argument("--voxel-mm", type=float, default=1.0)
    ap.add_argument("--pictures", type=Path, default=ROOT / "tests" / "artifacts",
                    help="folder for the masks and clouds of every case (real_<scan>_<case>.png)")
    opts = ap.parse_args(args)
    params = ReconstructParams(voxel_mm=opts.voxel_mm, colmap_fallback=False)
    tmp = Path(tempfile.mkdtemp(prefix="bench_real_"))
    out: dict = {}
    try:
        for name in opts.scans:
            if name in RIG_FROM:
                other = RIG_FROM[name]
                rig = _rig_from_cameras(_copy(other, tmp, "other"), TESTDATA / CAMERAS_OF[other])
                rig_source = f"fitted to the COLMAP cameras of {other}"
            else:
                rig = load_config(TESTDATA / f"{name}_rig.toml").rig
                rig_source = f"{name}_rig.toml"
            ref_scan = open_scan(_copy(name, tmp, "reference"))
            with ref_scan.write_fileset(CAMERAS) as fs:
                fs.write_raw(CAMERAS_NAME, (TESTDATA / CAMERAS_OF[name]).read_bytes(), "json")
            ref_summary = reconstruct(ref_scan, Config(reconstruct=params), rig_from="scan", poses="cameras").to_dict()
            ref = _cloud(ref_scan)
            entry: dict = {"rig": rig_source, "reference_points": len(ref),
                           "reference_fit_score": ref_summary["fit"]["score"]}
            for label, r in [("as_is", rig)] + ([] if opts.no_perturbed else [("perturbed", perturbed(rig))]):
                scan = open_scan(_copy(name, tmp, label))
                t0, c0 = time.perf_counter(), time.process_time()
                s = reconstruct(scan, Config(reconstruct=params, rig=r), poses="robot").to_dict()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                pts = _cloud(scan)
                m1, m2, _ = compare(pts, ref)
                s1, s2, shift = compare(pts, ref, shift=True)
                entry[label] = {
                    "fit_score": s["fit"]["score"],
                    "would_fall_back": bool(s["fit"]["score"] < params.fit_min),
                    "cameras_source": s["cameras_source"],
                    "bad_views": len(s["fit"]["bad_views"]),
                    "seconds": round(wall, 2),
                    "cpu_seconds": round(cpu, 2),
                    "seconds_by_step": s["seconds"],
                    "points": s["points"],
                    "points_kept": round(s["points"] / max(len(ref), 1), 3),
                    "c2c_median_mm": [round(m1, 3), round(m2, 3)],
                    "c2c_median_mm_shifted": [round(s1, 3), round(s2, 3)],
                    "shift_mm": shift,
                    "self_calibration": s["self_calibration"],
                }
                if opts.pictures:
                    pictures(scan, ref, pts, opts.pictures / f"real_{name}_{label}.png",
                             f"{name}, {label}: fit {s['fit']['score']:.2f}, kept {entry[label]['points_kept']:.2f}, "
                             f"c2c medians {m1:.2f} / {m2:.2f} mm")
                shutil.rmtree(scan.path)
            out[name.replace("-", "_")] = entry
            shutil.rmtree(ref_scan.path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["goals"] = {"seconds": 20.0, "c2c_median_mm": 0.8, "points_kept": 0.9}
    return out
