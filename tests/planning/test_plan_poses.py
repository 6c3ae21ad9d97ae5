import math

import numpy as np
import pytest

from leafprobe.geometry import CameraIntrinsics, HeadKinematics
from leafprobe.planning import photo_pose, sensor_pose
from leafprobe.planning._poses import cone_directions, sensor_gap, unit_normal

K = CameraIntrinsics(1640, 1232, 1300.0, 1300.0, 819.5, 615.5)
C = np.array([0.40, 0.33, -0.22])


@pytest.mark.parametrize("n", [[0.0, 0.0, 1.0], [0.3, -0.2, 0.9], [1.0, 0.0, 0.0], [-0.5, 0.5, -0.2]])
@pytest.mark.parametrize("kin", [HeadKinematics(), HeadKinematics(mount_offset_m=(0.01, -0.02, 0.05),
                                                                  pan_zero_rad=0.7, pan_sign=-1, tilt_zero_rad=-0.3)])
def test_photo_pose_aims_the_camera_at_the_centroid(n, kin):
    n = unit_normal(n)
    g, pan, tilt = photo_pose(C, n, distance_m=0.09, reference="lens", optic_offset_m=kin.optic_offset_m)
    assert np.linalg.norm(g - C) == pytest.approx(0.115)
    pose = kin.camera_pose(kin.cnc_position(g), *kin.device_angles(pan, tilt))
    assert np.linalg.norm(pose.centre - C) == pytest.approx(0.09)
    uv, depth = pose.project(C[None], K)
    assert depth[0] > 0
    assert np.allclose(uv[0], [K.cx, K.cy], atol=1e-6)


def test_photo_reference_gimbal_is_the_published_point():
    g, _, _ = photo_pose(C, np.array([0, 0, 1.0]), distance_m=0.09, reference="gimbal")
    assert np.allclose(g, C + [0, 0, 0.09])
    with pytest.raises(ValueError, match="lens"):
        photo_pose(C, np.array([0, 0, 1.0]), reference="tip")


@pytest.mark.parametrize("n", [[0.0, 0.0, 1.0], [0.3, -0.2, 0.9], [0.0, 1.0, 0.0]])
def test_sensor_pose_puts_the_aperture_5mm_from_the_leaf_along_the_normal(n):
    kin = HeadKinematics(pan_zero_rad=0.2, pan_sign=-1)
    n = unit_normal(n)
    g, pan, tilt = sensor_pose(C, n, gap_m=0.005, optic_offset_m=0.025)
    assert np.linalg.norm(g - C) == pytest.approx(0.03)
    _, ptilt = photo_pose(C, n)[1:]
    assert tilt - ptilt == pytest.approx(math.pi)
    aperture, axis = kin.sensor_ray(kin.cnc_position(g), *kin.device_angles(pan, tilt))
    assert np.degrees(np.arccos(np.clip(axis @ -n, -1, 1))) < 1e-6
    assert sensor_gap(aperture, axis, C, n) == pytest.approx(0.005)


def test_cone_directions():
    n = unit_normal([0.2, 0.1, 1.0])
    d = cone_directions(n, 30.0, rings=2, per_ring=8)
    assert len(d) == 17 and np.allclose(d[0], n)
    ang = np.degrees(np.arccos(np.clip(d @ n, -1, 1)))
    assert np.all(np.diff(ang) >= -1e-9) and ang.max() == pytest.approx(30.0)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)


def test_unit_normal_rejects_bad_normals():
    assert unit_normal([np.nan, 0, 1]) is None
    assert unit_normal([0, 0, 0]) is None
    assert unit_normal([0, 0, 2]) == pytest.approx([0, 0, 1])
