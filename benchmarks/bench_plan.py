"""Benchmark of ``leafprobe plan`` on simulated plants (digital twin).

``python benchmarks/run.py plan --json [--seeds 0 1 ...] [--leaves 20] [--kinds pilea chenopodium]``

Per plant (kind alternating over ``--kinds``, seed from ``--seeds``): the ground-truth leaves and
an occupancy from the ground-truth mesh (vertices + 20 000 surface samples, 4 mm cells) or, with
``--occupancy recon``, the reconstructed ``pointcloud`` of a simulated scan (slow), then

- the planning time of ``plan_leaves`` (wall and CPU seconds), optimal order;
- total path length with the optimal order vs the baseline (leaf id) and azimuth orders;
- the published cylinder-only planner (``plan_paper``) checked against the true plant surface
  (exact mesh samples) with the head's swept sphere (target leaf excluded on the last legs):
  how many of its legs and leaves would hit the plant; the same check on our plans
  (``benchmarks/bench_reach.py`` checks ours with the full head model).

Chenopodium cannot hold 20 leaves without contact: the largest count that fits is used.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _twin(kind: str, seed: int, leaves: int):
    """The plant (fewer leaves if that many cannot be placed), the planner's occupancy (4 mm
    cells) and the truth used to judge collisions (exact surface samples, no cells)."""
    from leafprobe.errors import ConfigError
    from leafprobe.planning import Occupancy
    from leafprobe.sim.plants import generate_plant

    while True:
        try:
            plant = generate_plant(kind, seed=seed, leaves=leaves)
            break
        except ConfigError:
            if leaves <= 1:
                raise
            leaves -= 1
    pts = np.concatenate([plant.mesh.vertices, plant.mesh.sample(40000, seed=seed)])
    return plant, Occupancy.from_points(pts, cell_m=0.004), Occupancy(pts)


def _ours_as_checked(plan: dict, centroids: dict, normals: dict) -> list[dict]:
    out = []
    for seg in plan["segments"]:
        final = seg["to_pose"] == "sensor" or (seg["kind"] == "retreat" and seg["to_pose"] == "photo")
        out.append({"kind": "final" if final else seg["kind"], "leaf_id": seg["to_leaf"] or seg["from_leaf"],
                    "centroid": centroids.get(seg["to_leaf"]), "axis": normals.get(seg["to_leaf"]),
                    "waypoints": seg["waypoints"]})
    return out


def run(args: list[str]) -> dict:
    from leafprobe.config import PlanParams
    from leafprobe.geometry import HeadKinematics, Workspace
    from leafprobe.planning import PlannerSettings, count_collisions, plan_leaves, plan_paper

    ap = argparse.ArgumentParser(prog="bench_plan")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--leaves", type=int, default=20)
    ap.add_argument("--kinds", nargs="+", default=["pilea", "chenopodium"])
    ap.add_argument("--source", choices=["gt", "recon"], default="gt",
                    help="gt: ground-truth leaves and mesh; recon: simulated scan -> reconstruct -> segment "
                         "(leaves and voxels from the real pipeline; collisions checked on the true mesh)")
    opts = ap.parse_args(args)
    if opts.source == "recon":
        return _run_recon(opts)
    params = PlanParams()
    rows = []
    for k, seed in enumerate(opts.seeds):
        kind = opts.kinds[k % len(opts.kinds)]
        plant, occ, truth = _twin(kind, seed, opts.leaves)
        s = PlannerSettings.from_params(params, center_xy=plant.center_m, speed_m_s=0.05)
        ids = [l.id for l in plant.leaves]
        C = np.array([l.centroid_m for l in plant.leaves])
        N = np.array([l.normal for l in plant.leaves])
        kw = dict(settings=s, workspace=Workspace(), kinematics=HeadKinematics(), occupancy=occ)
        t0, c0 = time.perf_counter(), time.process_time()
        best = plan_leaves(ids, C, N, order="optimal", **kw)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        base = plan_leaves(ids, C, N, order="baseline", **kw)
        azi = plan_leaves(ids, C, N, order="azimuth", **kw)
        cents = {i: c for i, c in zip(ids, C)}
        norms = {i: n / np.linalg.norm(n) for i, n in zip(ids, N)}
        head = dict(head_radius_m=s.head_radius_m, exempt_radius_m=s.target_exempt_radius_m)
        ours = count_collisions(_ours_as_checked(best, cents, norms), truth, **head)
        paper_segs = plan_paper(ids, C, N, center_xy=plant.center_m)
        paper = count_collisions(paper_segs, truth, **head)
        paper_leaves = len({sg["leaf_id"] for sg in paper_segs if sg["leaf_id"] is not None})
        rows.append({
            "kind": kind, "seed": seed, "leaves": len(ids), "reachable": len(best["targets"]),
            "unreachable_reasons": sorted({u["reason"] for u in best["unreachable"]}),
            "plan_s": round(wall, 3), "plan_cpu_s": round(cpu, 3),
            "length_optimal_m": best["path_length_m"], "length_baseline_m": base["path_length_m"],
            "length_azimuth_m": azi["path_length_m"],
            "ratio_opt_base": round(best["path_length_m"] / base["path_length_m"], 4) if base["path_length_m"] else None,
            "estimated_s": best["estimated_seconds"], "min_clearance_mm": best["min_clearance_mm"],
            "ours_colliding_segments": ours["colliding_segments"],
            "paper_leaves": paper_leaves, "paper_segments": paper["segments"],
            "paper_colliding_segments": paper["colliding_segments"],
            "paper_colliding_leaves": len(paper["colliding_leaves"]),
            "paper_min_distance_mm": paper["min_distance_mm"],
        })
    L = lambda key: float(sum(r[key] for r in rows))  # noqa: E731
    n_paper = sum(r["paper_leaves"] for r in rows)
    summary = {
        "plants": len(rows), "leaves_per_plant": opts.leaves,
        "plan_s_mean": round(float(np.mean([r["plan_s"] for r in rows])), 3),
        "plan_s_max": round(float(np.max([r["plan_s"] for r in rows])), 3),
        "plan_cpu_s_mean": round(float(np.mean([r["plan_cpu_s"] for r in rows])), 3),
        "plan_cpu_s_max": round(float(np.max([r["plan_cpu_s"] for r in rows])), 3),
        "reachable_fraction": round(sum(r["reachable"] for r in rows) / sum(r["leaves"] for r in rows), 3),
        "ratio_opt_base_total": round(L("length_optimal_m") / L("length_baseline_m"), 4),
        "ratio_opt_base_mean": round(float(np.mean([r["ratio_opt_base"] for r in rows])), 4),
        "ratio_opt_azimuth_total": round(L("length_optimal_m") / L("length_azimuth_m"), 4),
        "ours_colliding_segments": int(L("ours_colliding_segments")),
        "paper_plants_with_collision": sum(r["paper_colliding_segments"] > 0 for r in rows),
        "paper_colliding_leaves": int(L("paper_colliding_leaves")),
        "paper_leaves_planned": n_paper,
        "paper_colliding_leaf_fraction": round(L("paper_colliding_leaves") / n_paper, 3) if n_paper else None,
        "paper_colliding_segment_fraction": round(L("paper_colliding_segments") / L("paper_segments"), 3),
    }
    return {"summary": summary, "plants": rows}


def _run_recon(opts) -> dict:
    """Plans from the real upstream outputs, judged against the digital twin's true geometry."""
    import shutil
    import tempfile
    from pathlib import Path

    from leafprobe.artifacts import read_plan
    from leafprobe.config import Config
    from leafprobe.perception._reconstruct import reconstruct
    from leafprobe.perception._segment import segment
    from leafprobe.planning import count_collisions, plan, plan_paper
    from leafprobe.planning._plan import read_leaves
    from leafprobe.store import open_scan
    from leafprobe.testing import make_test_scan

    cfg = Config()
    rows = []
    root = Path(tempfile.mkdtemp(prefix="bench_plan_"))
    try:
        for k, seed in enumerate(opts.seeds):
            kind = opts.kinds[k % len(opts.kinds)]
            path = make_test_scan(root / f"{kind}{seed}", kind, seed, leaves=opts.leaves, scale=0.5)
            scan = open_scan(path)
            reconstruct(scan, cfg)
            segment(scan, cfg)
            t0, c0 = time.perf_counter(), time.process_time()
            plan(scan, cfg)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            result = read_plan(scan).model_dump(mode="json", by_alias=True)
            ids, C, N = read_leaves(scan)
            _, _, truth = _twin(kind, seed, opts.leaves)
            s = cfg.plan
            head = dict(head_radius_m=s.head_radius_m, exempt_radius_m=s.target_exempt_radius_m)
            cents = {i: c for i, c in zip(ids, C)}
            norms = {i: n / np.linalg.norm(n) for i, n in zip(ids, N) if np.all(np.isfinite(n))}
            ours = count_collisions(_ours_as_checked(result, cents, norms), truth, **head)
            paper = count_collisions(plan_paper(ids, C, N, center_xy=cfg.scan.center_m), truth, **head)
            rows.append({"kind": kind, "seed": seed, "segmented_leaves": len(ids), "reachable": len(result["targets"]),
                         "plan_s": round(wall, 3), "plan_cpu_s": round(cpu, 3),
                         "length_m": result["path_length_m"], "min_clearance_mm_recon": result["min_clearance_mm"],
                         "ours_colliding_segments_truth": ours["colliding_segments"],
                         "ours_min_distance_mm_truth": ours["min_distance_mm"],
                         "paper_colliding_segments_truth": paper["colliding_segments"],
                         "paper_colliding_leaves_truth": len(paper["colliding_leaves"])})
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return {"summary": {"plants": len(rows),
                        "ours_colliding_segments_truth": sum(r["ours_colliding_segments_truth"] for r in rows),
                        "paper_colliding_segments_truth": sum(r["paper_colliding_segments_truth"] for r in rows),
                        "reachable_fraction": round(sum(r["reachable"] for r in rows) /
                                                    max(1, sum(r["segmented_leaves"] for r in rows)), 3)},
            "plants": rows}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(sys.argv[1:]), indent=1))
