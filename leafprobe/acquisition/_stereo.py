"""The leaf's surface under the sensor, measured from a stereo pair taken at the leaf.

At the photo pose the robot takes the leaf photo and a second one from a pose shifted 10-20 mm
square to the boresight (``plan.json``'s ``stereo`` pose). For each planned measurement point X
and the sensor axis d (out of the leaf, unit), the surface is searched along the line
``X + t d``, ``|t| <= search_m``: every candidate is projected into both photos (the camera poses
come from the CNC positions and gimbal angles through the head kinematics), and the candidate
whose two patches agree best (normalised cross-correlation of grey patches about 3 mm wide on the
leaf) is the surface, refined by a parabola through its neighbours. Only candidates that both
photos see as plant (excess green, ExG = 2g - r - b above ``exg_threshold``) count. With a 15 mm
baseline at 9 cm and 650 px focal length one pixel of disparity is 0.8 mm of depth.

``on_leaf`` tells whether the found point lies at least ``margin_m`` inside the green region of
the first photo (every pixel within that radius is plant), i.e. the location is on a leaf and
away from its edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.geometry import CameraIntrinsics, CameraPose
from leafprobe.perception import excess_green

__all__ = ["SurfaceCheck", "surface_along_axis"]


@dataclass(frozen=True)
class SurfaceCheck:
    """Per measurement point: the correction along the sensor axis and whether it is on a leaf.

    Attributes
    ----------
    correction_m : (K,) ndarray
        Signed distance (metres) along the axis from the planned point to the measured surface
        (positive: the surface is higher, towards the sensor); NaN where no surface was found.
    score : (K,) ndarray
        The best normalised cross-correlation (-1..1; NaN where no candidate was plant).
    on_leaf : (K,) bool ndarray
        The found point is ``margin_m`` inside the plant region of the first photo.
    """

    correction_m: NDArray[np.float64]
    score: NDArray[np.float64]
    on_leaf: NDArray[np.bool_]


def _grey(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    return rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)


def _patches(img: NDArray[np.float32], uv: NDArray[np.float64], half: int) -> tuple[NDArray, NDArray[np.bool_]]:
    """Patches (M, P, P) around the nearest pixels of ``uv`` (M, 2); and which lie inside the image."""
    h, w = img.shape
    c = np.rint(uv).astype(np.int64)
    ok = (c[:, 0] >= half) & (c[:, 0] < w - half) & (c[:, 1] >= half) & (c[:, 1] < h - half)
    c = np.clip(c, half, [w - half - 1, h - half - 1])
    d = np.arange(-half, half + 1)
    rows = c[:, 1, None, None] + d[None, :, None]
    cols = c[:, 0, None, None] + d[None, None, :]
    return img[rows, cols], ok


def _ncc(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    a = a.reshape(len(a), -1).astype(np.float64)
    b = b.reshape(len(b), -1).astype(np.float64)
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    den = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    return np.where(den > 1e-9, (a * b).sum(axis=1) / np.maximum(den, 1e-12), -1.0)


def surface_along_axis(rgb1: ArrayLike, pose1: CameraPose, rgb2: ArrayLike, pose2: CameraPose,
                       intrinsics: CameraIntrinsics, points: ArrayLike, axis: ArrayLike, *,
                       search_m: float = 0.015, step_m: float = 0.0005, patch_m: float = 0.003,
                       margin_m: float = 0.003, exg_threshold: float = 0.12, min_score: float = 0.5
                       ) -> SurfaceCheck:
    """Measure the leaf surface along the sensor axis at each point (see the module docstring).

    Parameters
    ----------
    rgb1, rgb2 : (H, W, 3) uint8 array_like
        The leaf photo and its stereo partner.
    pose1, pose2 : CameraPose
        Their world-to-camera poses.
    intrinsics : CameraIntrinsics
        The camera at the photos' resolution (pixels).
    points : (K, 3) array_like
        Planned measurement points on the leaf surface, metres, world frame.
    axis : (3,) array_like
        Sensor axis out of the leaf (towards the sensor), world frame.
    search_m, step_m : float
        Half-length of the searched line and its step, metres.
    patch_m : float
        Width of the compared patches on the leaf, metres.
    margin_m : float
        Distance from the plant region's edge for ``on_leaf``, metres.
    exg_threshold : float
        Excess-green threshold of plant pixels.
    min_score : float
        Below this correlation no surface is found (NaN correction).
    """
    img1 = np.asarray(rgb1, dtype=np.uint8)
    img2 = np.asarray(rgb2, dtype=np.uint8)
    g1, g2 = _grey(img1), _grey(img2)
    m1 = excess_green(img1, dark_floor=45) > exg_threshold
    m2 = excess_green(img2, dark_floor=45) > exg_threshold
    X = np.atleast_2d(np.asarray(points, dtype=float))
    d = np.asarray(axis, dtype=float)
    d = d / np.linalg.norm(d)
    t = np.arange(-search_m, search_m + 0.5 * step_m, step_m)
    f = 0.5 * (intrinsics.fx + intrinsics.fy)
    corr = np.full(len(X), np.nan)
    score = np.full(len(X), np.nan)
    on_leaf = np.zeros(len(X), dtype=bool)
    h, w = m1.shape
    for k, x in enumerate(X):
        Y = x[None] + t[:, None] * d[None]
        uv1, z1 = pose1.project(Y, intrinsics)
        uv2, z2 = pose2.project(Y, intrinsics)
        if not (np.all(z1 > 0) and np.all(z2 > 0)):
            continue
        half = max(2, int(round(0.5 * f * patch_m / float(np.median(z1)))))
        p1, ok1 = _patches(g1, uv1, half)
        p2, ok2 = _patches(g2, uv2, half)
        c1 = np.clip(np.rint(uv1).astype(int), 0, [w - 1, h - 1])
        c2 = np.clip(np.rint(uv2).astype(int), 0, [w - 1, h - 1])
        green = m1[c1[:, 1], c1[:, 0]] & m2[c2[:, 1], c2[:, 0]] & ok1 & ok2
        if not green.any():
            continue
        s = np.where(green, _ncc(p1, p2), -np.inf)
        j = int(np.argmax(s))
        score[k] = float(s[j])
        if s[j] < min_score:
            continue
        tj = float(t[j])
        if 0 < j < len(t) - 1 and np.isfinite(s[j - 1]) and np.isfinite(s[j + 1]):
            den = s[j - 1] - 2 * s[j] + s[j + 1]
            if den < 0:
                tj += float(np.clip(0.5 * (s[j - 1] - s[j + 1]) / den, -1, 1)) * step_m
        corr[k] = tj
        # on a leaf, margin_m inside its green region of the first photo
        uv, z = pose1.project((x + tj * d)[None], intrinsics)
        r = max(1, int(math.ceil(f * margin_m / float(z[0]))))
        u0, v0 = int(round(uv[0, 0])), int(round(uv[0, 1]))
        if r <= u0 < w - r and r <= v0 < h - r:
            yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
            disk = xx * xx + yy * yy <= r * r
            on_leaf[k] = bool(np.all(m1[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1][disk]))
    return SurfaceCheck(corr, score, on_leaf)
