"""Clearance against the reconstructed plant: occupied cells in a KD-tree, the head as a sphere.

The head (gimbal, camera, sensor and housing) is modelled as a sphere of radius ``head_radius_m``
around the gimbal centre G; that sphere contains the head in every pan/tilt, so rotating in place
(aiming, the sensor flip) is safe wherever G is. A pose is clear when the distance from G to the
nearest occupied point is at least ``head_radius_m + clearance_m``.

Distances are to the nearest occupied cell *surface*, conservatively: the distance to the cell
centre minus half the cell diagonal. Voxel grids are any-pooled to ``cell_m`` (a coarser cell is
occupied when any of its voxels is), so pooling never loses an obstacle.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from leafprobe.errors import InputDataError

__all__ = ["Occupancy", "densify"]


def densify(waypoints: ArrayLike, step_m: float) -> NDArray[np.float64]:
    """Points along the polyline through ``waypoints`` (N, 3), at most ``step_m`` apart, ends included.

    Parameters
    ----------
    waypoints : array_like
        (N, 3) polyline, metres.
    step_m : float
        Largest distance between consecutive points, metres.
    """
    w = np.atleast_2d(np.asarray(waypoints, dtype=float))
    if len(w) < 2:
        return w.copy()
    seg = np.diff(w, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step_m).astype(np.int64))
    idx = np.repeat(np.arange(len(seg)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    local = (np.arange(int(n.sum())) - start + 1) / np.repeat(n, n)
    return np.concatenate([w[:1], w[idx] + local[:, None] * seg[idx]])


class Occupancy:
    """Occupied space of the plant, for clearance queries.

    Parameters
    ----------
    points : (N, 3) array_like
        Occupied points (cell centres or surface samples), metres, world frame.
    cell_m : float
        Size of the cell each point stands for, metres (0 for exact surface samples).
    """

    def __init__(self, points: ArrayLike, *, cell_m: float = 0.0) -> None:
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        self.points = p
        self.cell_m = float(cell_m)
        self._shrink = self.cell_m * math.sqrt(3.0) / 2.0
        self._tree = cKDTree(p) if len(p) else None

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def from_points(cls, points: ArrayLike, *, cell_m: float = 0.004) -> "Occupancy":
        """From a point cloud (metres), thinned to one point per ``cell_m`` cell (cell centres)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0 or cell_m <= 0:
            return cls(p, cell_m=0.0)
        keys = np.unique(np.floor(p / cell_m).astype(np.int64), axis=0)
        return cls((keys + 0.5) * cell_m, cell_m=cell_m)

    @classmethod
    def from_voxels(cls, occupancy: ArrayLike, origin_m: ArrayLike, voxel_m: float, *,
                    cell_m: float = 0.004) -> "Occupancy":
        """From a boolean voxel grid (index order x, y, z; ``origin_m`` = centre of voxel (0, 0, 0)).

        Raises
        ------
        InputDataError
            The grid is not 3-D or the voxel size is not positive.
        """
        occ = np.asarray(occupancy, dtype=bool)
        if occ.ndim != 3:
            raise InputDataError(f"voxel occupancy must be a 3-D boolean grid, got shape {occ.shape}")
        if not voxel_m > 0:
            raise InputDataError(f"voxel size must be positive, got {voxel_m!r}")
        origin = np.asarray(origin_m, dtype=float).reshape(3)
        f = max(1, int(round(cell_m / voxel_m)))
        if f > 1:
            pad = [(0, (-s) % f) for s in occ.shape]
            occ = np.pad(occ, pad)
            nx, ny, nz = (s // f for s in occ.shape)
            occ = occ.reshape(nx, f, ny, f, nz, f).any(axis=(1, 3, 5))
        idx = np.argwhere(occ).astype(float)
        # centre of pooled cell k spans voxels k*f .. k*f+f-1
        centres = origin + (idx * f + (f - 1) / 2.0) * voxel_m
        return cls(centres, cell_m=f * voxel_m)

    def excluding(self, center: ArrayLike, radius_m: float, *, normal: ArrayLike | None = None,
                  half_thickness_m: float | None = None, conservative: bool = True) -> "Occupancy":
        """The same occupancy without the target leaf's region (metres).

        The region is the ball of ``radius_m`` around ``center``, cut to the slab within
        ``half_thickness_m`` of the plane through ``center`` normal to ``normal`` when both are
        given (so other leaves above or below the target still count). With ``conservative`` the
        region shrinks by the half cell diagonal, so no cell that may reach outside it is dropped.
        """
        if radius_m <= 0 or not len(self.points):
            return self
        shrink = self._shrink if conservative else 0.0
        rel = self.points - np.asarray(center, dtype=float)
        drop = np.linalg.norm(rel, axis=1) <= radius_m - shrink
        if normal is not None and half_thickness_m is not None:
            n = np.asarray(normal, dtype=float)
            drop &= np.abs(rel @ (n / np.linalg.norm(n))) <= half_thickness_m - shrink
        return Occupancy(self.points[~drop], cell_m=self.cell_m)

    def distance(self, points: ArrayLike, *, upper_m: float = math.inf) -> NDArray[np.float64]:
        """Distance (metres) from each (N, 3) point to the nearest occupied surface, capped at ``upper_m``.

        Returns ``upper_m`` (inf by default) where nothing is closer (or the occupancy is empty).
        """
        q = np.atleast_2d(np.asarray(points, dtype=float))
        if self._tree is None:
            return np.full(len(q), upper_m)
        bound = upper_m + self._shrink if math.isfinite(upper_m) else math.inf
        d, _ = self._tree.query(q, k=1, distance_upper_bound=bound)
        d = np.maximum(d - self._shrink, 0.0)
        return np.minimum(d, upper_m)

    def segment_distance(self, a: ArrayLike, b: ArrayLike, *, upper_m: float = 1.0,
                         step_m: float = 0.0025) -> NDArray[np.float64]:
        """Distance (metres) from each straight segment ``a[i] -> b[i]`` ((N, 3) each) to the occupancy.

        The head as a capsule of radius r around such a segment is clear when this is >= r.
        Computed conservatively from points every ``step_m`` along each segment (every point of
        the segment is within ``step_m / 2`` of one of them, which is subtracted). Capped at
        ``upper_m``.
        """
        a = np.atleast_2d(np.asarray(a, dtype=float))
        b = np.atleast_2d(np.asarray(b, dtype=float))
        if self._tree is None or len(a) == 0:
            return np.full(len(a), float(upper_m))
        length = float(np.max(np.linalg.norm(b - a, axis=1)))
        k = max(2, int(math.ceil(length / step_m)) + 1)
        t = np.linspace(0.0, 1.0, k)
        pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
        half_gap = 0.5 * length / (k - 1)
        d = self.distance(pts.reshape(-1, 3), upper_m=upper_m + half_gap).reshape(len(a), k).min(axis=1)
        return np.minimum(np.maximum(d - half_gap, 0.0), upper_m)
