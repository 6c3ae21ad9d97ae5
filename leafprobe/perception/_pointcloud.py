"""From a carved voxel grid to a surface point cloud with outward normals."""

from __future__ import annotations

import logging

import numba
import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

__all__ = ["surface_points", "remove_small_components", "sample_surface", "cloud_surface_distances"]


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


def sample_surface(vertices: NDArray[np.float64], faces: NDArray[np.integer], *, spacing_m: float = 2e-4,
                   seed: int = 0) -> NDArray[np.float64]:
    """Points spread over a triangle mesh, about one per ``spacing_m``-sided square of area.

    Parameters
    ----------
    vertices : (V, 3) float ndarray
        Mesh vertices, metres.
    faces : (F, 3) int ndarray
        Triangles (vertex indices).
    spacing_m : float
        Target spacing of the samples, metres.
    seed : int
        Seed of the random barycentric coordinates.

    Returns
    -------
    points : (N, 3) float64 ndarray
        The vertices plus area-proportional random samples, metres.
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    counts = rng.poisson(area / spacing_m ** 2)
    idx = np.repeat(np.arange(len(f)), counts)
    r1 = np.sqrt(rng.random(len(idx)))
    r2 = rng.random(len(idx))
    pts = (1 - r1)[:, None] * a[idx] + (r1 * (1 - r2))[:, None] * b[idx] + (r1 * r2)[:, None] * c[idx]
    return np.concatenate([v[np.unique(f)], pts])


def cloud_surface_distances(points: NDArray[np.float64], surface_points: NDArray[np.float64]
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nearest-neighbour distances both ways between a cloud and a densely sampled surface.

    Parameters
    ----------
    points : (N, 3) float ndarray
        The reconstructed cloud, metres.
    surface_points : (M, 3) float ndarray
        Dense samples of the reference surface (:func:`sample_surface`), metres.

    Returns
    -------
    cloud_to_surface : (N,) float64 ndarray
        Metres (over-estimates the point-to-surface distance by at most the sample spacing).
    surface_to_cloud : (M,) float64 ndarray
        Metres.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=float)
    s = np.asarray(surface_points, dtype=float)
    d1, _ = cKDTree(s).query(p, workers=-1)
    d2, _ = cKDTree(p).query(s, workers=-1)
    return d1, d2
