import math

import numpy as np
import pytest

from leafprobe.errors import NoCollisionFreePathError
from leafprobe.geometry import Workspace
from leafprobe.planning import KeepOut, Occupancy, crosses_exact, route
from leafprobe.planning._paths import dedupe, global_controls, sample_curve

K = KeepOut((0.375, 0.35), 0.15, (-0.315, 0.0)).inflated(0.035)
WS = Workspace()
ARGS = dict(keepout=K, workspace=WS, avoid_radius_m=0.25, raise_m=0.03, n_waypoints=12)


def _check(w):
    assert len(w) == 12
    assert np.all(WS.contains(w))
    assert np.all(np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-6)
    assert not any(crosses_exact(p, q, K) for p, q in zip(w[:-1], w[1:]))


def test_sample_curve_ends_counts_and_duplicates():
    c = np.array([[0, 0, 0], [0, 0, 0], [0.1, 0.05, 0], [0.2, 0, -0.1]], dtype=float)
    assert len(dedupe(c)) == 3
    for kind in ("cubic", "pchip", "linear"):
        w = sample_curve(c, 11, kind=kind)
        assert w.shape == (11, 3)
        assert np.allclose(w[0], c[0]) and np.allclose(w[-1], c[-1])
        steps = np.linalg.norm(np.diff(w, axis=0), axis=1)
        assert steps.min() > 0.5 * steps.mean()  # equal arc length spacing
    with pytest.raises(ValueError, match="kind"):
        sample_curve(c, 10, kind="bezier")


def test_direct_move_has_a_raised_midpoint():
    a, b = np.array([0.05, 0.05, -0.2]), np.array([0.7, 0.05, -0.2])
    ctrl, kind = global_controls(a, b, K, avoid_radius_m=0.25, raise_m=0.03, z_max_m=0.0)
    assert kind == "direct" and ctrl[1, 2] == pytest.approx(-0.17)
    r = route(a, b, **ARGS)
    _check(r.waypoints)
    assert r.method.startswith("direct")


def test_crossing_move_goes_round_on_the_shorter_arc():
    a = np.array([0.375 - 0.25, 0.35, -0.1])
    b = np.array([0.375 + 0.25 * math.cos(0.3), 0.35 + 0.25 * math.sin(0.3), -0.15])
    ctrl, kind = global_controls(a, b, K, avoid_radius_m=0.25, raise_m=0.03, z_max_m=0.0)
    assert kind == "arc" and len(ctrl) == 4
    az = K.azimuth(ctrl[1:3])
    assert np.all(az > 0.3)  # from pi down to 0.3 the short way goes through +y (angles between)
    r = route(a, b, **ARGS)
    _check(r.waypoints)
    assert np.all(K.radial(r.waypoints) >= K.radius_m)


def test_arc_leaving_the_workspace_takes_the_other_way():
    # plant axis near the y = 0 edge: the shorter arc (through -y) leaves the bed
    k = KeepOut((0.375, 0.20), 0.15, (-0.315, 0.0)).inflated(0.035)
    a = np.array([0.375 - 0.25 * math.cos(0.2), 0.20 - 0.25 * math.sin(0.2), -0.1])
    b = np.array([0.375 + 0.25 * math.cos(0.2), 0.20 - 0.25 * math.sin(0.2), -0.1])
    r = route(a, b, keepout=k, workspace=WS, avoid_radius_m=0.25, raise_m=0.03, n_waypoints=12)
    assert "long" in r.method
    assert np.all(WS.contains(r.waypoints))
    assert np.all(r.waypoints[:, 1] >= 0)


def test_spline_overshoot_is_caught_and_replaced():
    # control points that make a natural spline bulge below the workspace floor
    c = np.array([[0.1, 0.1, -0.31], [0.11, 0.1, -0.315], [0.5, 0.1, -0.315], [0.5, 0.1, 0.0]])
    w = sample_curve(c, 12, kind="cubic")
    pchip = sample_curve(c, 12, kind="pchip")
    assert w[:, 2].min() < -0.315 - 1e-4
    assert pchip[:, 2].min() >= -0.315 - 1e-12


def test_no_route_raises():
    occ = Occupancy(np.array([[0.375, 0.05, -0.1]]))
    a, b = np.array([0.05, 0.05, -0.1]), np.array([0.7, 0.05, -0.1])
    r = route(a, b, **ARGS, occupancy=occ, required_m=0.01)
    assert r.min_distance_m >= 0.01
    wall = Occupancy(np.stack(np.meshgrid(np.linspace(0, 0.75, 80), [0.05], np.linspace(-0.315, 0, 40)),
                              -1).reshape(-1, 3))
    with pytest.raises(NoCollisionFreePathError, match="no collision-free move"):
        route(np.array([0.05, 0.01, -0.1]), np.array([0.7, 0.1, -0.1]), **ARGS, occupancy=wall, required_m=0.03)
