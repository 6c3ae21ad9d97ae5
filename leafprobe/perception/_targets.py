"""Per-leaf target: a point on the leaf surface, its outward normal, area and quality flags.

For each leaf instance (metres, world frame, z up):

* **plane**: trimmed PCA over the whole leaf (drop the 15 % largest residuals, twice). On a
  carved cloud the leaf is a bicone symmetric about its true mid-plane, so whole-leaf PCA gives
  the mid-plane where local shell normals would be tilted by the carving cone (perception
  reference §8). In that plane's frame a trimmed least-squares quadric ``M(u, v)`` through both
  shells is the carved mid-surface.
* **footprint**: the points projected on the plane, rasterised at ``cell_m`` and hole-filled;
  ``area_m2`` is its area (one face).
* **centroid_m**: among footprint cells at least ``interior`` of the deepest cell's distance from
  the footprint edge (away from the margin and from the cut petiole), the cell nearest to the
  footprint's area centroid, moved ``petiole_shift`` of the leaf length away from the petiole
  when the petiole joins at the blade's edge (leaf points next to non-leaf points). Its height: the hull meets the true sheet at the leaf margin, a
  filled concave side (the cup of a cupped leaf) carves flat while the convex side follows the
  sheet, and the carving cones of a flat leaf are symmetric; so the sheet lies at ``upper +
  lower - margin`` (shell heights near the cell and the plane through the margin band), clipped
  to the shells. Without that correction (``shell_correction=False``) the mid-range is used.
* **normal**: the normal of ``M`` at the target (``quadric_normal=True``; else the plane normal):
  the tangent plane of a curved leaf at its target, not the average plane. Sign: out of the
  upper side, i.e. ``n_z > 0``; for a near-vertical leaf (``|n_z| < vertical_nz``) away from
  the plant axis instead.
* **flatness** ``sqrt(λ3/λ2)`` of the trimmed fit; **flags**: ``too_small`` (area below
  ``min_area_m2``), ``carved_thick`` (carved thickness at the target above
  ``max_thickness_ratio`` of the leaf width: no edge-on view, the height is uncertain),
  ``too_curled`` (the mid-surface bends by more than ``max_curl_ratio`` of the width).
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from leafprobe.perception._instances import plane_fit

logger = logging.getLogger(__name__)

__all__ = ["leaf_target", "leaf_targets", "orient_normal", "FLAGS"]

#: Quality flags a leaf may carry.
FLAGS = ("too_small", "too_curled", "carved_thick")


def orient_normal(normal: ArrayLike, centroid: ArrayLike, plant_axis_xy: ArrayLike, *,
                  vertical_nz: float = 0.25) -> NDArray[np.float64]:
    """Sign a leaf normal: up (z > 0), or away from the plant axis for a near-vertical leaf.

    Parameters
    ----------
    normal : (3,) array_like
        Unit normal, any sign.
    centroid : (3,) array_like
        Leaf point (metres, world).
    plant_axis_xy : (2,) array_like
        x, y of the vertical plant axis (metres, world).
    vertical_nz : float
        Below this |n_z| the leaf counts as vertical.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    if abs(n[2]) >= vertical_nz:
        return n if n[2] > 0 else -n
    out = np.asarray(centroid, float)[:2] - np.asarray(plant_axis_xy, float)
    if np.linalg.norm(out) < 1e-9:
        return n if n[2] >= 0 else -n
    return n if n[:2] @ out >= 0 else -n


def _quadric_fit(uv: NDArray[np.float64], h: NDArray[np.float64], *, trim: float = 0.1) -> NDArray[np.float64]:
    """Least-squares h = a + b u + c v + d u^2 + e uv + f v^2, refit without the worst ``trim``."""
    a = np.column_stack([np.ones(len(uv)), uv[:, 0], uv[:, 1], uv[:, 0] ** 2, uv[:, 0] * uv[:, 1], uv[:, 1] ** 2])
    if len(uv) < 12:
        coef = np.zeros(6)
        coef[0] = float(np.median(h)) if len(h) else 0.0
        return coef
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    r = np.abs(a @ coef - h)
    keep = r <= np.quantile(r, 1.0 - trim)
    coef, *_ = np.linalg.lstsq(a[keep], h[keep], rcond=None)
    return coef


def _quadric_eval(coef: NDArray[np.float64], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    u, v = uv[:, 0], uv[:, 1]
    return coef[0] + coef[1] * u + coef[2] * v + coef[3] * u * u + coef[4] * u * v + coef[5] * v * v


def leaf_target(points: ArrayLike, *, plant_axis_xy: ArrayLike, cell_m: float,
                min_area_m2: float = 4.0e-4, interior: float = 0.6,
                max_thickness_ratio: float = 0.3, max_curl_ratio: float = 0.25,
                vertical_nz: float = 0.25, trim: float = 0.15, shell_correction: bool = True,
                quadric_normal: bool = True, junction: ArrayLike | None = None,
                petiole_shift: float = 0.03) -> dict:
    """Target of one leaf (see the module docstring).

    Parameters
    ----------
    points : (N, 3) array_like
        The leaf's points, metres, world frame; N >= 10.
    plant_axis_xy : (2,) array_like
        x, y of the plant axis (metres), for the normal sign of vertical leaves.
    cell_m : float
        Footprint raster cell, metres (about the point spacing).
    min_area_m2, interior, max_thickness_ratio, max_curl_ratio, vertical_nz, trim : float
        See the module docstring.
    shell_correction, quadric_normal : bool
        See the module docstring.
    junction : (M, 3) array_like, optional
        Leaf points next to non-leaf points (where the petiole joins), metres.
    petiole_shift : float
        When the junction lies at the blade's edge, the target moves this fraction of the leaf
        length (4 sigma) away from it.

    Returns
    -------
    dict
        ``centroid_m`` [x, y, z], ``normal`` [x, y, z], ``area_m2``, ``points``, ``flatness``,
        ``flags`` (list of str), ``width_m``, ``length_m`` (4 sigma extents), ``thickness_m``
        (carved thickness at the target), ``curl_m`` (5-95 % height range of the mid-surface
        quadric), ``plane_rms_m``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c, n, w, kept = plane_fit(p, trim=trim, iterations=2)
    w_, v_ = np.linalg.eigh(np.cov((p[kept] - c).T))
    e1, e2 = v_[:, 2], v_[:, 1]
    uv = np.column_stack([(p - c) @ e1, (p - c) @ e2])
    h = (p - c) @ n
    # footprint raster
    lo = uv.min(axis=0) - 2 * cell_m
    ij = np.floor((uv - lo) / cell_m).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 3)
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    grid = ndimage.binary_closing(grid, structure=np.ones((3, 3)), iterations=1)
    grid = ndimage.binary_fill_holes(grid)
    lab, nlab = ndimage.label(grid)
    if nlab > 1:  # keep the largest piece of the footprint
        sizes = ndimage.sum(grid, lab, index=np.arange(1, nlab + 1))
        grid = lab == (1 + int(np.argmax(sizes)))
    area = float(grid.sum()) * cell_m**2
    edt = ndimage.distance_transform_edt(grid)
    cells = np.argwhere(grid)
    area_centroid = cells.mean(axis=0)
    deep = cells[edt[grid] >= interior * edt.max()]
    goal = area_centroid
    if junction is not None and len(junction) and petiole_shift > 0:
        # move the target away from a petiole that joins at the blade's edge (not a peltate one)
        ju = np.column_stack([(junction - c) @ e1, (junction - c) @ e2]).mean(axis=0)
        jc = np.clip(np.floor((ju - lo) / cell_m).astype(int), 0, np.array(shape) - 1)
        away = area_centroid - jc
        if edt[jc[0], jc[1]] <= 0.3 * edt.max() and np.linalg.norm(away) > 0:
            length_cells = 4.0 * np.sqrt(w[0]) / cell_m
            goal = area_centroid + away / np.linalg.norm(away) * petiole_shift * length_cells
    best = deep[np.argmin(np.sum((deep - goal) ** 2, axis=1))]
    uv_t = lo + (best + 0.5) * cell_m
    d2 = np.sum((uv - uv_t) ** 2, axis=1)
    radius = 2.0 * cell_m
    near = d2 <= radius**2
    while near.sum() < 6 and radius < 20 * cell_m:
        radius *= 1.5
        near = d2 <= radius**2
    # carved mid-surface: a quadric M(u, v) through both shells (trimmed least squares)
    stride = max(1, len(uv) // 4000)  # a quadric needs no more points
    coef = _quadric_fit(uv[::stride], h[::stride])
    res = h - _quadric_eval(coef, uv)
    if near.sum() >= 6:
        upper, lower = near & (res > 0), near & (res <= 0)
        h_hi = float(np.quantile(h[upper], 0.9)) if upper.any() else float(np.max(h[near]))
        h_lo = float(np.quantile(h[lower], 0.1)) if lower.any() else float(np.min(h[near]))
    else:
        h_hi = h_lo = float(_quadric_eval(coef, uv_t[None])[0])
    # The hull meets the true sheet at the margin (both shells converge there); a filled concave
    # side is flat while the convex side follows the sheet, and the carving cones of a flat leaf
    # are symmetric: true height ~ upper + lower - margin plane (see the module docstring).
    band = edt[ij[:, 0], ij[:, 1]] <= 2.0
    if shell_correction and band.sum() >= 10:
        a = np.column_stack([np.ones(band.sum()), uv[band]])
        pc, *_ = np.linalg.lstsq(a, h[band], rcond=None)
        h_margin = float(pc[0] + pc[1:] @ uv_t)
        h_t = float(np.clip(h_hi + h_lo - h_margin, h_lo, h_hi))
    else:
        h_t = 0.5 * (h_hi + h_lo)
    centroid = c + uv_t[0] * e1 + uv_t[1] * e2 + h_t * n
    if quadric_normal:
        gu = coef[1] + 2 * coef[3] * uv_t[0] + coef[4] * uv_t[1]
        gv = coef[2] + coef[4] * uv_t[0] + 2 * coef[5] * uv_t[1]
        nl = np.array([-gu, -gv, 1.0]) / np.sqrt(gu * gu + gv * gv + 1.0)
        n = nl[0] * e1 + nl[1] * e2 + nl[2] * n
    normal = orient_normal(n, centroid, plant_axis_xy, vertical_nz=vertical_nz)
    # carved thickness at the target (both shells), and the bending of the mid-surface
    thickness = float(h_hi - h_lo)
    mid = _quadric_eval(coef, uv)
    width = float(4.0 * np.sqrt(w[1]))
    length = float(4.0 * np.sqrt(w[0]))
    curl = float(np.quantile(mid, 0.95) - np.quantile(mid, 0.05))
    flatness = float(np.sqrt(w[2] / w[1])) if w[1] > 0 else 1.0
    flags = []
    if area < min_area_m2:
        flags.append("too_small")
    if width > 0 and curl > max_curl_ratio * width:
        flags.append("too_curled")
    if width > 0 and thickness > max_thickness_ratio * width:
        flags.append("carved_thick")
    return {
        "centroid_m": [float(x) for x in centroid],
        "normal": [float(x) for x in normal],
        "area_m2": area,
        "points": int(len(p)),
        "flatness": flatness,
        "flags": flags,
        "width_m": width,
        "length_m": length,
        "thickness_m": thickness,
        "curl_m": curl,
        "plane_rms_m": float(np.sqrt(np.mean(h[kept] ** 2))),
    }


def leaf_targets(points: ArrayLike, instances: ArrayLike, *, plant_axis_xy: ArrayLike,
                 cell_m: float, min_points: int = 20, **kwargs) -> list[dict]:
    """Targets of every leaf instance, ids 0..K-1 in order of decreasing area.

    Parameters
    ----------
    points : (N, 3) array_like
        Cloud, metres, world frame.
    instances : (N,) array_like of int
        Leaf instance per point, -1 for non-leaf points.
    plant_axis_xy : (2,) array_like
        x, y of the plant axis, metres.
    cell_m : float
        Footprint raster cell, metres.
    min_points : int
        Instances with fewer points are dropped.
    **kwargs
        Passed to :func:`leaf_target`.

    Returns
    -------
    list of dict
        One dict per leaf (:func:`leaf_target` keys plus ``id`` and ``instance``, the label in
        ``instances`` it came from).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inst = np.asarray(instances, dtype=np.int64)
    out = []
    from scipy.spatial import cKDTree

    other = p[inst < 0]
    other_tree = cKDTree(other) if len(other) else None
    for k in np.unique(inst[inst >= 0]):
        m = inst == k
        if m.sum() < min_points:
            continue
        junction = None
        if other_tree is not None:
            d, _ = other_tree.query(p[m], k=1, distance_upper_bound=2.5 * cell_m)
            junction = p[m][np.isfinite(d)]
        t = leaf_target(p[m], plant_axis_xy=plant_axis_xy, cell_m=cell_m, junction=junction, **kwargs)
        t["instance"] = int(k)
        out.append(t)
    out.sort(key=lambda t: -t["area_m2"])
    for i, t in enumerate(out):
        t["id"] = i
    return [{"id": t.pop("id"), **t} for t in out]
