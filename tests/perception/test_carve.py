"""Space carving: the compiled kernels against a plain numpy carve, semantics, and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.geometry import CameraIntrinsics, CameraPose, aim_angles, rotation_from_boresight
from leafprobe.perception import carve, surface_points
from leafprobe.perception._carve import carve_numpy

K = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
CENTRE = np.array([0.3, 0.3, -0.2])
RADIUS = 0.03
BBOX = np.array([[0.25, 0.35], [0.25, 0.35], [-0.25, -0.15]])


def _sphere_views(n=16, intr=K, distort=False):
    """Analytic silhouettes of a sphere seen from two rings."""
    if distort:
        intr = CameraIntrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, k1=-0.05)
    poses, masks = [], []
    vv, uu = np.mgrid[0:intr.height, 0:intr.width]
    for i in range(n):
        th = 2 * math.pi * i / n
        c = CENTRE + [0.3 * math.cos(th), 0.3 * math.sin(th), 0.15 if i % 2 else -0.05]
        R = rotation_from_boresight(*aim_angles(c, CENTRE))
        pose = CameraPose.look_from(c, R)
        # pixel -> ray through the (undistorted) normalised coordinates; distortion is tiny near
        # the centre, so invert it by one fixed-point step (enough for a test silhouette)
        xd, yd = (uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy
        xn, yn = xd, yd
        for _ in range(5):
            r2 = xn * xn + yn * yn
            xn, yn = xd / (1 + intr.k1 * r2), yd / (1 + intr.k1 * r2)
        d = np.stack([xn, yn, np.ones_like(xn)], -1) @ R
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        oc = c - CENTRE
        b = d @ oc
        masks.append(b * b - (oc @ oc - RADIUS ** 2) >= 0)
        poses.append(pose)
    return np.array(masks), poses, intr


@pytest.mark.parametrize("levels", [0, 2, None])
@pytest.mark.parametrize("tolerance", [0, 2])
def test_kernels_match_numpy_carve(levels, tolerance):
    masks, poses, intr = _sphere_views(distort=True)
    ref = carve_numpy(masks, poses, intr, bbox_m=BBOX, voxel_m=0.004, min_views=8, tolerance=tolerance)
    got = carve(masks, poses, intr, bbox_m=BBOX, voxel_m=0.004, min_views=8, tolerance=tolerance,
                coarse_levels=levels)
    assert got.occupancy.shape == ref.shape
    assert ref.sum() > 1000
    assert (got.occupancy != ref).sum() <= 2  # float rounding at pixel borders only
    if levels != 0:
        assert got.tested < ref.size  # coarse-to-fine skipped most voxels


def test_sphere_volume_and_outward_normals():
    masks, poses, intr = _sphere_views(n=24)
    res = carve(masks, poses, intr, bbox_m=BBOX, voxel_m=0.002, min_views=12)
    vol = res.occupancy.sum() * 0.002 ** 3
    true = 4 / 3 * math.pi * RADIUS ** 3
    assert 0.85 * true < vol < 1.2 * true  # the hull hugs a sphere (pixel and voxel sampling)
    pts, normals = surface_points(res.occupancy, res.origin_m, res.voxel_m)
    radial = (pts - CENTRE) / np.linalg.norm(pts - CENTRE, axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", radial, normals)) > 0.97
    assert abs(np.median(np.linalg.norm(pts - CENTRE, axis=1)) - RADIUS) < 0.002


def test_out_of_frame_is_unknown_not_inside():
    """A voxel seen by one view only is kept with min_views=1 and dropped with min_views=2."""
    pose = CameraPose.look_from([0.0, 0.0, 0.0], rotation_from_boresight(0.0, 0.0))
    mask = np.ones((1, 120, 160), dtype=bool)
    box = np.array([[0.5, 0.52], [-0.01, 0.01], [-0.01, 0.01]])
    one = carve(mask, [pose], K, bbox_m=box, voxel_m=0.005, min_views=1, coarse_levels=0)
    assert one.occupancy.all()
    # a second camera that looks away: the box is out of its frame, so it is unknown there
    away = CameraPose.look_from([0.0, 0.0, 0.0], rotation_from_boresight(math.pi, 0.0))
    two = np.ones((2, 120, 160), dtype=bool)
    two[1] = False  # background everywhere it looks: must not matter
    kept = carve(two, [pose, away], K, bbox_m=box, voxel_m=0.005, min_views=1, coarse_levels=0)
    assert kept.occupancy.all()
    dropped = carve(two, [pose, away], K, bbox_m=box, voxel_m=0.005, min_views=2)
    assert not dropped.occupancy.any()


def test_memory_refusal_names_estimate_and_fix():
    masks, poses, intr = _sphere_views(n=4)
    with pytest.raises(InputDataError, match=r"needs about .* GB.*--voxel-mm"):
        carve(masks, poses, intr, bbox_m=[[0, 1], [0, 1], [0, 1]], voxel_m=0.0005)


def test_bad_inputs():
    masks, poses, intr = _sphere_views(n=4)
    with pytest.raises(InputDataError, match="4 masks but 3 cameras"):
        carve(masks, poses[:3], intr, bbox_m=BBOX, voxel_m=0.01)
    with pytest.raises(InputDataError, match="min < max"):
        carve(masks, poses, intr, bbox_m=[[0, 0], [0, 1], [0, 1]], voxel_m=0.01)


def test_subvoxel_points_lie_closer_to_the_surface_than_voxel_centres():
    """A 4 mm carve of a 30 mm sphere (masks of 2 mm pixels): voxel centres sit up to a voxel
    inside the surface; the sub-voxel points (carve test on a lattice inside each surface voxel)
    cut the median radial error by a quarter or more, and every one still passes the carve test."""
    from leafprobe.perception._carve import subvoxel_points

    masks, poses, intr = _sphere_views(n=24)
    voxel = 0.004
    res = carve(masks, poses, intr, bbox_m=BBOX, voxel_m=voxel, min_views=12, tolerance=0)
    pts, normals = surface_points(res.occupancy, res.origin_m, res.voxel_m)
    refined = subvoxel_points(pts, normals, masks, poses, intr, voxel_m=voxel, min_views=12, tolerance=0)
    assert refined.shape == pts.shape
    assert np.all(np.abs(refined - pts) <= voxel)  # never leaves the voxel's neighbourhood
    # a visual hull encloses the sphere: true surface errors are outward, so score the radial error
    err_centres = np.linalg.norm(pts - CENTRE, axis=1) - RADIUS
    err_refined = np.linalg.norm(refined - CENTRE, axis=1) - RADIUS
    assert np.median(np.abs(err_refined)) < 0.75 * np.median(np.abs(err_centres))
    assert abs(np.median(err_refined)) < abs(np.median(err_centres))
    from leafprobe.perception._carve import _point_test, _view_order, pack_cameras

    cams = pack_cameras(poses, intr)
    m8 = np.ascontiguousarray(masks, dtype=np.uint8)
    order = _view_order(len(poses))
    assert all(_point_test(cams, m8, order, *p, 0, 12) == 1 for p in refined)
