"""Properties of whole plans on simulated plants (hypothesis), bad input, the runner and the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from leafprobe.config import PlanParams
from leafprobe.geometry import CameraIntrinsics, HeadKinematics, Workspace
from leafprobe.planning import KeepOut, PlannerSettings, crosses_exact, plan_leaves
from leafprobe.planning._keepout import inside
from leafprobe.planning._occupancy import densify


INTR = CameraIntrinsics(1640, 1232, 1300.0, 1300.0, 819.5, 615.5)
TOL = 1e-6


def _brute_gap(q, a, b, r, cell_m):
    """Brute-force surface gap of capsules a[i] -> b[i] (radius r) to points q (cells of ``cell_m``)."""
    ab = b - a
    t = np.clip(np.einsum("mnk,mk->mn", q[None] - a[:, None], ab) / np.maximum((ab * ab).sum(1), 1e-18)[:, None], 0, 1)
    d = np.linalg.norm(q[None] - (a[:, None] + t[..., None] * ab[:, None]), axis=2)
    return d.min() - cell_m * math.sqrt(3) / 2 - r


def _head_gap(q, pts, pan, tilt, s, cell_m, top_z=None):
    """Smallest gap of the head model (bodies, and the mount rod up to ``top_z``) at gimbal centres ``pts``."""
    if len(q) == 0:
        return math.inf
    gaps = [_brute_gap(q, a, b, r, cell_m) for a, b, r in s.head.capsules(pts, pan, tilt)]
    if top_z is not None:
        top = pts.copy()
        top[:, 2] = top_z
        gaps.append(_brute_gap(q, pts, top, s.head.mount_radius_m, cell_m))
    return min(gaps)


def check_plan(plan, *, C, N, ids, s: PlannerSettings, ws: Workspace, kin: HeadKinematics, occ):
    """Assert every property of the issue on a plan (independently of the planner's own checks)."""
    assert set(plan) == {"targets", "segments", "unreachable", "path_length_m", "estimated_seconds",
                         "min_clearance_mm"}
    by_id = {i: (c, n / np.linalg.norm(n)) for i, c, n in zip(ids, C, N)}
    targets = {t["leaf_id"]: t for t in plan["targets"]}
    ko = s.keepout
    top_z = float(ws.bounds[2, 1]) + 0.05
    for seg in plan["segments"]:
        w = np.asarray(seg["waypoints"])
        assert 10 <= len(w) <= 12
        # every waypoint inside the workspace (as CNC positions)
        assert np.all(ws.contains(kin.cnc_position(w)))
        # no duplicate consecutive points
        assert np.all(np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-6)
        pts = densify(w, 0.002)
        if seg["kind"] == "global":
            # none inside the keep-out, neither waypoints nor the straight moves between them
            assert not inside(w, ko).any()
            assert not any(crosses_exact(p, q, ko) for p, q in zip(w[:-1], w[1:]))
            assert occ.distance(pts).min() >= s.required_m - 0.002 - TOL
            continue
        c, n = by_id[seg["to_leaf"]]
        t = targets[seg["to_leaf"]]
        final = seg["to_pose"] == "sensor" or (seg["kind"] == "retreat" and seg["to_pose"] == "photo")
        if final:
            # the whole head keeps the final margin from everything but the target leaf
            others = occ.points[np.linalg.norm(occ.points - c, axis=1) > s.target_exempt_radius_m]
            se = t["sensor"]
            gap = _head_gap(others, pts, se["pan"], se["tilt"], s, occ.cell_m, top_z)
            assert gap >= s.final_margin_m - 0.002 - TOL
            # it ends (or starts) at the sensor pose, coming in along the sensor axis
            end = w[-1] if seg["kind"] == "approach" else w[0]
            assert np.allclose(end, se["position"], atol=1e-6)
        else:
            ph = t["photo"]
            assert _head_gap(occ.points, pts, ph["pan"], ph["tilt"], s, occ.cell_m) >= s.clearance_m - 0.002 - TOL
            # where the head turns (the entry point) its swept sphere is clear
            entry = w[0] if seg["kind"] == "approach" else w[-1]
            assert occ.distance(entry[None]).min() >= s.required_m - 0.002 - TOL
    for t in plan["targets"]:
        c, n = by_id[t["leaf_id"]]
        ph = t["photo"]
        cam = kin.camera_pose(kin.cnc_position(ph["position"]), *kin.device_angles(ph["pan"], ph["tilt"]))
        uv, depth = cam.project(c[None], INTR)
        assert depth[0] > 0
        off = np.hypot((uv[0, 0] - INTR.cx) / INTR.fx, (uv[0, 1] - INTR.cy) / INTR.fy)
        assert math.degrees(math.atan(off)) <= 0.5
        lens = s.photo_distance_m - (kin.optic_offset_m if s.photo_reference == "gimbal" else 0.0)
        assert np.linalg.norm(cam.centre - c) == pytest.approx(lens, abs=1e-6)
        # the stereo partner: same angles, 10-20 mm aside, square to the boresight
        st_ = t["stereo"]
        base = np.asarray(st_["position"]) - np.asarray(ph["position"])
        assert 0.01 - TOL <= np.linalg.norm(base) <= 0.02 + TOL
        assert abs(base @ cam.forward) < 1e-6 and (st_["pan"], st_["tilt"]) == (ph["pan"], ph["tilt"])
        for pose in [t["sensor"]] + t["locations"]:
            aperture, axis = kin.sensor_ray(kin.cnc_position(pose["position"]),
                                            *kin.device_angles(pose["pan"], pose["tilt"]))
            assert math.degrees(math.acos(np.clip(axis @ -n, -1, 1))) <= s.tolerance_deg + 1e-6
            point = np.asarray(pose.get("point_m", c))
            gap = (point - aperture) @ n / (axis @ n)
            assert -TOL <= gap <= 0.005 + TOL
        se = t["sensor"]
        aperture, axis = kin.sensor_ray(kin.cnc_position(se["position"]), *kin.device_angles(se["pan"], se["tilt"]))
        assert t["sensor_gap_mm"] == pytest.approx((c - aperture) @ n / (axis @ n) * 1000, abs=1e-3)
        assert np.all(ws.contains(kin.cnc_position([ph["position"], se["position"], st_["position"]])))
    seen = [t["leaf_id"] for t in plan["targets"]] + [u["leaf_id"] for u in plan["unreachable"]]
    assert sorted(seen) == sorted(ids)
    for u in plan["unreachable"]:
        assert u["reason"] and u["message"] and "clearance_mm" in u


kinematics = st.sampled_from([
    HeadKinematics(),
    HeadKinematics(mount_offset_m=(0.0, 0.0, -0.01), pan_zero_rad=math.pi / 2, pan_sign=-1, tilt_zero_rad=-0.2),
])


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["pilea", "chenopodium"]), seed=st.integers(0, 1), leaves=st.sampled_from([4, 8]),
       tilt=st.floats(0, 25), spin=st.floats(0, 2 * math.pi), subset=st.randoms(use_true_random=False),
       kin=kinematics, reference=st.sampled_from(["lens", "gimbal"]),
       tolerance=st.sampled_from([0.0, 12.9, 30.0]))
def test_plans_on_random_plants_and_targets(make_twin, kind, seed, leaves, tilt, spin, subset, kin, reference,
                                            tolerance):
    plant, occ, _ = make_twin(kind, seed, leaves)
    ls = [l for l in plant.leaves if subset.random() < 0.8] or plant.leaves[:1]
    # random targets: the true leaves with their normals tipped by up to 25 degrees
    C, N = [], []
    for l in ls:
        n = l.normal
        e = np.cross(n, [1.0, 0, 0]) if abs(n[0]) < 0.9 else np.cross(n, [0, 1.0, 0])
        e /= np.linalg.norm(e)
        e = math.cos(spin) * e + math.sin(spin) * np.cross(n, e)
        a = math.radians(tilt)
        C.append(l.centroid_m)
        N.append(math.cos(a) * n + math.sin(a) * e)
    ids = [l.id for l in ls]
    s = PlannerSettings.from_params(PlanParams(photo_reference=reference, sensor_tolerance_deg=tolerance),
                                    center_xy=plant.center_m, speed_m_s=0.05)
    ws = Workspace()
    plan = plan_leaves(ids, C, N, settings=s, workspace=ws, kinematics=kin, occupancy=occ)
    check_plan(plan, C=np.array(C), N=np.array(N), ids=ids, s=s, ws=ws, kin=kin, occ=occ)
    assert plan["targets"], "at least one leaf of a small plant is reachable"


def test_optimal_order_is_never_longer(pilea):
    plant, occ, _ = pilea
    s = PlannerSettings.from_params(PlanParams(), center_xy=plant.center_m, speed_m_s=0.05)
    args = ([l.id for l in plant.leaves], [l.centroid_m for l in plant.leaves], [l.normal for l in plant.leaves])
    out = {o: plan_leaves(*args, settings=s, workspace=Workspace(), kinematics=HeadKinematics(), occupancy=occ,
                          order=o) for o in ("optimal", "baseline", "azimuth")}
    assert out["optimal"]["path_length_m"] <= out["baseline"]["path_length_m"] + 1e-9
    assert out["optimal"]["path_length_m"] <= out["azimuth"]["path_length_m"] + 1e-9
    assert [t["leaf_id"] for t in out["baseline"]["targets"]] == sorted(t["leaf_id"] for t in out["baseline"]["targets"])
    assert out["optimal"]["estimated_seconds"] > out["optimal"]["path_length_m"] / 0.05


def test_bad_input_is_reported_and_the_rest_planned(pilea, caplog):
    plant, occ, _ = pilea
    good = plant.leaves[:3]
    ids = [l.id for l in good] + [100, 101, 102, 103]
    C = [l.centroid_m for l in good] + [[0.375, 0.35, -0.40], [0.9, 0.35, -0.2], [0.40, 0.36, -0.2],
                                        [0.41, 0.30, -0.2]]
    N = [l.normal for l in good] + [[0, 0, 1.0], [0, 0, 1.0], [np.nan, 0, 1.0], [0, 0, 0]]
    s = PlannerSettings.from_params(PlanParams(), center_xy=plant.center_m, speed_m_s=0.05)
    plan = plan_leaves(ids, C, N, settings=s, workspace=Workspace(), kinematics=HeadKinematics(), occupancy=occ)
    reasons = {u["leaf_id"]: u["reason"] for u in plan["unreachable"]}
    assert reasons[100] == "below_plant" and reasons[101] == "outside_workspace"
    assert reasons[102] == "invalid_normal" and reasons[103] == "invalid_normal"
    assert "below the plant base" in caplog.text and "NaN" in caplog.text
    assert {t["leaf_id"] for t in plan["targets"]} | {u["leaf_id"] for u in plan["unreachable"]} == set(ids)
    assert plan["targets"]
    empty = plan_leaves([], np.zeros((0, 3)), np.zeros((0, 3)), settings=s, workspace=Workspace(),
                        kinematics=HeadKinematics(), occupancy=occ)
    assert empty["targets"] == [] and empty["segments"] == [] and empty["path_length_m"] == 0.0


def test_a_plate_above_blocks_the_mount_rod():
    # the head hangs from a vertical rod: a plate 16 cm above the leaf makes it unreachable, said so
    c = np.array([0.375, 0.30, -0.25])
    leaf = c + np.random.default_rng(0).uniform(-0.02, 0.02, (200, 3)) * [1, 1, 0]
    xs, ys = np.meshgrid(np.linspace(-0.03, 0.03, 13), np.linspace(-0.03, 0.03, 13))
    plate = np.stack([xs.ravel() + c[0], ys.ravel() + c[1], np.full(xs.size, c[2] + 0.16)], 1)
    from leafprobe.planning import Occupancy

    s = PlannerSettings(keepout=KeepOut((0.375, 0.35)))
    plan = plan_leaves([0], [c], [[0, 0, 1.0]], settings=s, workspace=Workspace(), kinematics=HeadKinematics(),
                       occupancy=Occupancy(np.concatenate([leaf, plate])))
    assert plan["targets"] == []
    (u,) = plan["unreachable"]
    assert u["reason"] == "head_collision" and u["clearance_mm"] < 0 and "sensor pose" in u["message"]


def test_a_blocked_normal_uses_the_cone():
    # a small ball beside the straight photo pose, where the tilt fork (along x here) reaches
    c = np.array([0.375, 0.30, -0.25])
    leaf = c + np.random.default_rng(0).uniform(-0.02, 0.02, (200, 3)) * [1, 1, 0]
    hoop = c + [-0.042, 0.0, 0.115] + np.random.default_rng(1).normal(0, 0.003, (50, 3))
    from leafprobe.planning import Occupancy

    occ = Occupancy(np.concatenate([leaf, hoop]))
    s = PlannerSettings(keepout=KeepOut((0.375, 0.35)))
    plan = plan_leaves([0], [c], [[0, 0, 1.0]], settings=s, workspace=Workspace(), kinematics=HeadKinematics(),
                       occupancy=occ)
    assert [t["leaf_id"] for t in plan["targets"]] == [0]
    photo = np.array(plan["targets"][0]["photo"]["position"])
    angle = math.degrees(math.acos((photo - c)[2] / np.linalg.norm(photo - c)))
    assert 5 < angle <= s.cone_deg + 1e-6
    check_plan(plan, C=np.array([c]), N=np.array([[0, 0, 1.0]]), ids=[0], s=s, ws=Workspace(),
               kin=HeadKinematics(), occ=occ)


def test_without_occupancy_or_home(pilea):
    plant, _, _ = pilea
    ls = plant.leaves[:4]
    args = ([l.id for l in ls], [l.centroid_m for l in ls], [l.normal for l in ls])
    s = PlannerSettings.from_params(PlanParams(home_m=None), center_xy=plant.center_m, speed_m_s=0.05)
    plan = plan_leaves(*args, settings=s, workspace=Workspace(), kinematics=HeadKinematics(), occupancy=None)
    assert plan["min_clearance_mm"] is None and len(plan["targets"]) == 4
    assert plan["segments"][0]["kind"] == "approach"  # starts at the first leaf, no move from home
    assert all(seg["to_pose"] != "home" for seg in plan["segments"])
    s2 = PlannerSettings.from_params(PlanParams(return_home=False), center_xy=plant.center_m, speed_m_s=0.05)
    plan2 = plan_leaves(*args, settings=s2, workspace=Workspace(), kinematics=HeadKinematics(), occupancy=None)
    assert plan2["segments"][0]["kind"] == "global" and plan2["segments"][-1]["to_pose"] == "entry"


def test_params_are_validated():
    from leafprobe.config import config_from_dict
    from leafprobe.errors import ConfigError

    with pytest.raises(ConfigError, match="avoid_radius_m"):
        config_from_dict({"plan": {"avoid_radius_m": 0.16}})
    with pytest.raises(ConfigError, match="sensor_gap_m"):
        config_from_dict({"plan": {"sensor_gap_m": 0.02}})


def _round_leaf_beside_a_plate(x_span: tuple, y_span: tuple, height_m: float):
    """A flat round leaf (r 30 mm, 600 points) and a plate of points ``height_m`` above it over
    ``x_span`` x ``y_span`` (``(start, stop, count)`` offsets from the leaf centre, metres); the
    leaf's centre, outline, points, the plate's points, the occupancy of both and five locations
    3 mm apart."""
    from leafprobe.planning import Occupancy

    c = np.array([0.375, 0.27, -0.25])
    th = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    outline = c + 0.03 * np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    rng = np.random.default_rng(0)
    rr, aa = 0.03 * np.sqrt(rng.random(600)), 2 * np.pi * rng.random(600)
    leaf = c + np.stack([rr * np.cos(aa), rr * np.sin(aa), np.zeros_like(rr)], 1)
    xs, ys = np.meshgrid(np.linspace(*x_span), np.linspace(*y_span))
    plate = np.stack([c[0] + xs.ravel(), c[1] + ys.ravel(), np.full(xs.size, c[2] + height_m)], 1)
    occ = Occupancy(np.concatenate([leaf, plate]), cell_m=0.0)
    locs = c + np.array([[0, 0, 0], [0.003, 0, 0], [-0.003, 0, 0], [0, 0.003, 0], [0, -0.003, 0]])
    return c, outline, leaf, plate, occ, locs


def test_a_half_covered_leaf_is_measured_on_its_exposed_half():
    from leafprobe.planning._core import LeafGeometry

    # a round leaf (r 30 mm); a plate 30 mm above covers its x < -10 mm part
    c, outline, leaf, _, occ, locs = _round_leaf_beside_a_plate((-0.06, -0.01, 26), (-0.05, 0.05, 41), 0.03)
    geom = LeafGeometry(locs, np.tile([0, 0, 1.0], (5, 1)), outline)
    s = PlannerSettings(keepout=KeepOut((0.375, 0.35)))
    plan = plan_leaves([0], [c], [[0, 0, 1.0]], settings=s, workspace=Workspace(), kinematics=HeadKinematics(),
                       occupancy=occ, geometry=[geom])
    assert [t["leaf_id"] for t in plan["targets"]] == [0], plan["unreachable"]
    t = plan["targets"][0]
    pts = np.array([q["point_m"] for q in t["locations"]])
    assert len(pts) == 5
    # on the exposed half, every location at least 4 mm inside the outline
    assert np.all(pts[:, 0] > c[0] + 0.005)  # the body (r 15 mm) + margin stays off the plate edge
    assert np.all(np.linalg.norm(pts[:, :2] - c[:2], axis=1) <= 0.03 - 0.004 + 1e-9)
    assert np.allclose(t["surface_m"], pts[0])


def test_a_leaf_close_above_makes_the_last_piece_come_in_sideways():
    from leafprobe.planning._core import LeafGeometry

    # a round leaf (r 30 mm) with a neighbour beside it, 60 mm up (x < -30 mm): the head fits at
    # the sensor pose, but 30 mm up the sensor axis its tilt fork (along x here) would hit it
    c, outline, leaf, plate, occ, locs = _round_leaf_beside_a_plate((-0.09, -0.03, 25), (-0.06, 0.06, 49), 0.06)
    geom = LeafGeometry(locs, np.tile([0, 0, 1.0], (5, 1)), outline, points=leaf)
    s = PlannerSettings(keepout=KeepOut((0.375, 0.35)))
    plan = plan_leaves([0], [c], [[0, 0, 1.0]], settings=s, workspace=Workspace(), kinematics=HeadKinematics(),
                       occupancy=occ, geometry=[geom])
    assert [t["leaf_id"] for t in plan["targets"]] == [0], plan["unreachable"]
    t = plan["targets"][0]
    (final,) = [np.asarray(g["waypoints"]) for g in plan["segments"] if g["to_pose"] == "sensor"]
    axis = (np.asarray(t["sensor"]["position"]) - np.asarray(t["surface_m"]))
    axis /= np.linalg.norm(axis)
    rel = final - final[-1]
    off_axis = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
    hop = t["hop_mm"] / 1000.0
    # the last hop is straight down the axis, the piece before it comes in from the side
    near = (rel @ axis) <= hop + 1e-9
    assert np.all(off_axis[near] < 1e-4)
    h = final[-1] + hop * axis
    last = np.linalg.norm(final - h, axis=1) <= s.sensor_lead_m + 1e-6  # the last piece A -> H -> S
    k = np.flatnonzero(last)[0]
    corner = final[k]  # A: where the last piece starts, 30 mm from H and from the side
    assert np.linalg.norm(corner - h) == pytest.approx(s.sensor_lead_m, abs=1e-5)
    assert np.linalg.norm((corner - h) - ((corner - h) @ axis) * axis) > 0.02
    # the whole head (bodies and rod) keeps the final margin from the plate along the last piece and
    # at every location (brute force, independent of the planner's queries)
    pts = densify(final[k:], 0.001)
    gap = _head_gap(plate, pts, t["sensor"]["pan"], t["sensor"]["tilt"], s, 0.0, top_z=float(Workspace().bounds[2, 1]))
    assert gap >= s.final_margin_m - 0.0015  # the sampled queries are conservative to half their step
    for q in t["locations"]:
        g = np.asarray(q["position"])[None]
        assert _head_gap(plate, np.concatenate([g, g + hop * axis]), q["pan"], q["tilt"], s, 0.0) >= \
            s.final_margin_m - 0.0015
    pts_loc = np.array([q["point_m"] for q in t["locations"]])
    assert np.all(np.linalg.norm(pts_loc[:, :2] - c[:2], axis=1) <= 0.03 - 0.003 + 1e-9)


def test_a_moved_leaf_is_planned_again_at_its_new_surface_or_refused():
    from leafprobe.planning import Occupancy
    from leafprobe.planning._core import LeafGeometry, replan_moved_leaf
    from leafprobe.geometry import boresight

    c = np.array([0.375, 0.27, -0.25])
    rng = np.random.default_rng(0)
    rr, aa = 0.03 * np.sqrt(rng.random(600)), 2 * np.pi * rng.random(600)
    leaf = c + np.stack([rr * np.cos(aa), rr * np.sin(aa), np.zeros_like(rr)], 1)
    th = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    outline = c + 0.03 * np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    locs = c + np.array([[0, 0, 0], [0.003, 0, 0], [-0.003, 0, 0], [0, 0.003, 0], [0, -0.003, 0]])
    geom = LeafGeometry(locs, np.tile([0, 0, 1.0], (5, 1)), outline, points=leaf)
    s = PlannerSettings(keepout=KeepOut((0.375, 0.35)))
    kw = dict(settings=s, workspace=Workspace(), kinematics=HeadKinematics())
    occ = Occupancy(leaf, cell_m=0.0)
    (t,) = plan_leaves([0], [c], [[0, 0, 1.0]], occupancy=occ, geometry=[geom], **kw)["targets"]
    axis = boresight(t["sensor"]["pan"], t["sensor"]["tilt"])
    # the stereo pair found the leaf 10 mm higher under four locations, nothing under the third
    shifts = np.array([0.010, 0.010, np.nan, 0.010, 0.010])
    new, leg = replan_moved_leaf(t, shifts, occupancy=occ, geometry=geom, **kw)
    pts = np.array([q["point_m"] for q in new["locations"]])
    assert len(pts) == 4
    assert np.allclose(pts, np.array([t["locations"][k]["point_m"] for k in (0, 1, 3, 4)]) + 0.010 * axis, atol=1e-6)
    for q, x in zip(new["locations"], pts):  # each pose 3.5 mm + the optic offset out along its axis
        d = np.asarray(q["position"]) - x
        assert np.linalg.norm(d) == pytest.approx(s.sensor_gap_m + HeadKinematics().optic_offset_m, abs=1e-5)
    assert np.allclose(leg[0], t["photo"]["position"]) and np.allclose(leg[-1], new["sensor"]["position"])
    assert 10 <= len(leg) <= 12 and t["sensor"] != new["sensor"]
    # a plate where the moved leaf's sensor pose would be: refused (skip), never approached
    xs, ys = np.meshgrid(np.linspace(-0.05, 0.05, 41), np.linspace(-0.05, 0.05, 41))
    plate = np.stack([c[0] + xs.ravel(), c[1] + ys.ravel(), np.full(xs.size, c[2] + 0.06)], 1)
    blocked = Occupancy(np.concatenate([leaf, plate]), cell_m=0.0)
    assert replan_moved_leaf(t, shifts, occupancy=blocked, geometry=geom, **kw) is None
    assert replan_moved_leaf(t, np.full(5, np.nan), occupancy=occ, geometry=geom, **kw) is None
