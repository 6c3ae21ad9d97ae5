"""The plant keep-out: a vertical cylinder around the plant axis, and segment tests against it.

The published planner (Plant3DImager ``path_planner.py``, ``robotics.md`` §2.3) tests a straight
move by sampling it at 50 points and checking each against the cylinder; :func:`crosses_sampled`
keeps that test as the baseline. :func:`crosses_exact` solves the crossing exactly
(``robotics.md`` §8.1): with ``P(s) = A + s (B - A)``, ``s`` in [0, 1], the horizontal distance
condition is the quadratic ``a s^2 + b s + c < 0`` and the height condition a linear interval;
the segment crosses when the two intervals overlap inside [0, 1].

The cylinder is open in radius (a point exactly on the mantle is outside, so a path may run along
it) and closed in height (the top disc belongs to it: the default keep-out reaches z = 0, the top
of the CNC travel, so the only way around the plant is sideways). A segment whose height changes
by at most :data:`LEVEL_M` is level: it is in the height band when either end point is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["KeepOut", "crosses_exact", "crosses_sampled", "inside"]

#: Tolerance (metres) on the mantle: grazing within this distance is not a crossing.
TOL_M = 1e-9
#: A segment whose height changes by at most this much (metres) is treated as level.
LEVEL_M = 1e-12


@dataclass(frozen=True)
class KeepOut:
    """A vertical cylinder, world frame, metres.

    Parameters
    ----------
    center_xy : (2,) tuple of float
        Axis position on the bed (x, y), metres.
    radius_m : float
        Cylinder radius, metres.
    z_m : (2,) tuple of float
        (bottom, top) of the cylinder, metres (z up).
    """

    center_xy: tuple[float, float] = (0.375, 0.35)
    radius_m: float = 0.15
    z_m: tuple[float, float] = (-0.315, 0.0)

    def inflated(self, margin_m: float) -> "KeepOut":
        """The same cylinder with its radius grown by ``margin_m`` (e.g. the head's swept radius)."""
        return KeepOut(self.center_xy, self.radius_m + margin_m, self.z_m)

    def radial(self, points: ArrayLike) -> NDArray[np.float64]:
        """Horizontal distance (metres) of (N, 3) points from the axis."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.hypot(p[:, 0] - self.center_xy[0], p[:, 1] - self.center_xy[1])

    def azimuth(self, points: ArrayLike) -> NDArray[np.float64]:
        """Azimuth (radians, from +x towards +y) of (N, 3) points around the axis."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.arctan2(p[:, 1] - self.center_xy[1], p[:, 0] - self.center_xy[0])


def inside(points: ArrayLike, keepout: KeepOut) -> NDArray[np.bool_]:
    """Whether each (N, 3) point (metres) lies inside the cylinder (mantle excluded, discs included)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    z0, z1 = keepout.z_m
    return (keepout.radial(p) < keepout.radius_m - TOL_M) & (p[:, 2] >= z0) & (p[:, 2] <= z1)


def crosses_exact(a: ArrayLike, b: ArrayLike, keepout: KeepOut) -> bool:
    """Whether the straight segment from ``a`` to ``b`` (metres) enters the cylinder, exactly.

    Parameters
    ----------
    a, b : (3,) array_like
        Segment end points, world frame, metres.
    keepout : KeepOut

    Returns
    -------
    bool
        True if some point of the closed segment lies inside (see :func:`inside`).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    d = b - a
    z0, z1 = keepout.z_m
    # s-interval where z(s) is in [z0, z1]
    if abs(d[2]) <= LEVEL_M:
        # Level within a picometre (dividing by d[2] would overflow). Boundary rule, on the safe
        # side: the whole segment is taken to be in the height band when either end point is, so
        # a segment that ends on the top disc is a crossing, as sampling says.
        if not (z0 <= a[2] <= z1 or z0 <= b[2] <= z1):
            return False
        lo, hi = 0.0, 1.0
    else:
        s0 = (z0 - a[2]) / d[2]
        s1 = (z1 - a[2]) / d[2]
        lo, hi = max(0.0, min(s0, s1)), min(1.0, max(s0, s1))
        if lo > hi:
            return False
    # s-interval where the horizontal distance is below the radius: a s^2 + b s + c < 0
    r = keepout.radius_m - TOL_M
    ax = a[0] - keepout.center_xy[0]
    ay = a[1] - keepout.center_xy[1]
    qa = d[0] * d[0] + d[1] * d[1]
    qb = 2.0 * (d[0] * ax + d[1] * ay)
    qc = ax * ax + ay * ay - r * r
    if qa < 1e-18:  # vertical segment: constant horizontal distance
        return qc < 0.0
    disc = qb * qb - 4.0 * qa * qc
    if disc <= 0.0:
        return False
    sq = np.sqrt(disc)
    r0 = (-qb - sq) / (2.0 * qa)
    r1 = (-qb + sq) / (2.0 * qa)
    # open interval (r0, r1) overlapping [lo, hi]
    return max(r0, lo) < min(r1, hi) or (r0 < lo < r1) or (r0 < hi < r1)


def crosses_sampled(a: ArrayLike, b: ArrayLike, keepout: KeepOut, samples: int = 50) -> bool:
    """The published test: ``samples`` points along the segment, any of them inside the cylinder.

    Kept as the baseline for :func:`crosses_exact`; it misses grazes shallower than the sample
    spacing (about 21 mm on the bed's 1.06 m diagonal).

    Parameters
    ----------
    a : array_like
        (3,) start of the segment, metres.
    b : array_like
        (3,) end of the segment, metres.
    keepout : KeepOut
        The cylinder.
    samples : int
        Points tested along the segment.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return bool(np.any(inside(a + s * (b - a), keepout)))
