#!/usr/bin/env python
"""Retrain the shipped leaf/other classifier from simulated plants' ground truth.

For every (kind, seed): a simulated scan (``leafprobe.testing.make_test_scan``, with randomised
lighting, noise and camera-pose error for every kind), its reconstruction
(``leafprobe.perception.reconstruct`` with the default parameters, carved from the true cameras of
the twin, :func:`leafprobe.perception._evaluate.write_true_cameras`), the per-point truth from the
scan's ``ground_truth/mesh.ply`` (nearest face's ``leaf_id`` >= 0 = leaf), the eigen-features at
the default ``SegmentParams`` scales; then a small random forest is fitted and written, as plain
arrays, to ``leafprobe/perception/models/leaf_classifier.npz``.

Usage::

    python scripts/train_leaf_classifier.py --kinds pilea chenopodium rosette seedling --seeds 100 101 102
    python scripts/train_leaf_classifier.py --scans DB/scan1 DB/scan2     # reconstructed scans
    python scripts/train_leaf_classifier.py --npz a.npz b.npz            # clouds: points (m), leaf (-1 other)

Training seeds must differ from the benchmark's (``benchmarks/bench_segment.py`` uses 0-4). Real
scans (romi-virtual_plant, the Chenopodium scans) are never training data: they are the test.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from leafprobe.config import Config, SegmentParams  # noqa: E402
from leafprobe.perception._evaluate import ground_truth_point_leaf  # noqa: E402
from leafprobe.perception._features import compute_features  # noqa: E402
from leafprobe.perception._leafstem import DEFAULT_MODEL, train_leaf_classifier  # noqa: E402
from leafprobe.sim.plants import PLANT_KINDS  # noqa: E402

OUT = REPO / "leafprobe" / "perception" / "models" / DEFAULT_MODEL


def rows_from_cloud(points: np.ndarray, leaf: np.ndarray, voxel_m: float, params: SegmentParams):
    """Features of the seeds of one cloud and their 0/1 labels."""
    f = compute_features(points, scales=params.scales, seed_voxel_m=params.seed_voxels * voxel_m)
    return f.values, (leaf[f.seeds] >= 0).astype(np.int8), f.names


def clouds_from_scans(paths):
    from leafprobe.io import read_point_cloud
    from leafprobe.store import POINTCLOUD, open_scan

    for path in paths:
        scan = open_scan(path)
        fs = scan.get_fileset(POINTCLOUD)
        cloud = read_point_cloud(fs.get_file("PointCloud"))
        voxel_m = float(fs.get_metadata("voxel_mm", 1.0)) * 1e-3
        yield str(path), cloud["points"], ground_truth_point_leaf(scan, cloud["points"]), voxel_m


def clouds_from_sim(kinds, seeds, workdir: Path, scale: float):
    from leafprobe.perception._evaluate import write_true_cameras
    from leafprobe.perception._reconstruct import reconstruct
    from leafprobe.store import open_scan
    from leafprobe.testing import make_test_scan

    for kind in kinds:
        for seed in seeds:
            t = time.time()
            scan = open_scan(make_test_scan(workdir, kind, seed, scale=scale, variation=True))
            write_true_cameras(scan)
            reconstruct(scan, Config(), rig_from="scan", poses="cameras")
            print(f"  {kind} seed {seed}: scanned and reconstructed in {time.time() - t:.0f} s", flush=True)
            yield from clouds_from_scans([scan.path])


def clouds_from_npz(paths):
    for path in paths:
        d = np.load(path)
        yield str(path), d["points"], d["leaf"], float(d["voxel"]) if "voxel" in d else 0.001


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(PLANT_KINDS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[100, 101, 102])
    ap.add_argument("--scale", type=float, default=0.5, help="image scale of the simulated scans")
    ap.add_argument("--workdir", type=Path, help="where to keep the simulated scans (default: a temp dir)")
    ap.add_argument("--scans", nargs="+", help="reconstructed simulated scans DB/SCAN_ID instead of new ones")
    ap.add_argument("--npz", nargs="+", help="labelled clouds (points m, leaf id per point, -1 other)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--trees", type=int, default=24)
    ap.add_argument("--depth", type=int, default=9)
    args = ap.parse_args(argv)
    params = SegmentParams()
    if args.npz:
        source = clouds_from_npz(args.npz)
    elif args.scans:
        source = clouds_from_scans(args.scans)
    else:
        workdir = args.workdir or Path(tempfile.mkdtemp(prefix="leafclf-"))
        source = clouds_from_sim(args.kinds, args.seeds, workdir, args.scale)
    xs, ys, groups, names, sources = [], [], [], None, []
    for g, (name, points, leaf, voxel_m) in enumerate(source):
        x, y, names = rows_from_cloud(points, leaf, voxel_m, params)
        xs.append(x)
        ys.append(y)
        groups.append(np.full(len(y), g))
        sources.append(name)
        print(f"  {name}: {len(points)} points, {len(y)} seeds, {y.mean():.2f} leaf", flush=True)
    x, y, groups = np.concatenate(xs), np.concatenate(ys), np.concatenate(groups)
    # held-out check: every third cloud is left out of a first fit
    if len(sources) >= 2:
        te = groups % 3 == 2
        tr = ~te
        m = train_leaf_classifier(x[tr], y[tr], names, n_trees=args.trees, max_depth=args.depth)
        acc = float(((m.predict_proba(x[te], names) > 0.5) == y[te]).mean())
        print(f"held-out seed accuracy (unsmoothed): {acc:.4f}")
    else:
        acc = None
    info = {"sources": [Path(x).name for x in sources], "scale": args.scale if not (args.npz or args.scans) else None, "scales": list(params.scales), "seed_voxels": params.seed_voxels,
            "rows": int(len(y)), "leaf_fraction": float(y.mean()), "heldout_accuracy": acc,
            "trees": args.trees, "max_depth": args.depth, "trained": time.strftime("%Y-%m-%d %H:%M:%S")}
    model = train_leaf_classifier(x, y, names, n_trees=args.trees, max_depth=args.depth, info=info)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    print(json.dumps({"out": str(args.out), "bytes": args.out.stat().st_size, **info}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
