"""Frames and pan/tilt conventions: exact answers on hand-made cases, then properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from leafprobe.geometry import (
    CameraIntrinsics,
    CameraPose,
    HeadKinematics,
    Workspace,
    aim_angles,
    boresight,
    rotation_from_boresight,
    shortest_delta,
    wrap_angle,
)

K = CameraIntrinsics(1640, 1232, 1300.0, 1300.0, 819.5, 615.5)


def test_boresight_axes():
    np.testing.assert_allclose(boresight(0, 0), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(boresight(np.pi / 2, 0), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(boresight(0, np.pi / 2), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(boresight(0, -np.pi / 2), [0, 0, -1], atol=1e-15)


def test_aim_angles_hand_cases():
    assert aim_angles([0, 0, 0], [1, 0, 0]) == pytest.approx((0.0, 0.0))
    assert aim_angles([0, 0, 0], [0, 2, 0]) == pytest.approx((np.pi / 2, 0.0))
    assert aim_angles([0, 0, 0], [1, 0, -1]) == pytest.approx((0.0, -np.pi / 4))
    assert aim_angles([0, 0, 0], [0, 0, -1]) == pytest.approx((0.0, -np.pi / 2))  # gimbal lock: pan 0


def test_camera_frame_is_opencv():
    R = rotation_from_boresight(0.0, 0.0)
    # looking along +x: image right is -y (world), image down is -z
    np.testing.assert_allclose(R, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5), st.floats(-0.5, 0.5))
def test_rotation_is_proper_and_looks_along_boresight(pan, tilt, roll):
    R = rotation_from_boresight(pan, tilt, roll)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[2], boresight(pan, tilt), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3), st.floats(-np.pi, np.pi), st.floats(-0.8, 0.8))
def test_aimed_camera_sees_target_at_principal_point(offset, pan0, tilt0):
    kin = HeadKinematics(pan_zero_rad=pan0, tilt_zero_rad=tilt0, pan_sign=-1)
    cnc = np.array([0.375, 0.05, -0.1])
    target = cnc + np.array(offset) + np.array([0.0, 0.3, -0.1])
    pan_w, tilt_w = aim_angles(kin.gimbal_centre(cnc), target)
    pan_d, tilt_d = kin.device_angles(pan_w, tilt_w)
    pose = kin.camera_pose(cnc, pan_d, tilt_d)
    uv, depth = pose.project(target[None], K)
    assert depth[0] > 0
    np.testing.assert_allclose(uv[0], [K.cx, K.cy], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(pose.centre - kin.gimbal_centre(cnc)), 0.025, atol=1e-12)


def test_sensor_flip_puts_aperture_where_the_lens_was():
    kin = HeadKinematics()
    cnc = np.array([0.3, 0.3, -0.1])
    cam = kin.camera_pose(cnc, 0.4, -0.3)
    aperture, direction = kin.sensor_ray(cnc, 0.4, -0.3 + np.pi)
    np.testing.assert_allclose(aperture, cam.centre, atol=1e-12)
    np.testing.assert_allclose(direction, cam.forward, atol=1e-12)


def test_romi_round_trip_and_colmap_models():
    pose = CameraPose.look_from([0.1, 0.2, 0.3], rotation_from_boresight(1.0, -0.2))
    back = CameraPose.from_romi(**{"rotmat": pose.to_romi()["rotmat"], "tvec_mm": pose.to_romi()["tvec"]})
    np.testing.assert_allclose(back.centre, [0.1, 0.2, 0.3], atol=1e-12)
    assert CameraIntrinsics.from_colmap(K.to_colmap()) == K
    sr = CameraIntrinsics.from_colmap({"model": "SIMPLE_RADIAL", "width": 10, "height": 8, "params": [5, 4.5, 3.5, 0.1]})
    assert (sr.fx, sr.fy, sr.k1) == (5, 5, 0.1)
    with pytest.raises(ValueError, match="not supported"):
        CameraIntrinsics.from_colmap({"model": "FISHEYE", "width": 1, "height": 1, "params": []})


def test_scaled_intrinsics_keep_the_image_of_a_point():
    pose = CameraPose.look_from([0, 0, 0], rotation_from_boresight(0, 0))
    p = np.array([[1.0, 0.1, -0.05]])
    uv_full, _ = pose.project(p, K)
    uv_half, _ = pose.project(p, K.scaled(0.5))
    np.testing.assert_allclose((uv_half + 0.5) * 2 - 0.5, uv_full, atol=1e-9)


def test_angles_wrap():
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    assert shortest_delta(np.radians(170), np.radians(-170)) == pytest.approx(np.radians(20))


def test_workspace_contains():
    ws = Workspace()
    assert ws.contains([[0, 0, 0], [0.75, 0.75, -0.315]]).all()
    assert not ws.contains([[0.76, 0.1, -0.1]])[0]
    assert not ws.contains([[0.01, 0.1, -0.1]], margin_m=0.02)[0]
