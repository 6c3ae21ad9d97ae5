"""Global moves around the plant: avoidance arcs, raised midpoints, chord-length splines.

The published strategy (``robotics.md`` §2.3, §8.1): a move whose straight line crosses the
keep-out cylinder goes through control points on a concentric avoidance circle (r_avoid, on the
shorter arc, z interpolated linearly); any other move gets one midpoint raised slightly. The
control points are interpolated per axis by a natural cubic spline parameterised by cumulative
chord length, and the spline is sampled into 10-12 waypoints, here at equal arc length.

Beyond the paper: the sampled waypoints *and the straight pieces between them* (the CNC moves in
straight lines from one waypoint to the next) are re-checked against the keep-out (exact test),
the workspace and, when given, the occupancy; a violating spline falls back to a shape-preserving
PCHIP interpolant, then to the control polyline, then to the other arc or more arc points
(``robotics.md`` §12 points 4 and 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline, PchipInterpolator

from leafprobe.errors import NoCollisionFreePathError
from leafprobe.geometry import Workspace, wrap_angle
from leafprobe.planning._head import ColumnMap
from leafprobe.planning._keepout import KeepOut, crosses_exact
from leafprobe.planning._occupancy import Occupancy, densify

__all__ = ["Route", "dedupe", "sample_curve", "polyline_length", "route", "global_controls"]

#: Control points closer than this (metres) are duplicates.
DUP_M = 1e-6


@dataclass(frozen=True)
class Route:
    """A sampled move.

    Attributes
    ----------
    waypoints : (M, 3) ndarray
        Gimbal-centre positions, metres (the first is the start, the last the goal).
    controls : (K, 3) ndarray
        The control points the curve was fitted through.
    length_m : float
        Length of the waypoint polyline, metres.
    method : str
        ``"direct"`` or ``"arc"`` plus the interpolant used (``"cubic"``, ``"pchip"``, ``"linear"``).
    min_distance_m : float
        Smallest distance from the polyline to the occupancy (inf without one), metres.
    """

    waypoints: NDArray[np.float64]
    controls: NDArray[np.float64]
    length_m: float
    method: str
    min_distance_m: float = math.inf


def dedupe(points: ArrayLike, tol_m: float = DUP_M) -> NDArray[np.float64]:
    """Drop consecutive duplicate points (closer than ``tol_m``)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if len(p) < 2:
        return p.copy()
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > tol_m])
    return p[keep]


def polyline_length(points: ArrayLike) -> float:
    """Length (metres) of the polyline through (N, 3) points."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def sample_curve(controls: ArrayLike, n: int, *, kind: str = "cubic") -> NDArray[np.float64]:
    """Interpolate control points by chord length and sample ``n`` points at equal arc length.

    Parameters
    ----------
    controls : (K, 3) array_like
        Control points, metres; consecutive duplicates are dropped first.
    n : int
        Number of samples (>= 2); the first and last are the end control points exactly.
    kind : {"cubic", "pchip", "linear"}
        Natural cubic spline, shape-preserving PCHIP, or the control polyline.

    Returns
    -------
    (n, 3) float64 ndarray
    """
    c = dedupe(controls)
    if len(c) < 2:
        return np.repeat(c[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    if kind == "linear" or len(c) == 2:
        f = lambda t: np.stack([np.interp(t, s, c[:, k]) for k in range(3)], axis=1)  # noqa: E731
    elif kind == "cubic":
        f = CubicSpline(s, c, axis=0, bc_type="natural")
    elif kind == "pchip":
        f = PchipInterpolator(s, c, axis=0)
    else:
        raise ValueError(f"kind must be 'cubic', 'pchip' or 'linear', got {kind!r}")
    t = np.linspace(0.0, s[-1], max(40, 16 * n))
    dense = f(t)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    ts = np.interp(np.linspace(0.0, arc[-1], n), arc, t)
    out = np.asarray(f(ts), dtype=float)
    out[0], out[-1] = c[0], c[-1]
    return out


def global_controls(a: ArrayLike, b: ArrayLike, keepout: KeepOut, *, avoid_radius_m: float,
                    raise_m: float, z_max_m: float, arc: str = "short", n_arc: int = 2,
                    force_arc: bool = False) -> tuple[NDArray[np.float64], str]:
    """Control points of a global move from ``a`` to ``b`` (the published strategy).

    Parameters
    ----------
    a, b : (3,) array_like
        Start and goal, metres, outside ``keepout``.
    keepout : KeepOut
        The cylinder to avoid (already inflated by the head radius).
    avoid_radius_m : float
        Radius of the avoidance circle, metres.
    raise_m : float
        Lift of the midpoint of a direct move, metres (clamped to ``z_max_m``).
    z_max_m : float
        Top of the workspace, metres.
    arc : {"short", "long"}
        Which way around the plant when the straight line crosses it.
    n_arc : int
        Number of control points on the arc (the paper: 2, at 1/3 and 2/3).
    force_arc : bool
        Go round on the arc even if the straight line is clear (a fallback when the direct move
        passes too close to a plant that reaches out of the keep-out).

    Returns
    -------
    controls : (K, 3) ndarray
    kind : {"direct", "arc"}
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if not force_arc and not crosses_exact(a, b, keepout):
        mid = 0.5 * (a + b)
        mid[2] = min(mid[2] + raise_m, z_max_m)
        return np.stack([a, mid, b]), "direct"
    ta = float(keepout.azimuth(a)[0])
    tb = float(keepout.azimuth(b)[0])
    delta = float(wrap_angle(tb - ta))
    if delta <= -math.pi + 1e-12:
        delta = math.pi  # tie at 180 degrees: counter-clockwise first, the other arc is the fallback
    if arc == "long":
        delta = delta - math.copysign(2 * math.pi, delta)
    cx, cy = keepout.center_xy
    pts = [a]
    for k in range(1, n_arc + 1):
        t = k / (n_arc + 1)
        th = ta + t * delta
        pts.append(np.array([cx + avoid_radius_m * math.cos(th), cy + avoid_radius_m * math.sin(th),
                             a[2] + t * (b[2] - a[2])]))
    pts.append(b)
    return np.stack(pts), "arc"


def check_waypoints(w: NDArray[np.float64], *, keepout: KeepOut, workspace: Workspace,
                    occupancy: Occupancy | None, required_m: float, step_m: float,
                    column: ColumnMap | None = None) -> tuple[bool, float]:
    """Whether a sampled move is valid: in the workspace, clear of the keep-out and the occupancy
    (and, with ``column``, the head's mount rod clear of the plant above).

    Returns
    -------
    ok : bool
    min_distance_m : float
        Smallest occupancy distance along the densified polyline (inf without occupancy).
    """
    if not np.all(workspace.contains(w)):
        return False, math.nan
    for p, q in zip(w[:-1], w[1:]):
        if crosses_exact(p, q, keepout):
            return False, math.nan
    dmin = math.inf
    if occupancy is not None and len(occupancy):
        d = occupancy.distance(densify(w, step_m), upper_m=max(required_m, 0.0) + 1.0)
        dmin = float(d.min())
        if dmin < required_m:
            return False, dmin
        if column is not None and not np.all(column.clear(densify(w, step_m))):
            return False, dmin
    return True, dmin


def route(a: ArrayLike, b: ArrayLike, *, keepout: KeepOut, workspace: Workspace, avoid_radius_m: float,
          raise_m: float, n_waypoints: int, occupancy: Occupancy | None = None, required_m: float = 0.0,
          step_m: float = 0.005, column: ColumnMap | None = None) -> Route:
    """A validated global move from ``a`` to ``b``.

    Tries, in order: the published control points (direct with a raised midpoint, or the shorter
    arc with 2 arc points) with a natural cubic spline, then PCHIP, then the polyline; then for
    arcs the shorter arc with 4 points, the longer arc with 2 and 4.

    Parameters
    ----------
    a : array_like
        (3,) start, gimbal centre, world frame, metres.
    b : array_like
        (3,) goal, metres.
    keepout : KeepOut
        The cylinder around the plant.
    workspace : Workspace
        The CNC workspace the waypoints must stay in.
    avoid_radius_m : float
        Radius of the avoidance circle around the keep-out axis, metres.
    raise_m : float
        Extra height of the raised midpoint of a move over the plant, metres.
    n_waypoints : int
        Waypoints per move.
    occupancy : Occupancy, optional
        The reconstructed plant, checked with ``required_m`` clearance.
    required_m : float
        Clearance the head needs from the plant, metres.
    step_m : float
        Checking step along the move, metres.
    column : ColumnMap, optional
        The mount rod's test against the plant.

    Raises
    ------
    NoCollisionFreePathError
        No variant stays in the workspace and clear of the keep-out (and the occupancy).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    z_max = float(workspace.bounds[2, 1])
    variants = [("short", 2, False)]
    crossing = crosses_exact(a, b, keepout)
    if not crossing:
        variants += [("short", 2, True), ("short", 4, True), ("long", 4, True)]
    else:
        variants += [("short", 4, False), ("long", 2, False), ("long", 4, False), ("short", 8, False),
                     ("long", 8, False)]
    for arc, n_arc, force in variants:
        controls, kind = global_controls(a, b, keepout, avoid_radius_m=avoid_radius_m, raise_m=raise_m,
                                         z_max_m=z_max, arc=arc, n_arc=n_arc, force_arc=force)
        controls = dedupe(controls)
        for interp in ("cubic", "pchip", "linear"):
            w = sample_curve(controls, n_waypoints, kind=interp)
            ok, dmin = check_waypoints(w, keepout=keepout, workspace=workspace, occupancy=occupancy,
                                       required_m=required_m, step_m=step_m, column=column)
            if ok:
                return Route(w, controls, polyline_length(w), f"{kind}-{arc}{n_arc}-{interp}"
                             if kind == "arc" else f"direct-{interp}", dmin)
    raise NoCollisionFreePathError(
        f"no collision-free move from {np.round(a, 3).tolist()} to {np.round(b, 3).tolist()} m: every "
        "variant (raised midpoint, shorter/longer avoidance arc) leaves the workspace or hits the "
        "keep-out or the plant; check the keep-out centre, r_avoid and the workspace")
