"""The head's bodies for collision checks: capsules in the pose's frame and the mount rod.

World frame, metres, z up; angles are world pan and tilt (radians, :mod:`leafprobe.geometry`).
With boresight ``u(pan, tilt)`` and tilt axis ``l = (-sin pan, cos pan, 0)``, the head at gimbal
centre G is (``docs/architecture.md`` has a figure):

- **body**: camera and sensor back to back on the boresight, the lens ``optic_offset_m`` in front
  of G and the sensor face as far behind: a capsule of radius ``body_radius_m`` whose rounded
  end is the sensor face (axis from ``G - (optic - r) u``) and whose other end reaches
  ``camera_front_m`` beyond the lens;
- **yoke**: the tilt fork along ``l``, ``yoke_half_width_m`` each side of G, radius
  ``yoke_radius_m``;
- **mount**: the vertical rod from G up to the CNC carriage, ``mount_radius_m``, reaching above
  the top of the workspace. It never turns with pan or tilt; :class:`ColumnMap` tests it in O(1)
  per pose: the rod at (x, y) above height z is clear by ``margin`` when no occupied point within
  ``mount_radius_m + margin`` of (x, y) lies above z.

Clearances are surface gaps (negative: contact) against an :class:`Occupancy`: of the turning
bodies (:meth:`HeadModel.clearance`), of the rod (:meth:`HeadModel.rod_clearance`) and of the
whole head (:meth:`HeadModel.pose_clearance`); every one of them is measured with
:meth:`Occupancy.segment_distance` of the body's axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from leafprobe.geometry import boresight
from leafprobe.planning._occupancy import Occupancy

__all__ = ["HeadModel", "ColumnMap"]


@dataclass(frozen=True)
class HeadModel:
    """Dimensions of the head's bodies, metres (see the module docstring).

    Parameters
    ----------
    optic_offset_m : float
        Distance from the tilt axis to the camera and sensor optics, metres.
    body_radius_m : float
        Radius of the head body's capsule, metres.
    camera_front_m : float
        How far the camera stands out in front of the body, metres.
    yoke_half_width_m : float
        Half width of the tilt yoke, metres.
    yoke_radius_m : float
        Radius of the yoke's arms, metres.
    mount_radius_m : float
        Radius of the mount rod above the head, metres.
    """

    optic_offset_m: float = 0.025
    body_radius_m: float = 0.015
    camera_front_m: float = 0.005
    yoke_half_width_m: float = 0.03
    yoke_radius_m: float = 0.008
    mount_radius_m: float = 0.012

    @property
    def swept_radius_m(self) -> float:
        """Radius of the sphere around G that holds the head in every pan and tilt (without the rod)."""
        return max(self.optic_offset_m + self.camera_front_m + self.body_radius_m,
                   self.yoke_half_width_m + self.yoke_radius_m)

    def capsules(self, g: ArrayLike, pan: ArrayLike, tilt: ArrayLike
                 ) -> list[tuple[NDArray[np.float64], NDArray[np.float64], float]]:
        """The turning bodies at gimbal centres ``g`` (N, 3) with world angles (N,): ``(a, b, r)``."""
        g = np.atleast_2d(np.asarray(g, dtype=float))
        pan = np.broadcast_to(np.asarray(pan, dtype=float), (len(g),))
        tilt = np.broadcast_to(np.asarray(tilt, dtype=float), (len(g),))
        u = np.atleast_2d(boresight(pan, tilt))
        lvec = np.column_stack([-np.sin(pan), np.cos(pan), np.zeros(len(g))])
        r = self.body_radius_m
        body = (g - max(self.optic_offset_m - r, 0.0) * u,
                g + max(self.optic_offset_m + self.camera_front_m - r, 0.0) * u, r)
        yoke = (g - self.yoke_half_width_m * lvec, g + self.yoke_half_width_m * lvec, self.yoke_radius_m)
        return [body, yoke]

    def clearance(self, occ: Occupancy | None, g: ArrayLike, pan: ArrayLike, tilt: ArrayLike, *,
                  upper_m: float = 0.02) -> NDArray[np.float64]:
        """Smallest surface gap (metres, capped at ``upper_m``) of the turning bodies to ``occ``.

        Poses whose gimbal centre is farther than the swept radius + ``upper_m`` from the plant
        are clear by ``upper_m`` without testing the bodies (one KD-tree query each); only the
        others get the capsule tests.
        """
        g = np.atleast_2d(np.asarray(g, dtype=float))
        if occ is None or not len(occ):
            return np.full(len(g), upper_m)
        pan = np.broadcast_to(np.asarray(pan, dtype=float), (len(g),))
        tilt = np.broadcast_to(np.asarray(tilt, dtype=float), (len(g),))
        reach = self.swept_radius_m + upper_m
        out = np.minimum(occ.distance(g, upper_m=reach) - self.swept_radius_m, upper_m)
        near = np.flatnonzero(out < upper_m)
        if len(near):
            exact = np.full(len(near), upper_m)
            for a, b, r in self.capsules(g[near], pan[near], tilt[near]):
                exact = np.minimum(exact, occ.segment_distance(a, b, upper_m=upper_m + r) - r)
            out[near] = exact
        return out

    def points_clearance(self, points: ArrayLike, g: ArrayLike, pan: ArrayLike, tilt: ArrayLike, *,
                         upper_m: float = 0.02) -> NDArray[np.float64]:
        """Exact smallest surface gap (metres, capped at ``upper_m``) of the turning bodies at
        gimbal centres ``g`` (N, 3) with world angles (N,) to a few exact points (M, 3) (the target
        leaf's own sheet); ``upper_m`` where there are none. Costs N x M, for small M."""
        g = np.atleast_2d(np.asarray(g, dtype=float))
        q = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.full(len(g), float(upper_m))
        if not len(q) or not len(g):
            return out
        pan = np.broadcast_to(np.asarray(pan, dtype=float), (len(g),))
        tilt = np.broadcast_to(np.asarray(tilt, dtype=float), (len(g),))
        for a, b, r in self.capsules(g, pan, tilt):
            ab = b - a
            rel = q[None, :, :] - a[:, None, :]
            t = np.clip(np.einsum("nmk,nk->nm", rel, ab) / np.maximum(np.einsum("nk,nk->n", ab, ab), 1e-18)[:, None],
                        0.0, 1.0)
            d = np.linalg.norm(rel - t[:, :, None] * ab[:, None, :], axis=2).min(axis=1) - r
            out = np.minimum(out, d)
        return out

    def rod_clearance(self, occ: Occupancy | None, g: ArrayLike, *, top_z: float,
                      upper_m: float = 0.05) -> NDArray[np.float64]:
        """Surface gap (metres, capped at ``upper_m``) of the mount rod from gimbal centres ``g``
        (N, 3) up to ``top_z`` (it never needs to be tested above the plant's top + ``upper_m``)."""
        g = np.atleast_2d(np.asarray(g, dtype=float))
        if occ is None or not len(occ):
            return np.full(len(g), upper_m)
        r = self.mount_radius_m
        top = g.copy()
        top[:, 2] = np.maximum(min(top_z, float(occ.points[:, 2].max()) + occ.cell_m + upper_m + r), g[:, 2])
        return occ.segment_distance(g, top, upper_m=upper_m + r) - r

    def pose_clearance(self, occ: Occupancy | None, g: ArrayLike, pan: ArrayLike, tilt: ArrayLike, *,
                       top_z: float, upper_m: float = 0.02) -> NDArray[np.float64]:
        """Surface gap (metres, capped at ``upper_m``) of the whole head, the turning bodies and
        the rod up to ``top_z``, at gimbal centres ``g`` (N, 3) with world angles (N,)."""
        return np.minimum(self.clearance(occ, g, pan, tilt, upper_m=upper_m),
                          self.rod_clearance(occ, g, top_z=top_z, upper_m=upper_m))


class ColumnMap:
    """Whether the mount rod above a point hits the plant: a max-height map, dilated.

    Parameters
    ----------
    occ : Occupancy
        The plant.
    reach_m : float
        Rod radius plus the margin, metres.
    cell_m : float
        Cell of the map, metres.
    """

    def __init__(self, occ: Occupancy | None, reach_m: float, *, cell_m: float = 0.002) -> None:
        self.cell_m = float(cell_m)
        if occ is None or not len(occ):
            self._top = None
            return
        # each occupied cell stands for a cube of cell_m: its top and its half diagonal count too
        p = occ.points
        grow = reach_m + occ.cell_m * math.sqrt(2.0) / 2.0 + self.cell_m * math.sqrt(2.0) / 2.0
        self._lo = p[:, :2].min(axis=0) - grow - 2 * self.cell_m
        ij = np.floor((p[:, :2] - self._lo) / self.cell_m).astype(np.int64)
        shape = tuple(ij.max(axis=0) + int(math.ceil(grow / self.cell_m)) + 3)
        top = np.full(shape, -np.inf)
        np.maximum.at(top, (ij[:, 0], ij[:, 1]), p[:, 2] + occ.cell_m / 2.0)
        k = int(math.ceil(grow / self.cell_m))
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        disk = (xx * xx + yy * yy) * self.cell_m**2 <= grow**2
        self._top = ndimage.maximum_filter(top, footprint=disk, mode="constant", cval=-np.inf)

    def top(self, points: ArrayLike) -> NDArray[np.float64]:
        """Highest plant point (metres) within reach of the rod above each (N, 3) point; -inf if none."""
        q = np.atleast_2d(np.asarray(points, dtype=float))
        if self._top is None:
            return np.full(len(q), -np.inf)
        ij = np.floor((q[:, :2] - self._lo) / self.cell_m).astype(np.int64)
        ok = np.all((ij >= 0) & (ij < np.array(self._top.shape)), axis=1)
        out = np.full(len(q), -np.inf)
        out[ok] = self._top[ij[ok, 0], ij[ok, 1]]
        return out

    def clear(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether the rod from each (N, 3) gimbal centre upwards is clear of the plant."""
        q = np.atleast_2d(np.asarray(points, dtype=float))
        return self.top(q) < q[:, 2]
