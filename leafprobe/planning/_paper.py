"""The published planner, re-implemented as the baseline (Plant3DImager ``path_planner.py``).

From ``robotics.md`` §2.3: photo point ``C + 0.09 n`` (the gimbal centre; the camera offset is not
modelled), fluorescence point ``C + 0.03 n`` shifted -25 mm along the projection of world-up onto
the leaf plane (world x if the normal is vertical); a move whose straight line hits the keep-out
cylinder (50-sample test, radius 0.15 m, not inflated) goes through 2 points on the r = 0.25 m
avoidance circle on the shorter arc, otherwise through one midpoint raised 0.03 m; natural cubic
spline by chord length, 10 samples towards a leaf, 8 for the return, each clamped to the robot
limits x in [0, 0.76], y in [0, 0.72], z in [-0.315, 0]; leaves in the given order; nothing is
checked against the plant itself.

:func:`count_collisions` checks any plan's legs against the occupancy with the head sphere, which
is how the benchmark measures how often the published method would have hit the plant.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.geometry import wrap_angle
from leafprobe.planning._keepout import KeepOut, crosses_sampled
from leafprobe.planning._occupancy import Occupancy, densify
from leafprobe.planning._paths import dedupe, sample_curve
from leafprobe.planning._poses import unit_normal

__all__ = ["plan_paper", "count_collisions", "PAPER_LIMITS"]

#: Robot limits of the published planner, metres: (x, y, z) ranges.
PAPER_LIMITS = ((0.0, 0.76), (0.0, 0.72), (-0.315, 0.0))


def _clamp(w: NDArray) -> NDArray:
    lim = np.asarray(PAPER_LIMITS)
    return np.clip(w, lim[:, 0], lim[:, 1])


def _move(a: NDArray, b: NDArray, keepout: KeepOut, n: int) -> NDArray:
    if crosses_sampled(a, b, keepout, 50):
        ta = math.atan2(a[1] - keepout.center_xy[1], a[0] - keepout.center_xy[0])
        tb = math.atan2(b[1] - keepout.center_xy[1], b[0] - keepout.center_xy[0])
        dt = float(wrap_angle(tb - ta))
        pts = [a]
        for t in (1 / 3, 2 / 3):
            th = ta + t * dt
            pts.append(np.array([keepout.center_xy[0] + 0.25 * math.cos(th),
                                 keepout.center_xy[1] + 0.25 * math.sin(th), a[2] + t * (b[2] - a[2])]))
        pts.append(b)
        ctrl = np.stack(pts)
    else:
        mid = 0.5 * (a + b) + [0.0, 0.0, 0.03]
        ctrl = np.stack([a, mid, b])
    return _clamp(sample_curve(dedupe(ctrl), n, kind="cubic"))


def plan_paper(leaf_ids: Sequence[int], centroids: ArrayLike, normals: ArrayLike, *,
               center_xy: tuple[float, float] = (0.375, 0.35), start: ArrayLike = (0.0, 0.0, 0.0)
               ) -> list[dict]:
    """Segments of the published plan: ``{"kind", "leaf_id", "waypoints", "centroid"}``.

    ``kind`` is ``"global"`` (to a photo point or back to the start), ``"final"`` (photo point to
    fluorescence point and back). Leaves with a NaN normal or points outside the limits are
    skipped, as in the original.

    Parameters
    ----------
    leaf_ids : sequence of int
        The leaves, in the order given.
    centroids : array_like
        (N, 3) leaf centroids, world frame, metres.
    normals : array_like
        (N, 3) unit leaf normals.
    center_xy : (float, float)
        Axis of the keep-out cylinder, metres.
    start : array_like
        (3,) start position of the gimbal centre, metres.
    """
    keepout = KeepOut(tuple(center_xy), 0.15, (-0.315, 0.0))
    lim = np.asarray(PAPER_LIMITS)
    cur = np.asarray(start, dtype=float)
    segs: list[dict] = []
    for lid, c, nrm in zip(leaf_ids, np.asarray(centroids, float), np.asarray(normals, float)):
        n = unit_normal(nrm)
        if n is None or not np.all(np.isfinite(c)):
            continue
        photo = c + 0.09 * n
        up = np.array([0.0, 0.0, 1.0]) - n[2] * n
        up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-6 else np.array([1.0, 0.0, 0.0])
        fluo = c + 0.03 * n - 0.025 * up
        if np.any(photo < lim[:, 0]) or np.any(photo > lim[:, 1]) or np.any(fluo < lim[:, 0]) \
                or np.any(fluo > lim[:, 1]):
            continue
        segs.append({"kind": "global", "leaf_id": int(lid), "centroid": c,
                     "waypoints": _move(cur, photo, keepout, 10)})
        line = np.linspace(0.0, 1.0, 10)[:, None]
        segs.append({"kind": "final", "leaf_id": int(lid), "centroid": c, "axis": n,
                     "waypoints": photo + line * (fluo - photo)})
        segs.append({"kind": "final", "leaf_id": int(lid), "centroid": c, "axis": n,
                     "waypoints": fluo + line * (photo - fluo)})
        cur = photo
    segs.append({"kind": "global", "leaf_id": None, "centroid": None,
                 "waypoints": _move(cur, np.asarray(start, dtype=float), keepout, 8)})
    return segs


def count_collisions(segments: Sequence[dict], occupancy: Occupancy, *, head_radius_m: float,
                     exempt_radius_m: float, exempt_half_thickness_m: float | None = None,
                     capsule_radius_m: float | None = None, capsule_front_m: float = 0.025,
                     capsule_back_m: float = 0.035, step_m: float = 0.005) -> dict:
    """Check legs against the occupancy with the head as a sphere of ``head_radius_m``.

    Parameters
    ----------
    segments : sequence of dict
        Each with ``waypoints`` (M, 3) metres, ``kind`` and, for final legs (``"final"``, or
        an approach/retreat ending at the sensor/photo pose), the target ``centroid``: within
        ``exempt_radius_m`` of it (and ``exempt_half_thickness_m`` of the plane normal to the
        segment's ``axis``, when given) the target leaf is not an obstacle; with ``capsule_radius_m``,
        final legs carrying an ``axis`` (the boresight) use the capsule head model there (ending
        ``capsule_front_m`` from G at the sensor face, ``capsule_back_m`` on the camera side).
    occupancy : Occupancy
        The reconstructed plant.
    head_radius_m : float
        Radius of the head's sphere, metres.
    exempt_radius_m : float
        Radius of the ball around a leg's target leaf that is not counted, metres.
    exempt_half_thickness_m : float, optional
        Half thickness of the exempt slab along the leaf normal, metres (default: a ball).
    capsule_radius_m : float, optional
        Check with a capsule of this radius along the boresight instead of the sphere, metres.
    capsule_front_m : float
        Capsule length in front of the gimbal centre, metres.
    capsule_back_m : float
        Capsule length behind the gimbal centre, metres.
    step_m : float
        Sampling step along each leg, metres.

    Returns
    -------
    dict
        ``segments`` (checked), ``colliding_segments``, ``colliding_leaves`` (sorted ids),
        ``min_distance_mm`` (gimbal centre to plant, minus the head radius; negative = contact).
    """
    hits = 0
    leaves: set[int] = set()
    worst = math.inf
    for seg in segments:
        occ = occupancy
        final = seg.get("centroid") is not None and seg.get("kind") == "final"
        if final:
            occ = occupancy.excluding(seg["centroid"], exempt_radius_m, normal=seg.get("axis"),
                                      half_thickness_m=exempt_half_thickness_m if seg.get("axis") is not None
                                      else None, conservative=False)
        pts = densify(np.asarray(seg["waypoints"], dtype=float), step_m)
        if final and capsule_radius_m is not None and seg.get("axis") is not None:
            u = np.asarray(seg["axis"], dtype=float)
            r = capsule_radius_m
            a, b = pts - max(capsule_front_m - r, 0.0) * u, pts + max(capsule_back_m - r, 0.0) * u
            m = float(occ.segment_distance(a, b, upper_m=10.0, step_m=0.001).min()) - capsule_radius_m
        else:
            m = float(occ.distance(pts, upper_m=10.0).min()) - head_radius_m
        worst = min(worst, m)
        if m < 0:
            hits += 1
            if seg.get("leaf_id") is not None:
                leaves.add(int(seg["leaf_id"]))
    return {"segments": len(segments), "colliding_segments": hits, "colliding_leaves": sorted(leaves),
            "min_distance_mm": round(worst * 1000.0, 2) if math.isfinite(worst) else None}
