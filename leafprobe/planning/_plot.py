"""``plan.png``: top and side views of a plan (keep-out, cloud, leaves with normals, paths), and a
close-up side view of the plant with the local legs (photo -> sensor) and the measured spots."""

from __future__ import annotations

import io
import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["plot_plan"]

_COLOURS = {"global": "tab:blue", "approach": "tab:green", "retreat": "tab:orange"}


def plot_plan(plan: dict, *, centroids: ArrayLike, normals: ArrayLike, keepout_center_xy: tuple[float, float],
              keepout_radius_m: float, keepout_z_m: tuple[float, float], avoid_radius_m: float,
              cloud: ArrayLike | None = None, max_cloud_points: int = 4000) -> bytes:
    """PNG bytes of the plan seen from above (x, y), from the side (x, z) and, close up, the plant
    from the side with the local legs of every reachable leaf (metres)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(18, 6), dpi=100)
    top, side, close = fig.subplots(1, 3)
    cx, cy = keepout_center_xy
    th = np.linspace(0, 2 * math.pi, 200)
    top.plot(cx + keepout_radius_m * np.cos(th), cy + keepout_radius_m * np.sin(th), "r-", lw=1, label="keep-out")
    top.plot(cx + avoid_radius_m * np.cos(th), cy + avoid_radius_m * np.sin(th), "r:", lw=1, label="avoidance circle")
    z0, z1 = keepout_z_m
    side.add_patch(matplotlib.patches.Rectangle((cx - keepout_radius_m, z0), 2 * keepout_radius_m, z1 - z0,
                                                fill=False, ec="r", lw=1))
    if cloud is not None:
        p = np.asarray(cloud, dtype=float).reshape(-1, 3)
        if len(p) > max_cloud_points:
            p = p[np.random.default_rng(0).choice(len(p), max_cloud_points, replace=False)]
        top.scatter(p[:, 0], p[:, 1], s=0.5, c="0.6", label="plant")
        side.scatter(p[:, 0], p[:, 2], s=0.5, c="0.6")
        close.scatter(p[:, 0], p[:, 2], s=1, c="0.6")
    c = np.asarray(centroids, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(c), axis=1) & np.all(np.isfinite(n), axis=1)
    c, n = c[ok], n[ok]
    if len(c):
        top.quiver(c[:, 0], c[:, 1], n[:, 0], n[:, 1], color="darkgreen", scale=20, width=0.003)
        side.quiver(c[:, 0], c[:, 2], n[:, 0], n[:, 2], color="darkgreen", scale=20, width=0.003)
        top.scatter(c[:, 0], c[:, 1], s=12, c="darkgreen", label="leaves")
        side.scatter(c[:, 0], c[:, 2], s=12, c="darkgreen")
    seen = set()
    for seg in plan.get("segments", []):
        w = np.asarray(seg["waypoints"], dtype=float)
        kind = seg["kind"]
        lab = kind if kind not in seen else None
        seen.add(kind)
        top.plot(w[:, 0], w[:, 1], "-", color=_COLOURS.get(kind, "k"), lw=0.8, marker=".", ms=2, label=lab)
        side.plot(w[:, 0], w[:, 2], "-", color=_COLOURS.get(kind, "k"), lw=0.8, marker=".", ms=2)
        if kind == "approach":
            close.plot(w[:, 0], w[:, 2], "-", color="tab:green" if seg["to_pose"] == "sensor" else "tab:olive",
                       lw=1.0, marker=".", ms=2)
    for t in plan.get("targets", []):
        p = t["photo"]["position"]
        top.annotate(str(t["leaf_id"]), (p[0], p[1]), fontsize=7)
        spots = np.array([q["point_m"] for q in t.get("locations") or [{"point_m": t["surface_m"]}]])
        close.scatter(spots[:, 0], spots[:, 2], s=10, c="m", zorder=3)
        close.annotate(str(t["leaf_id"]), (spots[0, 0], spots[0, 2]), fontsize=8, color="m")
    if cloud is not None and len(p := np.asarray(cloud, dtype=float).reshape(-1, 3)):
        lo, hi = p.min(axis=0) - 0.03, p.max(axis=0) + 0.06
        close.set_xlim(lo[0], hi[0])
        close.set_ylim(lo[2], hi[2])
    close.set_title("close up (x, z): legs to the sensor (green), spots (magenta)")
    close.set_xlabel("x (m)")
    close.set_ylabel("z (m)")
    close.set_aspect("equal")
    top.set_title("top view (x, y)")
    side.set_title("side view (x, z)")
    for ax, ylab in ((top, "y (m)"), (side, "z (m)")):
        ax.set_xlabel("x (m)")
        ax.set_ylabel(ylab)
        ax.set_aspect("equal", adjustable="datalim")
    top.legend(loc="upper right", fontsize=7)
    fig.suptitle(f"{len(plan.get('targets', []))} targets, {len(plan.get('unreachable', []))} unreachable, "
                 f"{plan.get('path_length_m', 0):.2f} m, {plan.get('estimated_seconds', 0):.0f} s")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
