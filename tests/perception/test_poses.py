"""Robot camera poses from approximate_pose through the head kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from leafprobe.config import KinematicsConfig
from leafprobe.errors import InputDataError
from leafprobe.perception import robot_cameras


def test_romi_circle_cameras_look_at_the_centre():
    """ROMI's Circle path: camera at c - r (cos t, sin t), pan = (t - 90) mod 360 => pan_zero 90."""
    c = np.array([375.0, 375.0, 80.0])
    rows = []
    for t in np.radians([0.0, 6.0, 95.0, 200.0, 359.0]):
        x, y = c[0] - 300 * math.cos(t), c[1] - 300 * math.sin(t)
        rows.append([x, y, 80.0, (math.degrees(t) - 90) % 360, 0.0])
    kin = KinematicsConfig(pan_zero_deg=90, optic_offset_m=0.0).to_kinematics()
    poses = robot_cameras(rows, kin)
    for row, pose in zip(rows, poses):
        np.testing.assert_allclose(pose.centre, np.array(row[:3]) / 1000, atol=1e-12)
        uv, depth = pose.project(c[None] / 1000, _intr())
        np.testing.assert_allclose(uv[0], [99.5, 49.5], atol=1e-9)  # the centre is on the optical axis
        assert depth[0] == pytest.approx(0.3)
        assert pose.rotation[0, 2] == pytest.approx(0.0)  # image x stays horizontal


def test_fixed_downward_tilt_and_accumulated_pan():
    kin = KinematicsConfig(pan_zero_deg=90, tilt_zero_deg=-40, optic_offset_m=0.025).to_kinematics()
    a, b = robot_cameras([[100, 200, 0, -40.5, 0], [100, 200, 0, -40.5 + 720, 0]], kin)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
    assert a.forward[2] == pytest.approx(math.sin(math.radians(-40)))
    # camera 25 mm in front of the gimbal centre along the boresight
    np.testing.assert_allclose(a.centre, [0.1, 0.2, 0.0] + 0.025 * a.forward, atol=1e-12)


def test_bad_poses():
    kin = KinematicsConfig().to_kinematics()
    with pytest.raises(InputDataError, match=r"\(N, 5\)"):
        robot_cameras([[1, 2, 3]], kin)
    with pytest.raises(InputDataError, match="view 1"):
        robot_cameras([[0, 0, 0, 0, 0], [0, np.nan, 0, 0, 0]], kin)


def _intr():
    from leafprobe.geometry import CameraIntrinsics

    return CameraIntrinsics(200, 100, 150.0, 150.0, 99.5, 49.5)
