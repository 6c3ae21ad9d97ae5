"""Benchmark: render the 80 default scan views of the digital twin at 1640 x 1232.

``python benchmarks/run.py render --json`` (or ``python benchmarks/bench_render.py``). Options:
``--views N`` (default 80), ``--plant pilea|chenopodium``, ``--seed S``, ``--scale F``,
``--threads T`` (rays of a view split over T threads; default 1), ``--workers W`` (views rendered
W at a time in threads; default 2: embree and the numba kernels release the GIL), ``--noise SIGMA``
(default 1.5, as in a scan). Goal: <= 20 s for 80 views on 2 cores. ``cpu_seconds`` (process CPU
time) is reported too: on a busy machine it shows the work independently of the wait.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from leafprobe.acquisition import scan_views  # noqa: E402
from leafprobe.config import Config  # noqa: E402
from leafprobe.geometry import aim_angles  # noqa: E402
from leafprobe.devices.factory import SimPlant, open_twin  # noqa: E402

GOAL_S = 20.0


def run(args: list[str]) -> dict:
    p = argparse.ArgumentParser(prog="bench_render")
    p.add_argument("--views", type=int, default=80)
    p.add_argument("--plant", default="pilea")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--noise", type=float, default=1.5)
    a = p.parse_args(args)
    cfg = Config()
    t0 = time.perf_counter()
    twin = open_twin(cfg, SimPlant(a.plant, seed=a.seed, scale=a.scale))
    renderer = twin.renderer
    renderer.threads = a.threads
    kin = twin.kinematics
    poses = []
    for v in scan_views(cfg.scan.with_views(a.views)):
        pan, tilt = aim_angles(v.gimbal_centre_m, cfg.scan.aim_m)
        poses.append(kin.camera_pose(kin.cnc_position(v.gimbal_centre_m), *kin.device_angles(pan, tilt)))
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    renderer.render(poses[0], twin.intrinsics, noise_sigma=a.noise, rng=np.random.default_rng(0))  # JIT/cache load
    warm_s = time.perf_counter() - t0

    def one(i: int):
        return renderer.render(poses[i], twin.intrinsics, noise_sigma=a.noise, rng=np.random.default_rng(i))

    t0 = time.perf_counter()
    c0 = time.process_time()
    if a.workers > 1:
        with ThreadPoolExecutor(a.workers) as pool:
            results = list(pool.map(one, range(len(poses))))
    else:
        results = [one(i) for i in range(len(poses))]
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0
    rays = sum(r.rays for r in results)
    leaf_px = float(np.mean([(r.leaf_id >= 0).mean() for r in results]))
    return {
        "views": len(poses),
        "width": twin.intrinsics.width,
        "height": twin.intrinsics.height,
        "plant": a.plant,
        "faces": int(len(twin.plant.mesh.faces)),
        "threads": a.threads,
        "workers": a.workers,
        "seconds": round(total, 3),
        "seconds_per_view": round(total / len(poses), 4),
        "cpu_seconds": round(cpu, 3),
        "rays": int(rays),
        "rays_per_view": int(rays / len(poses)),
        "mrays_per_s": round(rays / total / 1e6, 2),
        "leaf_pixel_fraction": round(leaf_px, 4),
        "setup_s": round(setup_s, 3),
        "first_view_s": round(warm_s, 3),
        "goal_s": GOAL_S,
        "meets_goal": bool(total <= GOAL_S * len(poses) / 80),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(sys.argv[1:])))
