"""The planner: leaf poses, approach corridors, global moves, leaf order, assembled into a plan.

numpy in, plan dict out (no files). :func:`plan_leaves` takes plain arrays plus a
:class:`PlannerSettings` of plain numbers (built from the ``[plan]`` configuration section by
:meth:`PlannerSettings.from_params`).

Per leaf (centroid C, outward unit normal n):

1. sensor pose S on the normal (:func:`~leafprobe.planning._poses.sensor_pose`), photo pose P on
   the normal or, if that is blocked, on a direction in a cone around it;
2. an entry point E on the avoidance circle (r_avoid) at some azimuth and height, and an approach
   curve E -> Q -> P (Q a short lead-in along the approach direction) that keeps the head sphere
   clear of the occupancy; the final leg P -> S is straight;
3. the plan per leaf: ``approach`` E -> P (photo; then the sensor flip), ``approach`` P -> S
   (measure), ``retreat`` S -> P (unflip), ``retreat`` P -> E; ``global`` moves join the entry
   points (and the home position) around the keep-out.

Clearance rule (checked on every leg, densified to ``check_step_m``): the distance from the gimbal
centre to the occupancy is at least ``head_radius_m + clearance_m`` (the head as a sphere that
contains it in every pan/tilt, so aiming and the sensor flip at any waypoint are safe), except on
the final legs (P <-> S), whose end is the final standoff. There the orientation is fixed (the
sensor angles, boresight n), the target leaf itself is excluded (occupied points within
``target_exempt_radius_m`` of C do not count; with ``target_exempt_half_thickness_m`` only
those near its tangent plane, so other leaves above or below still count, which rejects most
cupped or folded leaves, hence off by default) and the margin is ``final_margin_m`` (15 mm:
the carved reconstruction of the twin misses up to ~14 mm of some leaf edges): the head,
modelled as a capsule (``head_model="capsule"``: radius ``capsule_radius_m``, ending at the
sensor face and reaching ``capsule_back_m`` behind it on the camera side) or as the sphere, keeps that much from every *other* part
of the plant. Along a final leg the head moves on a straight line towards (or away from) C, so
it comes closer than the clearance to the target only at its final standoff. ``min_clearance_mm``
is the smallest surface gap of the head model over all legs (on final legs, to the other parts).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import NoCollisionFreePathError
from leafprobe.geometry import HeadKinematics, Workspace, boresight
from leafprobe.planning._keepout import KeepOut, inside
from leafprobe.planning._occupancy import Occupancy, densify
from leafprobe.planning._order import solve_order, tour_cost
from leafprobe.planning._paths import Route, dedupe, polyline_length, route, sample_curve
from leafprobe.planning._poses import cone_directions, photo_pose, sensor_gap, sensor_pose, unit_normal

logger = logging.getLogger(__name__)

__all__ = ["PlannerSettings", "LeafPlan", "plan_leaves", "move_seconds"]

#: Reasons a leaf is unreachable (``unreachable[*].reason``).
REASONS = ("invalid_input", "invalid_normal", "below_plant", "outside_workspace", "head_collision",
           "no_approach", "no_global_path")


@dataclass(frozen=True)
class PlannerSettings:
    """Plain-number settings of the planner (see ``PlanParams`` for the meaning of each)."""

    keepout: KeepOut = field(default_factory=KeepOut)
    avoid_radius_m: float = 0.25
    mid_raise_m: float = 0.03
    waypoints: int = 12
    head_radius_m: float = 0.035
    clearance_m: float = 0.01
    photo_distance_m: float = 0.09
    photo_reference: str = "lens"
    sensor_gap_m: float = 0.005
    approach_lead_m: float = 0.03
    cone_deg: float = 30.0
    cone_rings: int = 2
    cone_per_ring: int = 8
    target_exempt_radius_m: float = 0.06
    target_exempt_half_thickness_m: float | None = None
    head_model: str = "capsule"
    capsule_radius_m: float = 0.02
    capsule_back_m: float = 0.035
    final_margin_m: float = 0.015
    check_step_m: float = 0.005
    home_m: tuple[float, float, float] | None = (0.0, 0.0, 0.0)  # CNC position
    return_home: bool = True
    exact_order_max: int = 11
    speed_m_s: float = 0.05
    accel_m_s2: float = 0.2
    gimbal_speed_rad_s: float = 1.0
    settle_s: float = 3.0
    measure_s: float = 20.0
    entry_azimuths_deg: tuple[float, ...] = (0, 30, -30, 60, -60, 90, -90, 135, -135, 180)
    entry_dz_m: tuple[float, ...] = (0.0, 0.05, 0.10, 0.15, 0.25, 0.35)

    @property
    def required_m(self) -> float:
        """Minimum distance from the gimbal centre to the occupancy, metres."""
        return self.head_radius_m + self.clearance_m

    @classmethod
    def from_params(cls, params, *, center_xy: tuple[float, float], speed_m_s: float) -> "PlannerSettings":
        """From a ``PlanParams`` section, the keep-out centre and the CNC feed."""
        return cls(
            keepout=KeepOut(tuple(center_xy), params.keepout_radius_m, tuple(params.keepout_z_m)),
            avoid_radius_m=params.avoid_radius_m, mid_raise_m=params.mid_raise_m,
            waypoints=params.waypoints_per_segment, head_radius_m=params.head_radius_m,
            clearance_m=params.clearance_m, photo_distance_m=params.photo_distance_m,
            photo_reference=params.photo_reference, sensor_gap_m=params.sensor_gap_m,
            approach_lead_m=params.approach_lead_m, cone_deg=params.approach_cone_deg,
            target_exempt_radius_m=params.target_exempt_radius_m,
            target_exempt_half_thickness_m=params.target_exempt_half_thickness_m, check_step_m=params.check_step_m,
            head_model=params.final_head_model, capsule_radius_m=params.capsule_radius_m,
            capsule_back_m=params.capsule_back_m, final_margin_m=params.final_margin_m,
            home_m=None if params.home_m is None else tuple(params.home_m),
            return_home=params.return_home, exact_order_max=params.exact_order_max,
            speed_m_s=speed_m_s, accel_m_s2=params.accel_m_s2,
            gimbal_speed_rad_s=params.gimbal_speed_rad_s, settle_s=params.settle_s,
            measure_s=params.measure_s,
        )


@dataclass
class LeafPlan:
    """One reachable leaf: its poses and its four local legs (gimbal-centre waypoints, metres)."""

    leaf_id: int
    centroid: NDArray[np.float64]
    normal: NDArray[np.float64]
    photo: tuple[NDArray[np.float64], float, float]
    sensor: tuple[NDArray[np.float64], float, float]
    gap_m: float
    entry: NDArray[np.float64]
    approach: NDArray[np.float64]  # E -> P
    final: NDArray[np.float64]  # P -> S
    direction: NDArray[np.float64]
    others: Occupancy | None = None  # the occupancy without the target leaf (final legs)


def move_seconds(length_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """Duration (s) of a rest-to-rest move of ``length_m`` with a trapezoid speed profile."""
    if length_m <= 0:
        return 0.0
    if length_m < speed_m_s ** 2 / accel_m_s2:
        return 2.0 * math.sqrt(length_m / accel_m_s2)
    return length_m / speed_m_s + speed_m_s / accel_m_s2


def _clear(occ: Occupancy | None, pts: NDArray, need: float) -> tuple[bool, float]:
    if occ is None or not len(occ):
        return True, math.inf
    d = occ.distance(pts, upper_m=need + 0.05)
    m = float(d.min())
    return m >= need, m


def capsule_axis(pts: NDArray, axis: NDArray, s: PlannerSettings, optic_offset_m: float) -> tuple[NDArray, NDArray]:
    """End points of the head capsule's axis at gimbal centres ``pts`` with boresight ``axis``.

    The capsule (radius r = ``capsule_radius_m``) ends exactly at the sensor face, ``optic_offset_m``
    behind G (axis end ``G - (optic_offset_m - r) u``), and reaches ``capsule_back_m`` in front of
    G on the camera side (axis end ``G + (capsule_back_m - r) u``).
    """
    u = np.asarray(axis, dtype=float)
    r = s.capsule_radius_m
    return pts - max(optic_offset_m - r, 0.0) * u, pts + max(s.capsule_back_m - r, 0.0) * u


def final_clearance(others: Occupancy | None, pts: NDArray, axis: NDArray, s: PlannerSettings,
                    optic_offset_m: float = 0.025) -> NDArray:
    """Surface clearance (metres; negative = contact) of the head at points of a final leg.

    The head is the capsule of :func:`capsule_axis` (``head_model="capsule"``) or the sphere of
    ``head_radius_m`` around G; ``others`` is the occupancy without the target leaf; ``axis`` is
    the boresight at the sensor angles (the leaf normal).
    """
    pts = np.atleast_2d(pts)
    if others is None or not len(others):
        return np.full(len(pts), math.inf)
    if s.head_model == "capsule":
        a, b = capsule_axis(pts, axis, s, optic_offset_m)
        return others.segment_distance(a, b, upper_m=s.capsule_radius_m + 0.05) - s.capsule_radius_m
    return others.distance(pts, upper_m=s.head_radius_m + 0.05) - s.head_radius_m


def _two_piece(e: NDArray, q: NDArray, p: NDArray, n: int) -> NDArray:
    """``n`` waypoints on the polyline E -> Q -> P that include Q (so the moves follow it exactly)."""
    l1, l2 = float(np.linalg.norm(q - e)), float(np.linalg.norm(p - q))
    if l2 < 1e-6 or l1 < 1e-6:
        return sample_curve(dedupe(np.stack([e, p])), n, kind="linear")
    k1 = int(np.clip(round((n - 1) * l1 / (l1 + l2)), 1, n - 2))  # segments on E -> Q
    a = e + np.linspace(0.0, 1.0, k1 + 1)[:, None] * (q - e)
    b = q + np.linspace(0.0, 1.0, n - k1)[1:, None] * (p - q)
    return np.concatenate([a, b])


def _plan_one(leaf_id: int, c: NDArray, n: NDArray, s: PlannerSettings, ws: Workspace,
              kin: HeadKinematics, occ: Occupancy | None) -> LeafPlan | tuple[str, str]:
    """Poses and approach for one leaf, or (reason, message)."""
    ko = s.keepout
    need = s.required_m
    cnc_ok = lambda g: bool(ws.contains(kin.cnc_position(g))[0])  # noqa: E731
    axis_az = float(ko.azimuth(c)[0]) if ko.radial(c)[0] > 1e-6 else 0.0
    # the head faces the plant axis at gimbal lock (vertical normal)
    pan_hint = axis_az + math.pi
    sg, span, stilt = sensor_pose(c, n, gap_m=s.sensor_gap_m, optic_offset_m=kin.optic_offset_m,
                                  pan_hint=pan_hint)
    if not cnc_ok(sg):
        return ("outside_workspace",
                f"the sensor pose {np.round(sg, 3).tolist()} m lies outside the CNC workspace")
    others = None if occ is None else occ.excluding(c, s.target_exempt_radius_m, normal=n,
                                                    half_thickness_m=s.target_exempt_half_thickness_m)
    gap = float(final_clearance(others, sg[None], n, s, kin.optic_offset_m)[0])
    if gap < s.final_margin_m:
        return ("head_collision",
                f"at the sensor pose the head ({s.head_model}) would come within {gap * 1000:.0f} mm of "
                f"another part of the plant (needs {s.final_margin_m * 1000:.0f} mm)")
    reasons = []
    z_top = float(ws.bounds[2, 1])
    for d in cone_directions(n, s.cone_deg, rings=s.cone_rings, per_ring=s.cone_per_ring):
        pg, ppan, ptilt = photo_pose(c, d, distance_m=s.photo_distance_m, reference=s.photo_reference,
                                     optic_offset_m=kin.optic_offset_m, pan_hint=pan_hint)
        if not cnc_ok(pg):
            reasons.append("outside_workspace")
            continue
        ok, _ = _clear(occ, pg[None], need)
        if not ok:
            reasons.append("head_collision")
            continue
        final = sample_curve(np.stack([pg, sg]), s.waypoints, kind="linear")
        if np.min(final_clearance(others, densify(final, s.check_step_m), n, s, kin.optic_offset_m)) < s.final_margin_m:
            reasons.append("head_collision")
            continue
        q = pg + s.approach_lead_m * d
        if not cnc_ok(q):
            q = pg
        # entry candidates on the avoidance circle, nearest first
        p_az = float(ko.azimuth(pg)[0]) if ko.radial(pg)[0] > 1e-3 else axis_az
        # all candidates at once: E -> Q straight (the box is convex, so a segment between two
        # points inside stays inside), Q -> P shared
        E = np.array([(ko.center_xy[0] + s.avoid_radius_m * math.cos(p_az + math.radians(daz)),
                       ko.center_xy[1] + s.avoid_radius_m * math.sin(p_az + math.radians(daz)),
                       min(q[2] + dz, z_top))
                      for daz in s.entry_azimuths_deg for dz in s.entry_dz_m])
        cost = np.linalg.norm(E - q, axis=1)
        E = E[np.argsort(cost, kind="stable")]
        E = E[ws.contains(kin.cnc_position(E))]
        if len(E) == 0:
            reasons.append("no_approach")
            continue
        ok, _ = _clear(occ, densify(np.stack([q, pg]), s.check_step_m), need)
        if not ok:
            reasons.append("no_approach")
            continue
        m1 = int(math.ceil(float(np.max(np.linalg.norm(E - q, axis=1))) / s.check_step_m)) + 1
        t = np.linspace(0.0, 1.0, m1)
        pts = E[:, None, :] + t[None, :, None] * (q - E)[:, None, :]
        if occ is not None and len(occ):
            dmin = occ.distance(pts.reshape(-1, 3), upper_m=need + 0.05).reshape(len(E), m1).min(axis=1)
            good = np.flatnonzero(dmin >= need)
        else:
            good = np.arange(len(E))
        if len(good):
            e = E[good[0]]
            w = _two_piece(e, q, pg, s.waypoints)
            return LeafPlan(leaf_id, c, n, (pg, ppan, ptilt), (sg, span, stilt),
                            sensor_gap(sg - kin.optic_offset_m * boresight(span, stilt),
                                       -boresight(span, stilt), c, n),
                            e, w, final, d, others)
        reasons.append("no_approach")
    if reasons and all(r == "outside_workspace" for r in reasons):
        return ("outside_workspace", "every photo pose (normal and cone) lies outside the CNC workspace")
    if "no_approach" in reasons:
        return ("no_approach", "no collision-free approach from the avoidance circle to the photo pose "
                f"(normal and {s.cone_deg:g} degree cone tried)")
    return ("head_collision", "the head would hit the plant at every photo pose or on the final leg "
            f"(normal and {s.cone_deg:g} degree cone tried)")


def _segment(kind: str, frm, to, w: NDArray, to_pose: str) -> dict:
    return {"kind": kind, "from_leaf": frm, "to_leaf": to, "to_pose": to_pose,
            "waypoints": np.round(np.asarray(w, dtype=float), 6).tolist()}


def plan_leaves(leaf_ids: Sequence[int], centroids: ArrayLike, normals: ArrayLike, *,
                settings: PlannerSettings, workspace: Workspace, kinematics: HeadKinematics,
                occupancy: Occupancy | None = None, order: str = "optimal") -> dict:
    """Plan photo and sensor visits to leaves, collision-free, in an optimised order.

    Parameters
    ----------
    leaf_ids : sequence of int
        Leaf ids.
    centroids : (N, 3) array_like
        Leaf centroids (points on the leaf surface), metres, world frame.
    normals : (N, 3) array_like
        Outward (upper-side) leaf normals, world frame; need not be unit; NaN marks a bad leaf.
    settings : PlannerSettings
    workspace : Workspace
        CNC workspace; applied to ``kinematics.cnc_position`` of every gimbal-centre point.
    kinematics : HeadKinematics
        Head model (mount and optic offsets).
    occupancy : Occupancy, optional
        Reconstructed plant; without it only the keep-out is avoided (no clearance guarantee).
    order : {"optimal", "baseline", "azimuth"}
        Leaf order: minimal total travel, leaf ids, or azimuth around the plant axis.

    Returns
    -------
    dict
        ``targets``, ``segments``, ``unreachable``, ``path_length_m``, ``estimated_seconds``,
        ``min_clearance_mm`` (see ``docs/architecture.md``).
    """
    if order not in ("optimal", "baseline", "azimuth"):
        raise ValueError(f"order must be 'optimal', 'baseline' or 'azimuth', got {order!r}")
    s = settings
    ko = s.keepout
    # gimbal centres live in the CNC workspace shifted by the mount offset
    off = np.asarray(kinematics.mount_offset_m, dtype=float)
    b = workspace.bounds + off[:, None]
    ws_g = Workspace(tuple(b[0]), tuple(b[1]), tuple(b[2]))
    ko_head = ko.inflated(s.head_radius_m)
    ids = [int(i) for i in leaf_ids]
    C = np.asarray(centroids, dtype=float).reshape(-1, 3)
    N = np.asarray(normals, dtype=float).reshape(-1, 3)
    if not (len(ids) == len(C) == len(N)):
        raise ValueError(f"leaf_ids, centroids and normals differ in length: {len(ids)}, {len(C)}, {len(N)}")
    unreachable: list[dict] = []
    plans: list[LeafPlan] = []
    for lid, c, nrm in zip(ids, C, N):
        if not np.all(np.isfinite(c)):
            unreachable.append({"leaf_id": lid, "reason": "invalid_input",
                                "message": f"leaf {lid}: centroid {c.tolist()} is not finite"})
            continue
        n = unit_normal(nrm)
        if n is None:
            unreachable.append({"leaf_id": lid, "reason": "invalid_normal",
                                "message": f"leaf {lid}: normal {nrm.tolist()} is NaN, infinite or zero; "
                                "re-run `leafprobe segment` or drop the leaf"})
            continue
        if c[2] < ko.z_m[0]:
            unreachable.append({"leaf_id": lid, "reason": "below_plant",
                                "message": f"leaf {lid}: centroid z = {c[2]:.3f} m is below the plant base "
                                f"(keep-out bottom {ko.z_m[0]:.3f} m): not a leaf of this plant"})
            continue
        if not workspace.contains(kinematics.cnc_position(c))[0]:
            unreachable.append({"leaf_id": lid, "reason": "outside_workspace",
                                "message": f"leaf {lid}: centroid {np.round(c, 3).tolist()} m lies outside "
                                "the CNC workspace"})
            continue
        res = _plan_one(lid, c, n, s, workspace, kinematics, occupancy)
        if isinstance(res, tuple):
            unreachable.append({"leaf_id": lid, "reason": res[0], "message": f"leaf {lid}: {res[1]}"})
        else:
            plans.append(res)
    for u in unreachable:
        logger.warning("%s", u["message"])

    # ---- global moves between entry points (node 0 = home)
    home = None if s.home_m is None else kinematics.gimbal_centre(s.home_m)
    if home is not None and inside(home[None], ko_head)[0]:
        raise NoCollisionFreePathError(f"home position {home.tolist()} m lies inside the keep-out; move it out")
    nodes = [home] + [p.entry for p in plans]
    m = len(nodes)
    cost = np.full((m, m), math.inf)
    routes: dict[tuple[int, int], Route] = {}
    np.fill_diagonal(cost, 0.0)
    for i in range(m):
        for j in range(i + 1, m):
            if nodes[i] is None:
                cost[i, j] = cost[j, i] = 0.0
                continue
            try:
                r = route(nodes[i], nodes[j], keepout=ko_head, workspace=ws_g,
                          avoid_radius_m=s.avoid_radius_m, raise_m=s.mid_raise_m, n_waypoints=s.waypoints,
                          occupancy=occupancy, required_m=s.required_m, step_m=s.check_step_m)
            except NoCollisionFreePathError:
                continue
            routes[(i, j)] = r
            cost[i, j] = cost[j, i] = r.length_m
    if home is not None and not s.return_home:
        cost[:, 0] = 0.0
    # leaves with no global route from home are unreachable
    if home is not None:
        bad = [k for k in range(1, m) if not math.isfinite(cost[0, k])]
        for k in bad:
            p = plans[k - 1]
            unreachable.append({"leaf_id": p.leaf_id, "reason": "no_global_path",
                                "message": f"leaf {p.leaf_id}: no collision-free move from home to its entry point"})
        if bad:
            keep = [0] + [k for k in range(1, m) if k not in bad]
            remap = {old: new for new, old in enumerate(keep)}
            plans = [plans[k - 1] for k in keep[1:]]
            cost = cost[np.ix_(keep, keep)]
            routes = {(remap[a], remap[b]): r for (a, b), r in routes.items() if a in remap and b in remap}
            m = len(keep)
    if home is None:
        cost[0, :] = 0.0
        cost[:, 0] = 0.0

    if order == "baseline":
        seq = sorted(range(1, m), key=lambda k: plans[k - 1].leaf_id)
    elif order == "azimuth":
        seq = sorted(range(1, m), key=lambda k: (float(ko.azimuth(plans[k - 1].centroid)[0]),
                                                 plans[k - 1].centroid[2]))
    else:
        base = sorted(range(1, m), key=lambda k: float(ko.azimuth(plans[k - 1].centroid)[0]))
        seq = solve_order(cost, exact_max=s.exact_order_max, baseline=base)
        if tour_cost(cost, seq) > tour_cost(cost, base):
            seq = base

    def glob(i: int, j: int) -> NDArray | None:
        if (i, j) in routes:
            return routes[(i, j)].waypoints
        if (j, i) in routes:
            return routes[(j, i)].waypoints[::-1]
        return None

    segments: list[dict] = []
    targets: list[dict] = []
    prev_node, prev_leaf = 0, None
    for k in seq:
        p = plans[k - 1]
        w = glob(prev_node, k)
        if w is None and not (prev_node == 0 and home is None):
            # no collision-free move from the previous entry (rare): skip this leaf, say so
            unreachable.append({"leaf_id": p.leaf_id, "reason": "no_global_path",
                                "message": f"leaf {p.leaf_id}: no collision-free move from the previous "
                                "stop to its entry point"})
            logger.warning("%s", unreachable[-1]["message"])
            continue
        if w is not None and polyline_length(w) > 1e-9:
            segments.append(_segment("global", prev_leaf, p.leaf_id, w, "entry"))
        segments.append(_segment("approach", p.leaf_id, p.leaf_id, p.approach, "photo"))
        segments.append(_segment("approach", p.leaf_id, p.leaf_id, p.final, "sensor"))
        segments.append(_segment("retreat", p.leaf_id, p.leaf_id, p.final[::-1], "photo"))
        segments.append(_segment("retreat", p.leaf_id, p.leaf_id, p.approach[::-1], "entry"))
        pg, ppan, ptilt = p.photo
        sg, span, stilt = p.sensor
        targets.append({
            "leaf_id": p.leaf_id,
            "photo": {"position": np.round(pg, 6).tolist(), "pan": ppan, "tilt": ptilt},
            "sensor": {"position": np.round(sg, 6).tolist(), "pan": span, "tilt": stilt},
            "sensor_gap_mm": round(p.gap_m * 1000.0, 3),
        })
        prev_node, prev_leaf = k, p.leaf_id
    if home is not None and s.return_home and seq:
        w = glob(prev_node, 0)
        if w is not None and polyline_length(w) > 1e-9:
            segments.append(_segment("global", prev_leaf, None, w, "home"))

    # ---- totals
    length = 0.0
    seconds = 0.0
    for seg in segments:
        L = polyline_length(seg["waypoints"])
        length += L
        seconds += move_seconds(L, s.speed_m_s, s.accel_m_s2)
    seconds += len(targets) * (2 * s.settle_s + s.measure_s + 2 * math.pi / s.gimbal_speed_rad_s)
    min_clear = None
    if occupancy is not None and len(occupancy) and segments:
        worst = math.inf
        by_id = {p.leaf_id: p for p in plans}
        for seg in segments:
            pts = densify(np.asarray(seg["waypoints"]), s.check_step_m)
            final_leg = seg["to_pose"] == "sensor" or (seg["kind"] == "retreat" and seg["to_pose"] == "photo")
            if final_leg:
                p = by_id[seg["to_leaf"]]
                d = final_clearance(p.others, pts, p.normal, s, kinematics.optic_offset_m)
            else:
                d = occupancy.distance(pts, upper_m=10.0) - s.head_radius_m
            worst = min(worst, float(d.min()))
        min_clear = round(worst * 1000.0, 3) if math.isfinite(worst) else None
    return {
        "targets": targets,
        "segments": segments,
        "unreachable": unreachable,
        "path_length_m": round(length, 6),
        "estimated_seconds": round(seconds, 3),
        "min_clearance_mm": min_clear,
    }
