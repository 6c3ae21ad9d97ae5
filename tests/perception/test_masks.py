"""Excess Green masks: exact values on tiny images, then real scans, then errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from leafprobe.errors import InputDataError
from leafprobe.perception import excess_green, otsu_threshold, plant_mask


def test_excess_green_exact_values():
    img = np.array([[[0, 0, 0], [10, 20, 10], [255, 255, 255], [2, 5, 1]]], dtype=np.uint8)
    exg = excess_green(img)
    # 2g - r - b with chromaticity: (3G - S) / S
    np.testing.assert_allclose(exg[0], [0.0, (60 - 40) / 40, 0.0, (15 - 8) / 8], rtol=1e-6)
    floored = excess_green(img, dark_floor=45)
    assert floored[0, 3] == -1.0 and floored[0, 1] == -1.0  # sums 8 and 40 are under the floor
    assert floored[0, 2] == 0.0


def test_darkness_floor_removes_jpeg_noise_in_black():
    img = np.zeros((40, 40, 3), dtype=np.uint8)
    img[::3, ::3] = (1, 6, 1)  # near-black noise with a huge ExG
    img[10:20, 10:20] = (40, 160, 40)  # a leaf
    noisy = plant_mask(img, dark_floor=0, min_blob_px=0)
    clean = plant_mask(img, dark_floor=45, min_blob_px=0)
    assert noisy.sum() > clean.sum() == 100
    assert clean[10:20, 10:20].all()


def test_blobs_holes_and_dilation():
    img = np.zeros((60, 60, 3), dtype=np.uint8)
    img[10:40, 10:40] = (40, 160, 40)
    img[20:23, 20:23] = (200, 200, 200)  # a specular highlight: a 9-px hole
    img[50:52, 50:52] = (40, 160, 40)  # a 4-px blob
    m = plant_mask(img, min_blob_px=10, max_hole_px=20, dilation_px=0)
    assert m.sum() == 900 and not m[50:52, 50:52].any()
    kept_hole = plant_mask(img, min_blob_px=10, max_hole_px=0, dilation_px=0)
    assert kept_hole.sum() == 891
    dilated = plant_mask(img, min_blob_px=10, max_hole_px=20, dilation_px=2)
    assert dilated.sum() > 900 and dilated[8, 20] and not dilated[7, 20]


def test_otsu_threshold_splits_two_modes():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.normal(0.0, 0.02, 5000), rng.normal(0.5, 0.05, 500)])
    t = otsu_threshold(v)
    ts = np.linspace(v.min(), v.max(), 2001)  # brute-force maximum of the between-class variance
    bcv = [(v <= x).sum() * (v > x).sum() * (v[v <= x].mean() - v[v > x].mean()) ** 2
           if 0 < (v <= x).sum() < len(v) else 0 for x in ts]
    assert abs(t - ts[int(np.argmax(bcv))]) < 2 * (v.max() - v.min()) / 256
    assert 495 <= (v > t).sum() <= 510
    assert otsu_threshold(np.full(10, 0.3)) == 0.3


def test_plant_free_image_gives_an_empty_mask_with_otsu():
    rng = np.random.default_rng(1)
    grey = np.clip(rng.normal(60, 1, (50, 50, 3)), 0, 255).astype(np.uint8)
    assert not plant_mask(grey, threshold=None).any()


@pytest.mark.parametrize("scan,fraction", [("chenopodium-20250729", (0.005, 0.06)),
                                          ("romi-real_plant", (0.005, 0.06))])
def test_real_scan_masks(shared_data, scan, fraction):
    """On the real scans the mask is the plant: a few percent of the image, in one main blob."""
    from scipy import ndimage

    with Image.open(shared_data / scan / "images" / "00010_rgb.jpg") as im:
        img = np.asarray(im.convert("RGB").reduce(2))  # half resolution: pixel sizes / 4
    m = plant_mask(img, min_blob_px=8, max_hole_px=100)
    assert fraction[0] < m.mean() < fraction[1]
    labels, n = ndimage.label(m, structure=np.ones((3, 3)))
    sizes = np.bincount(labels.ravel())[1:]
    assert sizes.max() > 0.5 * m.sum()  # the plant (not noise) dominates
    otsu = plant_mask(img, threshold=None, min_blob_px=8, max_hole_px=100)
    inter = (otsu & m).sum() / max(otsu.sum(), 1)
    assert inter > 0.9  # Otsu's choice lies close to the tuned threshold


def test_bad_image_shape():
    with pytest.raises(InputDataError, match="RGB"):
        plant_mask(np.zeros((4, 4), dtype=np.uint8))
    with pytest.raises(InputDataError, match="finite"):
        otsu_threshold(np.array([np.nan]))
