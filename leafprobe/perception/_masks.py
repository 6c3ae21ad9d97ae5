"""Plant silhouettes: Excess Green on chromaticity with a darkness floor, cleaned and dilated.

The index is Woebbecke's Excess Green on chromatic coordinates: with ``r, g, b = R, G, B /
(R + G + B)``, ``ExG = 2 g - r - b`` (in [-1, 2]). The normalisation is fixed (no per-image
rescaling, unlike ROMI's ``Masks`` task). Chromaticity amplifies JPEG noise in near-black pixels
(a pixel (2, 5, 1) has ExG 0.875), so pixels whose ``R + G + B`` is below a darkness floor are
background whatever their ExG.
"""

from __future__ import annotations

import logging

import numba
import numpy as np
from numpy.typing import NDArray

from leafprobe.errors import InputDataError

logger = logging.getLogger(__name__)

__all__ = ["excess_green", "otsu_threshold", "plant_mask"]


def excess_green(image: NDArray[np.uint8], *, dark_floor: int = 0) -> NDArray[np.float32]:
    """Excess Green ``2g - r - b`` on chromaticity, per pixel.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB image.
    dark_floor : int
        Pixels with ``R + G + B < dark_floor`` (0..765) get ExG -1 (certain background).

    Returns
    -------
    exg : (H, W) float32 ndarray
        Excess Green in [-1, 2]; black pixels (sum 0) get 0 (or -1 under a floor > 0).
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputDataError(f"the parameter `image` must be an (H, W, 3) RGB array, got shape {img.shape}")
    rgb = img.astype(np.float32)
    total = rgb.sum(axis=2)
    # 2g - r - b = (3 G - S) / S
    with np.errstate(divide="ignore", invalid="ignore"):
        exg = (3.0 * rgb[..., 1] - total) / total
    exg[total == 0] = 0.0
    if dark_floor > 0:
        exg[total < dark_floor] = -1.0
    return exg.astype(np.float32, copy=False)


def otsu_threshold(values: NDArray[np.floating], *, nbins: int = 256) -> float:
    """Otsu's threshold (maximum between-class variance) of a set of values.

    Parameters
    ----------
    values : ndarray
        Samples (any shape); non-finite values are ignored.
    nbins : int
        Histogram bins.

    Returns
    -------
    threshold : float
        Values strictly above it are the upper class. A single-valued input returns that value.

    References
    ----------
    N. Otsu, "A threshold selection method from gray-level histograms", IEEE Trans. SMC 9 (1979).
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise InputDataError("otsu_threshold needs at least one finite value")
    lo, hi = float(v.min()), float(v.max())
    if lo == hi:
        return lo
    hist, edges = np.histogram(v, bins=nbins, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    m = np.cumsum(hist * centres)
    mu0 = m / np.maximum(w0, 1)
    mu1 = (m[-1] - m) / np.maximum(w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(edges[1:][np.argmax(between[:-1])])


@numba.njit(cache=True, nogil=True)
def _exg_above(img, threshold, dark_floor):
    """Fused ``excess_green(img, dark_floor) > threshold`` without float images."""
    h, w = img.shape[0], img.shape[1]
    out = np.zeros((h, w), dtype=np.bool_)
    for y in range(h):  # serial and GIL-free: callers run images in threads
        for x in range(w):
            r = np.int32(img[y, x, 0])
            g = np.int32(img[y, x, 1])
            b = np.int32(img[y, x, 2])
            total = r + g + b
            if total == 0 or total < dark_floor:
                continue
            # (3 G - S) / S > threshold  <=>  3 G - S > threshold * S  (S > 0)
            out[y, x] = (3 * g - total) > threshold * total
    return out


@numba.njit(cache=True, nogil=True)
def _keep_labels(labels, n, min_size, max_size):
    """Mask of the pixels whose label (1..n) has between ``min_size`` and ``max_size`` pixels."""
    sizes = np.zeros(n + 1, dtype=np.int64)
    flat = labels.ravel()
    for i in range(flat.size):
        sizes[flat[i]] += 1
    out = np.zeros(flat.size, dtype=np.bool_)
    for i in range(flat.size):
        lab = flat[i]
        if lab != 0 and sizes[lab] >= min_size and sizes[lab] <= max_size:
            out[i] = True
    return out.reshape(labels.shape)


def _disk(radius: int) -> NDArray[np.bool_]:
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return x * x + y * y <= radius * radius + radius  # rounder than <= r^2 for small r


def plant_mask(image: NDArray[np.uint8], *, threshold: float | None = 0.12, dark_floor: int = 45,
               min_blob_px: int = 30, max_hole_px: int = 400,
               dilation_px: int = 0) -> NDArray[np.bool_]:
    """Silhouette of the plant: ExG above a threshold, above a darkness floor, cleaned, dilated.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB image of the plant on a dark or grey background.
    threshold : float or None
        ExG threshold; ``None`` chooses it per image with Otsu's method over the pixels above
        the darkness floor (clamped to at least 0.05, so a plant-free grey image stays empty).
    dark_floor : int
        Pixels with ``R + G + B`` below this (0..765) are background.
    min_blob_px : int
        Connected foreground components (8-connectivity) smaller than this many pixels are removed.
    max_hole_px : int
        Background holes enclosed by the plant and smaller than this many pixels (specular
        highlights on leaves) are filled; 0 = none.
    dilation_px : int
        Radius in pixels of a disk dilation applied last (absorbs pose error; 0 = none).

    Returns
    -------
    mask : (H, W) bool ndarray
        True on the plant.
    """
    from scipy import ndimage

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputDataError(f"the parameter `image` must be an (H, W, 3) RGB array, got shape {img.shape}")
    if threshold is None:
        exg = excess_green(img, dark_floor=dark_floor)
        candidates = exg[exg > -1.0]
        threshold = max(otsu_threshold(candidates), 0.05) if candidates.size else 1.0
    if img.dtype == np.uint8:
        mask = _exg_above(np.ascontiguousarray(img), float(threshold), int(dark_floor))
    else:
        mask = excess_green(img, dark_floor=dark_floor) > threshold
    if min_blob_px > 1 and mask.any():
        labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
        if n:
            mask = _keep_labels(labels, n, int(min_blob_px), np.iinfo(np.int64).max)
    if not mask.any():
        return mask
    # the remaining steps only touch the plant's neighbourhood
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    pad = int(dilation_px) + 1
    y0, y1 = max(0, ys[0] - pad), min(mask.shape[0], ys[-1] + pad + 1)
    x0, x1 = max(0, xs[0] - pad), min(mask.shape[1], xs[-1] + pad + 1)
    full = mask
    mask = full[y0:y1, x0:x1]
    if max_hole_px > 0:
        holes, n = ndimage.label(~mask)
        if n > 1:
            border = np.unique(np.concatenate([holes[0], holes[-1], holes[:, 0], holes[:, -1]]))
            holes[np.isin(holes, border)] = 0
            mask = mask | _keep_labels(holes, n, 1, int(max_hole_px) - 1)
    if dilation_px > 0:
        mask = ndimage.binary_dilation(mask, structure=_disk(int(dilation_px)))
    out = np.zeros_like(full)
    out[y0:y1, x0:x1] = mask
    return out
