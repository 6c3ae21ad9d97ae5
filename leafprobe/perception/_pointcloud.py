"""From a carved voxel grid to a surface point cloud with outward normals."""

from __future__ import annotations

import logging

import numba
import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

__all__ = ["surface_points", "remove_small_components"]


@numba.njit(parallel=True, cache=True)
def _gradients(occ, idx, radius, sigma):
    """Gradient of the Gaussian-smoothed occupancy at voxel indices (central, in voxel units)."""
    n = idx.shape[0]
    out = np.zeros((n, 3), dtype=np.float64)
    nx, ny, nz = occ.shape
    inv = -0.5 / (sigma * sigma)
    for m in numba.prange(n):
        i0 = idx[m, 0]
        j0 = idx[m, 1]
        k0 = idx[m, 2]
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for di in range(-radius, radius + 1):
            i = i0 + di
            if i < 0 or i >= nx:
                continue
            for dj in range(-radius, radius + 1):
                j = j0 + dj
                if j < 0 or j >= ny:
                    continue
                for dk in range(-radius, radius + 1):
                    k = k0 + dk
                    if k < 0 or k >= nz:
                        continue
                    if occ[i, j, k]:
                        w = np.exp((di * di + dj * dj + dk * dk) * inv)
                        gx += w * di
                        gy += w * dj
                        gz += w * dk
        out[m, 0] = gx
        out[m, 1] = gy
        out[m, 2] = gz
    return out


def surface_points(occupancy: NDArray[np.bool_], origin_m: NDArray[np.float64], voxel_m: float, *,
                   sigma_vox: float = 1.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Surface voxels (kept voxels with an empty 6-neighbour) and their outward normals.

    Parameters
    ----------
    occupancy : (nx, ny, nz) bool ndarray
        Carved grid, index order x, y, z.
    origin_m : (3,) array_like
        Centre of voxel (0, 0, 0), metres.
    voxel_m : float
        Voxel edge, metres.
    sigma_vox : float
        Gaussian scale of the occupancy smoothing used for the normals, in voxels.

    Returns
    -------
    points : (N, 3) float64 ndarray
        Voxel centres in metres, world frame.
    normals : (N, 3) float64 ndarray
        Unit outward normals (minus the gradient of the smoothed occupancy); a voxel with no
        defined gradient (an isolated voxel) gets +z.
    """
    occ = np.asarray(occupancy, dtype=bool)
    if not occ.any():
        return np.zeros((0, 3)), np.zeros((0, 3))
    padded = np.pad(occ, 1)
    inner = padded[1:-1, 1:-1, 1:-1]
    full = (padded[:-2, 1:-1, 1:-1] & padded[2:, 1:-1, 1:-1] & padded[1:-1, :-2, 1:-1]
            & padded[1:-1, 2:, 1:-1] & padded[1:-1, 1:-1, :-2] & padded[1:-1, 1:-1, 2:])
    shell = inner & ~full
    idx = np.argwhere(shell).astype(np.int64)
    radius = max(1, int(np.ceil(2.0 * sigma_vox)))
    grad = _gradients(occ.view(np.uint8), idx, radius, float(sigma_vox))
    normals = -grad
    norm = np.linalg.norm(normals, axis=1)
    zero = norm < 1e-9
    normals[zero] = (0.0, 0.0, 1.0)
    norm[zero] = 1.0
    normals /= norm[:, None]
    points = np.asarray(origin_m, dtype=float) + idx * float(voxel_m)
    return points, normals


def remove_small_components(occupancy: NDArray[np.bool_], min_voxels: int) -> NDArray[np.bool_]:
    """Drop 26-connected components of fewer than ``min_voxels`` voxels (floating carving debris).

    The largest component is always kept.
    """
    from scipy import ndimage

    occ = np.asarray(occupancy, dtype=bool)
    if min_voxels <= 1 or not occ.any():
        return occ
    nz = np.argwhere(occ)
    lo = nz.min(axis=0)
    hi = nz.max(axis=0) + 1
    crop = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    labels, n = ndimage.label(crop, structure=np.ones((3, 3, 3), dtype=bool))
    if n <= 1:
        return occ
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    keep = sizes >= min_voxels
    keep[int(np.argmax(sizes))] = True
    keep[0] = False
    out = np.zeros_like(occ)
    out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = keep[labels]
    return out
