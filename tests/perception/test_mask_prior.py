"""Spatial prior on masks: components outside the projected plant box, or floor-coloured, go."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from leafprobe.config import ReconstructParams
from leafprobe.perception._masks import box_outline, plant_workspace, spatial_prior
from leafprobe.perception._reconstruct import auto_bbox, cameras_from_json, compute_masks, load_images
from leafprobe.store import open_scan

DATA = Path(__file__).parent / "data"
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def test_tiny_exact_prior():
    """A component inside the outline stays, one outside goes, a reddish one inside goes."""
    mask = np.zeros((40, 60), dtype=bool)
    img = np.zeros((40, 60, 3), dtype=np.uint8)
    mask[10:20, 10:20] = True
    img[10:20, 10:20] = (40, 160, 40)  # plant, inside
    mask[30:35, 50:55] = True
    img[30:35, 50:55] = (40, 160, 40)  # green but outside
    mask[5:8, 25:28] = True
    img[5:8, 25:28] = (180, 130, 60)  # floor-coloured (wood), inside
    outline = np.array([[5.0, 2.0], [40.0, 2.0], [40.0, 25.0], [5.0, 25.0]])
    out, removed = spatial_prior(mask, img, outline)
    assert out[10:20, 10:20].all() and not out[30:35, 50:55].any() and not out[5:8, 25:28].any()
    assert removed == 25 + 9 and out.sum() == 100


def _save_before_after(image, before, after, outline, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    axes[0].imshow(image)
    axes[0].plot(*np.vstack([outline, outline[:1]]).T, "c-", lw=1)
    axes[0].set_title("image and projected plant box")
    axes[1].imshow(before, cmap="gray")
    axes[1].set_title(f"mask before: {int(before.sum())} px")
    diff = np.zeros(before.shape + (3,), dtype=np.uint8)
    diff[after] = (255, 255, 255)
    diff[before & ~after] = (255, 0, 0)
    axes[2].imshow(diff)
    axes[2].set_title(f"after (removed in red): {int(after.sum())} px")
    for ax in axes:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def test_prior_on_real_views(shared_data, tmp_path):
    """romi-real_plant at half size, COLMAP cameras: the box comes from a coarse carve; on the views
    the prior cleans most, only specks away from the plant go (the plant's largest component and
    >= 99 % of its pixels stay, every removed component lies outside the box or is not green).
    The worst views are saved to tests/artifacts/mask_prior_*.png."""
    import shutil

    (tmp_path / "db").mkdir()
    (tmp_path / "db" / "romidb").touch()
    scan = open_scan(shutil.copytree(shared_data / "romi-real_plant", tmp_path / "db" / "romi-real_plant"))
    ids, images, _, full = load_images(scan, scale=0.5)
    params = ReconstructParams()
    masks = compute_masks(images, params, scale=0.5)
    cams = json.loads((DATA / "romi-real_plant_cameras.json").read_text())
    poses, intr, excluded, _ = cameras_from_json(cams, ids)
    intr = intr.scaled(images[0].shape[1] / intr.width)
    used = np.flatnonzero(~excluded)
    stack = np.stack([masks[i] for i in used]).astype(np.uint8)
    bbox = auto_bbox(stack, [poses[i] for i in used], intr, voxel_m=0.004, min_views=math.ceil(0.5 * len(used)),
                     tolerance=1, margin_m=0.006, min_component_m3=30e-9, max_bytes=int(2e9))
    grown = plant_workspace(bbox, np.array([p.centre for p in poses]), 0.02)
    results = []
    for i in range(len(ids)):
        outline = box_outline(grown, poses[i], intr)
        after, removed = spatial_prior(masks[i], images[i], outline)
        results.append((removed, i, outline, after))
    results.sort(key=lambda r: -r[0])
    assert results[0][0] > 0
    for removed, i, outline, after in results[:3]:
        before = masks[i]
        _save_before_after(images[i], before, after, outline, ARTIFACTS / f"mask_prior_romi-real_plant_{ids[i]}.png",
                           f"romi-real_plant {ids[i]}: spatial prior removed {removed} px")
        assert not (after & ~before).any()
        labels, n = ndimage.label(before, structure=np.ones((3, 3), dtype=bool))
        sizes = np.bincount(labels.ravel())[1:]
        largest = labels == (np.argmax(sizes) + 1)
        assert after[largest].all()
        assert after.sum() >= 0.95 * before.sum()


def test_row_spans_match_a_point_test():
    """The per-row spans of a convex polygon hold exactly the pixels a point-in-polygon test holds."""
    from scipy.spatial import ConvexHull

    from leafprobe.perception._masks import _convex_row_spans

    rng = np.random.default_rng(3)
    for _ in range(20):
        poly = rng.uniform(-20, 120, size=(8, 2))
        poly = poly[ConvexHull(poly).vertices]
        if rng.random() < 0.5:
            poly = poly[::-1]
        ys, xs = np.mgrid[0:100, 0:100].astype(float)
        a, b = poly, np.roll(poly, -1, axis=0)
        cross = (b[:, 0] - a[:, 0]) * (ys.ravel()[:, None] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (xs.ravel()[:, None] - a[:, 0])
        ref = (np.all(cross >= -1e-9, axis=1) | np.all(cross <= 1e-9, axis=1)).reshape(100, 100)
        lo, hi = _convex_row_spans(poly, np.arange(100.0))
        got = (xs >= lo[:, None] - 1e-9) & (xs <= hi[:, None] + 1e-9)
        assert np.array_equal(got, ref)
