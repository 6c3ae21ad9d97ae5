"""Rig calibration: fitting the head kinematics, the rig TOML, the `calibrate` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.config import IntrinsicsConfig, KinematicsConfig, load_config
from leafprobe.errors import InputDataError
from leafprobe.geometry import CameraPose, HeadKinematics
from leafprobe.perception._calibrate import fit_kinematics, pose_differences, rig_toml
from leafprobe.perception._poses import robot_cameras


def _circle_scan(n: int = 40, *, radius_mm: float = 300.0, centre=(375.0, 350.0)) -> np.ndarray:
    """Approximate poses of a Plant3DImager-like circle: accumulated device pan, tilt 0, z 0."""
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.3
    x = centre[0] + radius_mm * np.cos(theta)
    y = centre[1] + radius_mm * np.sin(theta)
    # the camera looks at the centre: world pan = theta + pi; device pan = world - 90 deg
    pan_dev = np.degrees(theta + np.pi) - 90.0
    return np.stack([x, y, np.zeros(n), pan_dev, np.zeros(n)], axis=1)


def _perturb(poses: list[CameraPose], rng: np.random.Generator, *, angle_deg: float, pos_m: float) -> list[CameraPose]:
    out = []
    for p in poses:
        dR = Rotation.from_rotvec(rng.normal(0, math.radians(angle_deg), 3)).as_matrix()
        out.append(CameraPose.look_from(p.centre + rng.normal(0, pos_m, 3), dR @ p.rotation))
    return out


@pytest.mark.parametrize("sign", [1, -1])
def test_fit_kinematics_recovers_the_head(sign: int) -> None:
    approx = _circle_scan()
    if sign == -1:
        approx[:, 3] = -approx[:, 3]
    truth = HeadKinematics(mount_offset_m=(0.002, -0.003, 0.001), pan_zero_rad=math.radians(90.0),
                           pan_sign=sign, tilt_zero_rad=math.radians(-32.0), camera_roll_rad=math.radians(1.5),
                           pan_axis_tilt_rad=(math.radians(2.5), math.radians(-0.5)))
    observed = _perturb(robot_cameras(approx, truth), np.random.default_rng(0), angle_deg=0.05, pos_m=0.0005)
    observed[5] = None  # a view COLMAP did not register
    fit = fit_kinematics(approx, observed)
    k = fit.kinematics
    assert k.pan_sign == sign
    assert math.degrees(abs(k.pan_zero_rad - truth.pan_zero_rad)) < 0.05
    assert math.degrees(abs(k.tilt_zero_rad - truth.tilt_zero_rad)) < 0.05
    assert math.degrees(abs(k.camera_roll_rad - truth.camera_roll_rad)) < 0.05
    assert np.allclose(k.mount_offset_m, truth.mount_offset_m, atol=3e-4)
    assert np.allclose(np.degrees(k.pan_axis_tilt_rad), [2.5, -0.5], atol=0.05)
    assert not fit.used[5] and np.isnan(fit.position_residuals_m[5])
    assert np.nanmedian(fit.position_residuals_m) < 0.0015
    assert np.degrees(np.nanmedian(fit.angle_residuals_rad)) < 0.15


def test_fit_kinematics_ignores_an_outlier() -> None:
    approx = _circle_scan(30)
    truth = HeadKinematics(pan_zero_rad=math.radians(90.0), tilt_zero_rad=math.radians(-20.0))
    observed = robot_cameras(approx, truth)
    observed[3] = CameraPose.look_from(observed[3].centre + [0.03, 0, 0], np.eye(3))
    k = fit_kinematics(approx, observed).kinematics
    assert math.degrees(abs(k.tilt_zero_rad - truth.tilt_zero_rad)) < 0.05
    assert math.degrees(abs(k.pan_zero_rad - truth.pan_zero_rad)) < 0.05


def test_fit_kinematics_refuses_too_few_views() -> None:
    approx = _circle_scan(4)
    with pytest.raises(InputDataError, match="at least 3"):
        fit_kinematics(approx, [None, None, robot_cameras(approx[:1], HeadKinematics())[0], None])
    with pytest.raises(InputDataError, match=r"\(N, 5\)"):
        fit_kinematics(approx[:, :3], [None] * 4)


def test_pose_differences() -> None:
    a = CameraPose.look_from([0, 0, 0], np.eye(3))
    b = CameraPose.look_from([0.003, 0.004, 0], Rotation.from_euler("z", 2, degrees=True).as_matrix())
    d, ang = pose_differences([a, a, None], [b, a, a])
    assert d[0] == pytest.approx(0.005) and np.degrees(ang[0]) == pytest.approx(2.0)
    assert d[1] == 0 and np.isnan(d[2]) and np.isnan(ang[2])


def test_rig_toml_round_trips_through_load_config(tmp_path) -> None:
    kin = KinematicsConfig(mount_offset_m=(0.001, -0.002, 0.0), pan_zero_deg=90.25, pan_sign=-1,
                           tilt_zero_deg=-31.5, camera_roll_deg=0.75, pan_axis_tilt_deg=(2.5, -0.25))
    intr = IntrinsicsConfig(width=2304, height=1296, fx=1725.5, fy=1725.5, cx=1151.5, cy=647.5, k1=0.01, k2=-0.02)
    path = tmp_path / "rig.toml"
    path.write_text(rig_toml(kin, intr, comment="test\nsecond line"))
    cfg = load_config(path)
    assert cfg.rig.kinematics == kin
    assert cfg.rig.intrinsics == intr


def test_calibrate_cli_on_a_real_scan(tmp_path, real_plant_subset, colmap_subset_workdir) -> None:
    """Calibrate on 20 views of romi-real_plant (ROMI's pan convention: pan_zero 90 deg)."""
    out = tmp_path / "rig.toml"
    runner = CliRunner()
    args = ["calibrate", str(real_plant_subset), "--out", str(out), "--max-image-size", "720",
            "--workdir", str(colmap_subset_workdir), "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    assert payload["registered"] == payload["views"] == 20
    cfg = load_config(out)
    k = cfg.rig.kinematics
    assert k.pan_sign == 1
    assert abs((k.pan_zero_deg - 90.0 + 180) % 360 - 180) < 5.0
    assert -30.0 < k.tilt_zero_deg < -10.0  # the camera looks down (~20 deg) while the gimbal reports 0
    assert (cfg.rig.intrinsics.width, cfg.rig.intrinsics.height) == (1440, 1080)
    assert 1000 < cfg.rig.intrinsics.fx < 1350  # COLMAP on the full set finds ~1162 px
    assert payload["fit_angle_median_deg"] < 1.0  # 20 views at 720 px; the full set fits tighter
    assert payload["fit_position_median_mm"] < 5.0
    # robot poses with the written rig reproduce the aligned COLMAP cameras of the views
    assert payload["used_in_fit"] >= 15
    # refuses to overwrite without --force, and says so
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "--force" in again.output


def test_calibrate_cli_refuses_a_scan_without_poses(tmp_path, real_plant_subset) -> None:
    import shutil

    db = tmp_path / "db"
    shutil.copytree(real_plant_subset.parent, db)
    md = db / real_plant_subset.name / "metadata" / "images"
    first = sorted(md.glob("*.json"))[0]
    data = json.loads(first.read_text())
    del data["approximate_pose"]
    first.write_text(json.dumps(data))
    out = tmp_path / "rig.toml"
    result = CliRunner().invoke(app, ["calibrate", str(db / real_plant_subset.name), "--out", str(out)])
    assert result.exit_code == 2
    assert "approximate_pose" in result.output
    assert not out.exists()


def test_vectorised_rotations_match_geometry() -> None:
    from leafprobe.geometry import rotation_from_boresight
    from leafprobe.perception._calibrate import _rotations

    pan, tilt = np.array([0.3, 2.0, -1.0, 4.0]), np.array([-0.5, 0.1, 0.4, -1.2])
    R = _rotations(pan, tilt, 0.07)
    for i in range(4):
        assert np.allclose(R[i], rotation_from_boresight(pan[i], tilt[i], 0.07), atol=1e-12)


def test_pan_axis_tilt_defaults_to_the_vertical_axis() -> None:
    """The new kinematic field changes nothing by default, and tilts the camera when set."""
    plain = HeadKinematics(pan_zero_rad=0.3, tilt_zero_rad=-0.6)
    zero = HeadKinematics(pan_zero_rad=0.3, tilt_zero_rad=-0.6, pan_axis_tilt_rad=(0.0, 0.0))
    a, b = plain.camera_pose([0.1, 0.2, 0.0], 0.4, 0.0), zero.camera_pose([0.1, 0.2, 0.0], 0.4, 0.0)
    assert np.array_equal(a.rotation, b.rotation) and np.array_equal(a.translation, b.translation)
    tilted = HeadKinematics(pan_zero_rad=0.3, tilt_zero_rad=-0.6, pan_axis_tilt_rad=(0.0, math.radians(2.0)))
    c = tilted.camera_pose([0.1, 0.2, 0.0], 0.4, 0.0)
    _, ang = pose_differences([a], [c])
    assert 0.5 < np.degrees(ang[0]) <= 2.0 + 1e-9
    origin, direction = tilted.sensor_ray([0.1, 0.2, 0.0], 0.4, 0.0)
    assert np.allclose(direction, -c.forward)
    assert KinematicsConfig(pan_axis_tilt_deg=(0.0, 2.0)).to_kinematics() == tilted.__class__(
        pan_axis_tilt_rad=(0.0, math.radians(2.0)))
