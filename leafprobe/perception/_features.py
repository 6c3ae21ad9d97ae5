"""Multi-scale local covariance (eigenvalue) features of a point cloud.

For each point, the covariance of its ``k`` nearest neighbours is computed at three scales
(default k = 30, 100, 300: on a carved 1 mm voxel shell about 2, 4 and 7 mm radius). One KD-tree
query with the largest k serves all three scales: neighbours come back sorted by distance, so the
neighbourhood of size k is the first k rows, and partial sums of the coordinates and of their
outer products over the slices [0, k1), [k1, k2), [k2, k3) give every covariance
``C(k) = S2(k)/k - m(k) m(k)^T`` without a second query (perception reference §9.1).

Convention: **λ-normalised** (Weinmann et al. 2015, as CGAL): with eigenvalues
λ1 ≥ λ2 ≥ λ3 ≥ 0 and e_i = λ_i / (λ1 + λ2 + λ3)

* linearity ``L = (e1 - e2) / e1``, planarity ``P = (e2 - e3) / e1``,
  scattering ``S = e3 / e1`` (L + P + S = 1),
* change of curvature ``C = e3`` (= λ3 / Σλ),
* verticality ``V = 1 - |n_z|`` with n the eigenvector of λ3,
* plus two absolute extents in millimetres, ``w = sqrt(λ2)`` (local width) and ``t = sqrt(λ3)``
  (local thickness), and the neighbourhood radius ``r`` (mm, distance to the k-th neighbour).

These are NOT the √λ (pgeof / Demantké) variants; thresholds are not interchangeable.

Speed: a k = 300 query for every point of a 100 k cloud alone takes 2-4 s on 2 cores, so
features are computed on *seed* points (a voxel subsample, one point per cell of
``seed_voxel_m``; about 1/4 of a carved shell at 2 voxels). The neighbourhood of k cloud points is
approximated by the ``k * M / N`` nearest seeds (uniform surface density; radii are reported in
mm so the scale stays physical), one KD-tree query among the seeds serves the three scales, and
every cloud point takes the features of its nearest seed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from leafprobe.errors import InputDataError

logger = logging.getLogger(__name__)

__all__ = ["FEATURES_PER_SCALE", "PointFeatures", "compute_features", "voxel_downsample", "feature_names"]

#: Feature names computed at each scale, in column order.
FEATURES_PER_SCALE = ("linearity", "planarity", "scattering", "curvature", "verticality",
                      "width_mm", "thickness_mm", "radius_mm")


def feature_names(scales: tuple[int, ...]) -> list[str]:
    """Column names of :attr:`PointFeatures.values` for neighbourhood sizes ``scales``."""
    return [f"{name}_k{k}" for k in scales for name in FEATURES_PER_SCALE]


@dataclass(frozen=True)
class PointFeatures:
    """Eigen-features of a cloud, computed on seed points.

    Attributes
    ----------
    seeds : (M,) int64 ndarray
        Indices (into the cloud) of the seed points where features were computed.
    values : (M, F) float32 ndarray
        Features of each seed, columns named by :attr:`names`.
    names : list of str
        Column names (``"planarity_k300"`` ...).
    scales : tuple of int
        Neighbourhood sizes (points).
    normals : (M, 3) float32 ndarray
        Unit eigenvector of the smallest eigenvalue at the smallest scale (sign arbitrary).
    neighbors : (M, k0) int64 ndarray
        For each seed, the indices (into ``seeds``) of its nearest seeds, itself first; the graph
        used for label smoothing.
    nearest_seed : (N,) int64 ndarray
        For each cloud point, the index (into ``seeds``) of its nearest seed.
    spacing_m : float
        Median distance between a point and its nearest neighbour, metres.
    seed_k : tuple of int
        Neighbourhood sizes actually used among the seeds (``k * M / N``).
    """

    seeds: NDArray[np.int64]
    values: NDArray[np.float32]
    names: list[str]
    scales: tuple[int, ...]
    normals: NDArray[np.float32]
    neighbors: NDArray[np.int64]
    nearest_seed: NDArray[np.int64]
    spacing_m: float
    seed_k: tuple[int, ...] = ()

    def column(self, name: str) -> NDArray[np.float32]:
        """One feature column by name."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no feature {name!r}; available: {', '.join(self.names)}") from None

    def per_point(self) -> NDArray[np.float32]:
        """(N, F) features of every cloud point (copied from its nearest seed)."""
        return self.values[self.nearest_seed]


def voxel_downsample(points: ArrayLike, voxel_m: float) -> NDArray[np.int64]:
    """Indices of one point per occupied cubic cell (the point closest to the cell centre).

    Parameters
    ----------
    points : (N, 3) array_like
        Points in metres.
    voxel_m : float
        Cell edge in metres (> 0).

    Returns
    -------
    (M,) int64 ndarray
        Sorted indices into ``points``.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    if not voxel_m > 0:
        raise InputDataError(f"voxel size must be > 0, got {voxel_m}")
    q = p / voxel_m
    fl = np.floor(q)
    off = np.sum((q - fl - 0.5) ** 2, axis=1)
    cell = fl.astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.lexsort((off, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order[1:]] != key[order[:-1]]
    return np.sort(order[first])


def _eig_features(cov: NDArray[np.float64], radius_m: NDArray[np.float64]):
    """Feature columns (M, 8) and smallest-eigenvalue eigenvectors from covariances (M, 3, 3)."""
    w, v = np.linalg.eigh(cov)  # ascending
    w = np.clip(w, 0.0, None)
    l1, l2, l3 = w[:, 2], w[:, 1], w[:, 0]
    total = l1 + l2 + l3
    safe1 = np.where(l1 > 0, l1, 1.0)
    safet = np.where(total > 0, total, 1.0)
    n = v[:, :, 0]
    cols = np.stack([
        (l1 - l2) / safe1,
        (l2 - l3) / safe1,
        l3 / safe1,
        l3 / safet,
        1.0 - np.abs(n[:, 2]),
        np.sqrt(l2) * 1000.0,
        np.sqrt(l3) * 1000.0,
        radius_m * 1000.0,
    ], axis=1)
    degenerate = l1 <= 0
    cols[degenerate, :5] = 0.0
    return cols, n


def compute_features(points: ArrayLike, *, scales: tuple[int, ...] = (30, 100, 300),
                     seed_voxel_m: float | None = None, smoothing_k: int = 16,
                     chunk: int = 4096, workers: int = -1) -> PointFeatures:
    """Multi-scale λ-normalised eigen-features (see the module docstring).

    Parameters
    ----------
    points : (N, 3) array_like
        Cloud in metres (any frame; verticality assumes world z up).
    scales : tuple of int
        Increasing neighbourhood sizes in points; clipped to N.
    seed_voxel_m : float, optional
        Cell size (metres) of the seed subsample; default: every point is a seed.
    smoothing_k : int
        Size of the seed neighbour graph returned in :attr:`PointFeatures.neighbors`.
    chunk : int
        Seeds processed at once (bounds memory: chunk x k_max x 9 float64).
    workers : int
        Threads for the KD-tree queries (-1: all cores).

    Returns
    -------
    PointFeatures

    Raises
    ------
    InputDataError
        Fewer than 4 points, or scales not strictly increasing.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n_pts = len(p)
    if n_pts < 4:
        raise InputDataError(f"need at least 4 points to compute features, got {n_pts}")
    scales = tuple(int(k) for k in scales)
    if any(b <= a for a, b in zip(scales, scales[1:])) or scales[0] < 3:
        raise InputDataError(f"scales must be increasing neighbourhood sizes >= 3, got {scales}")
    tree = cKDTree(p)
    dnn, _ = tree.query(p[:: max(1, n_pts // 5000)], k=2, workers=workers)
    spacing = float(np.median(dnn[:, 1]))
    seeds = voxel_downsample(p, seed_voxel_m) if seed_voxel_m else np.arange(n_pts, dtype=np.int64)
    m = len(seeds)
    sp = p[seeds]
    seed_tree = tree if m == n_pts else cKDTree(sp)
    # k points of the full cloud ~ k * m / n seeds (uniform surface density)
    ratio = m / n_pts
    ks = []
    for k in scales:
        ks.append(min(m, max(ks[-1] + 1 if ks else 6, int(round(k * ratio)))))
    ks = tuple(min(k, m) for k in ks)
    kmax = ks[-1]
    n_feat = len(FEATURES_PER_SCALE)
    values = np.zeros((m, n_feat * len(ks)), dtype=np.float32)
    normals = np.zeros((m, 3), dtype=np.float32)
    bounds = (0,) + ks
    kg = min(smoothing_k, m)
    neighbors = np.empty((m, kg), dtype=np.int64)
    for start in range(0, m, chunk):
        sl = slice(start, min(start + chunk, m))
        q = sp[sl]
        dist, idx = seed_tree.query(q, k=kmax, workers=workers)
        dist, idx = dist.reshape(len(q), kmax), idx.reshape(len(q), kmax)
        neighbors[sl] = idx[:, :kg] if kg <= kmax else seed_tree.query(q, k=kg, workers=workers)[1]
        nb = sp[idx] - q[:, None, :]  # centred on the query point: numerically safe
        s1 = np.zeros((len(q), 3))
        s2 = np.zeros((len(q), 3, 3))
        for j, k in enumerate(ks):
            part = nb[:, bounds[j]:k]
            s1 += part.sum(axis=1)
            s2 += np.matmul(part.transpose(0, 2, 1), part)
            mean = s1 / k
            cov = s2 / k - mean[:, :, None] * mean[:, None, :]
            cols, nvec = _eig_features(cov, dist[:, k - 1])
            values[sl, j * n_feat:(j + 1) * n_feat] = cols
            if j == 0:
                normals[sl] = nvec
    if m == n_pts:
        nearest = np.arange(n_pts, dtype=np.int64)
    else:
        _, nearest = seed_tree.query(p, k=1, workers=workers)
        nearest = np.asarray(nearest, dtype=np.int64)
    return PointFeatures(seeds=seeds, values=values, names=feature_names(scales), scales=scales,
                         normals=normals, neighbors=neighbors, nearest_seed=nearest, spacing_m=spacing,
                         seed_k=ks)
