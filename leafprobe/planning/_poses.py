"""Per-leaf poses: the photo pose and the fluorescence-sensor pose (``robotics.md`` §7).

Positions are **gimbal centres** G (world/CNC frame, metres); angles are **world** pan and tilt
(radians, conventions of :mod:`leafprobe.geometry`). The CNC position is
``HeadKinematics.cnc_position(G)`` and the device angles ``HeadKinematics.device_angles``.

Photo pose
    The camera looks back along the approach direction ``d`` (the leaf normal, or a direction in
    a cone around it) at the centroid C. ``reference="lens"`` (default) puts the **camera's
    optical centre** ``distance_m`` (9 cm) from C, so ``G = C + (distance_m + optic_offset_m) d``
    (11.5 cm); ``reference="gimbal"`` reproduces the published code, whose "photo point" is the
    gimbal centre itself (the lens is then 6.5 cm from C).
Sensor pose
    Back to back: the tilt is flipped by +pi, which turns the sensor, 25 mm behind G, onto the
    camera's former line of sight. ``G = C + (gap_m + optic_offset_m) n``: with ``gap_m = 5 mm``
    the gimbal centre is 3 cm out along the normal and the aperture 5 mm from the leaf, its axis
    along -n. (The published planner instead shifts a 3 cm point 25 mm sideways along the
    in-plane "up" direction; ``robotics.md`` §7 writes "3 cm + 25 mm = 5.5 cm", which would
    leave the aperture 30 mm from the leaf, outside the 0-5 mm the sensor needs.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["unit_normal", "cone_directions", "facing_angles", "photo_pose", "sensor_pose", "sensor_gap"]


def unit_normal(normal: ArrayLike) -> NDArray[np.float64] | None:
    """The normal scaled to unit length, or None if it is not finite or has zero length."""
    n = np.asarray(normal, dtype=float).reshape(-1)
    if n.shape != (3,) or not np.all(np.isfinite(n)):
        return None
    norm = float(np.linalg.norm(n))
    if norm < 1e-9:
        return None
    return n / norm


def cone_directions(normal: ArrayLike, cone_deg: float, *, rings: int = 2, per_ring: int = 8
                    ) -> NDArray[np.float64]:
    """Candidate approach directions: the normal first, then rings in a cone around it.

    Parameters
    ----------
    normal : (3,) array_like
        Unit leaf normal (world frame).
    cone_deg : float
        Half-angle of the cone, degrees; 0 gives the normal only.
    rings, per_ring : int
        Number of rings (at ``cone_deg * k / rings``) and directions per ring.

    Returns
    -------
    (K, 3) float64 ndarray
        Unit directions, sorted by increasing angle to the normal.
    """
    n = np.asarray(normal, dtype=float)
    out = [n]
    if cone_deg > 0 and rings > 0:
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        for k in range(1, rings + 1):
            a = math.radians(cone_deg) * k / rings
            for j in range(per_ring):
                phi = 2 * math.pi * (j + 0.5 * (k % 2)) / per_ring
                out.append(math.cos(a) * n + math.sin(a) * (math.cos(phi) * e1 + math.sin(phi) * e2))
    return np.array(out)


def facing_angles(direction: ArrayLike, *, pan_hint: float = 0.0) -> tuple[float, float]:
    """World pan and tilt (radians) whose boresight is ``-direction`` (looking back along it).

    At a vertical direction (gimbal lock) the pan is ``pan_hint``.
    """
    d = np.asarray(direction, dtype=float)
    horizontal = math.hypot(d[0], d[1])
    pan = math.atan2(-d[1], -d[0]) if horizontal > 1e-9 else float(pan_hint)
    tilt = math.atan2(-d[2], horizontal)
    return pan, tilt


def photo_pose(centroid: ArrayLike, direction: ArrayLike, *, distance_m: float = 0.09,
               reference: str = "lens", optic_offset_m: float = 0.025, pan_hint: float = 0.0
               ) -> tuple[NDArray[np.float64], float, float]:
    """Photo pose: the camera ``distance_m`` out along ``direction``, aimed at the centroid.

    Parameters
    ----------
    centroid : (3,) array_like
        Leaf centroid, metres, world frame.
    direction : (3,) array_like
        Unit approach direction (the outward normal or a direction of its cone).
    distance_m : float
        Stand-off of the reference point from the centroid, metres.
    reference : {"lens", "gimbal"}
        What ``distance_m`` is measured to: the camera's optical centre, or the gimbal centre.
    optic_offset_m : float
        Gimbal centre to camera distance along the boresight, metres.
    pan_hint : float
        Pan (radians) to use at gimbal lock.

    Returns
    -------
    gimbal_centre : (3,) ndarray
        Gimbal centre, metres.
    pan, tilt : float
        World angles, radians; the boresight is ``-direction``.
    """
    if reference not in ("lens", "gimbal"):
        raise ValueError(f"reference must be 'lens' or 'gimbal', got {reference!r}")
    d = np.asarray(direction, dtype=float)
    s = distance_m + (optic_offset_m if reference == "lens" else 0.0)
    g = np.asarray(centroid, dtype=float) + s * d
    pan, tilt = facing_angles(d, pan_hint=pan_hint)
    return g, pan, tilt


def sensor_pose(centroid: ArrayLike, normal: ArrayLike, *, gap_m: float = 0.005,
                optic_offset_m: float = 0.025, pan_hint: float = 0.0
                ) -> tuple[NDArray[np.float64], float, float]:
    """Sensor pose: gimbal centre ``gap_m + optic_offset_m`` out along the normal, tilt flipped.

    Parameters
    ----------
    centroid : array_like
        (3,) target point on the leaf, world frame, metres.
    normal : array_like
        (3,) unit leaf normal.
    gap_m : float
        Aperture-to-leaf distance, metres.
    optic_offset_m : float
        Distance from the tilt axis to the sensor aperture, metres.
    pan_hint : float
        Pan to stay close to (the angles are unwrapped to it), radians.

    Returns
    -------
    gimbal_centre : (3,) ndarray
        Gimbal centre, metres (3 cm from the centroid with the defaults).
    pan : float
        World pan, radians (the photo pan for the same direction).
    tilt : float
        World tilt, radians: the photo tilt + pi, **not wrapped** (in (pi/2, 3pi/2]), so the flip
        is exactly +pi; the boresight is then ``+n`` and the sensor, behind G, faces ``-n``.
    """
    n = np.asarray(normal, dtype=float)
    g = np.asarray(centroid, dtype=float) + (gap_m + optic_offset_m) * n
    pan, tilt = facing_angles(n, pan_hint=pan_hint)
    return g, pan, tilt + math.pi


def sensor_gap(aperture: ArrayLike, axis: ArrayLike, centroid: ArrayLike, normal: ArrayLike) -> float:
    """Distance (metres) along the sensor axis from the aperture to the leaf's tangent plane.

    Returns ``inf`` when the axis is parallel to the plane or points away from it.
    """
    a = np.asarray(aperture, dtype=float)
    u = np.asarray(axis, dtype=float)
    n = np.asarray(normal, dtype=float)
    denom = float(u @ n)
    if denom > -1e-9:
        return math.inf
    return float((np.asarray(centroid, dtype=float) - a) @ n / denom)
