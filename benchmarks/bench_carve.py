"""Space carving speed: 79-80 views at full resolution, 1 mm and 0.5 mm voxels.

Input: the real chenopodium-20250729 scan (79 views, 2304 x 1296) with its COLMAP cameras
(``tests/perception/data/chenopodium_cameras.json``) and default masks, carved in a fixed box
around the plant (210 x 150 x 200 mm). Timed: :func:`leafprobe.perception.carve` coarse-to-fine
(default) and dense (compiled kernel, early exit), best of ``--repeat`` after a warm-up; and a
straightforward dense numpy carve (every voxel projected into every view), measured in the same
run: in full at 1 mm, and at 0.5 mm on ``1/--numpy-fraction`` of the grid (z slabs), scaled
linearly (its cost is exactly proportional to the voxel count).

Args: ``--repeat N`` (3), ``--numpy-fraction F`` (8), ``--numpy-fraction-1mm F`` (1),
``--scan PATH`` (the shared scan).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BBOX_M = np.array([[0.300, 0.510], [0.320, 0.470], [-0.340, -0.140]])


def _inputs(scan_path: Path):
    import json

    from leafprobe.config import ReconstructParams
    from leafprobe.perception._reconstruct import cameras_from_json, compute_masks, load_images
    from leafprobe.store import Database

    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="bench-carve-"))
    (tmp / "romidb").touch()
    shutil.copytree(scan_path, tmp / scan_path.name, ignore=shutil.ignore_patterns("pointcloud", "masks"))
    scan = Database(tmp).get_scan(scan_path.name)
    ids, images, _, _ = load_images(scan)
    masks = compute_masks(images, ReconstructParams())
    cams = json.loads((ROOT / "tests/perception/data/chenopodium_cameras.json").read_text())
    poses, intr, excluded, _ = cameras_from_json(cams, ids)
    shutil.rmtree(tmp, ignore_errors=True)
    return np.stack(masks).astype(np.uint8), poses, intr


def _best(fn, repeat):
    best = np.inf
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run(args: list[str]) -> dict:
    from leafprobe.perception import carve
    from leafprobe.perception._carve import carve_numpy, grid_shape

    p = argparse.ArgumentParser(prog="bench_carve")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--numpy-fraction", type=int, default=8, help="numpy share of the 0.5 mm grid: 1/F")
    p.add_argument("--numpy-fraction-1mm", type=int, default=1, help="numpy share of the 1 mm grid: 1/F")
    p.add_argument("--scan", type=Path, default=ROOT.parent / "shared" / "data" / "chenopodium-20250729")
    a = p.parse_args(args)

    t0 = time.perf_counter()
    masks, poses, intr = _inputs(a.scan)
    prep = time.perf_counter() - t0
    V, H, W = masks.shape
    min_views = V // 2
    out: dict = {"views": V, "image": f"{W}x{H}", "bbox_mm": (BBOX_M * 1000).round().tolist(),
                 "prepare_s": round(prep, 2)}
    carve(masks[:2], poses[:2], intr, bbox_m=BBOX_M, voxel_m=0.01, min_views=1)  # JIT warm-up
    carve(masks[:2], poses[:2], intr, bbox_m=BBOX_M, voxel_m=0.01, min_views=1, coarse_levels=0)
    for voxel_mm in (1.0, 0.5):
        v = voxel_mm / 1000
        shape = grid_shape(BBOX_M, v)
        n = int(np.prod(shape))
        kw = dict(bbox_m=BBOX_M, voxel_m=v, min_views=min_views, tolerance=1)
        t_c2f, r_c2f = _best(lambda: carve(masks, poses, intr, **kw), a.repeat)
        t_dense, r_dense = _best(lambda: carve(masks, poses, intr, coarse_levels=0, **kw), a.repeat)
        same = int((r_c2f.occupancy != r_dense.occupancy).sum())
        # numpy reference: full grid at 1 mm, a z-slab fraction at 0.5 mm
        frac = a.numpy_fraction_1mm if voxel_mm >= 1.0 else a.numpy_fraction
        nz = max(1, shape[2] // frac)
        slab = BBOX_M.copy()
        slab[2, 1] = slab[2, 0] + (nz - 1) * v + 1e-9
        t = time.perf_counter()
        ref = carve_numpy(masks, poses, intr, bbox_m=slab, voxel_m=v, min_views=min_views, tolerance=1)
        t_np = (time.perf_counter() - t) * (shape[2] / ref.shape[2])
        diff = int((ref != r_dense.occupancy[:, :, :ref.shape[2]]).sum())
        key = f"{voxel_mm:g}mm"
        out[key] = {
            "grid": list(shape), "voxels": n, "kept": int(r_c2f.occupancy.sum()),
            "coarse_to_fine_s": round(t_c2f, 4), "dense_kernel_s": round(t_dense, 4),
            "numpy_s": round(t_np, 2), "numpy_extrapolated_from": f"1/{frac}" if frac > 1 else "full",
            "speedup_vs_numpy": round(t_np / t_c2f, 1), "dense_speedup_vs_numpy": round(t_np / t_dense, 1),
            "tests_c2f": int(r_c2f.tested), "c2f_vs_dense_differing_voxels": same,
            "numpy_vs_kernel_differing_voxels": diff,
        }
    out["goal"] = "speedup >= 100x and <= 0.3 s at 1 mm"
    return out


if __name__ == "__main__":
    import json
    import sys

    sys.path.insert(0, str(ROOT))
    print(json.dumps(run(sys.argv[1:])))
