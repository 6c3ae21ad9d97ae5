"""The scan sequence (leafprobe/acquisition/_scan.py): path, files, metadata, atomicity."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData

from leafprobe.acquisition import carving_workspace, run_scan, scan_views
from leafprobe.config import Config, RingConfig, ScanPathConfig
from leafprobe.devices.camera.frontend import Camera
from leafprobe.devices.camera.sim import SimCamera
from leafprobe.devices.factory import open_rig
from leafprobe.errors import DeviceError, WorkspaceLimitError
from leafprobe.geometry import CameraPose
from leafprobe.artifacts import read_scan_record, read_true_cameras, read_true_leaves
from leafprobe.io import read_image
from leafprobe.sim.render import decode_leaf_id_png
from leafprobe.sim.twin import DigitalTwin
from leafprobe.store import GROUND_TRUTH, IMAGES, open_scan


def test_views_are_ordered_on_rings():
    path = ScanPathConfig(rings=(RingConfig(z_m=0.0, views=8), RingConfig(z_m=-0.2, views=6)))
    views = scan_views(path, start_m=[0.0, 0.0, -0.2])
    assert len(views) == 14
    # the nearest ring first (the low one), entered at its nearest view
    assert {v.ring for v in views[:6]} == {1}
    pts = np.array([v.gimbal_centre_m for v in views])
    ring1 = pts[:6]
    d = np.linalg.norm(ring1 - [0.0, 0.0, -0.2], axis=1)
    assert d[0] == d.min()
    np.testing.assert_allclose(np.hypot(pts[:, 0] - 0.375, pts[:, 1] - 0.35), 0.30)
    # each ring goes round once, neighbours only; rings alternate direction
    def turns(p):
        a = np.unwrap(np.arctan2(p[:, 1] - 0.35, p[:, 0] - 0.375))
        return np.diff(a)

    t1, t2 = turns(pts[:6]), turns(pts[6:])
    np.testing.assert_allclose(np.abs(t1), 2 * np.pi / 6)
    np.testing.assert_allclose(np.abs(t2), 2 * np.pi / 8)
    assert np.sign(t1[0]) == -np.sign(t2[0])
    # the ring change is the shortest step available
    assert np.linalg.norm(pts[6] - pts[5]) == pytest.approx(
        np.min(np.linalg.norm(pts[6:] - pts[5], axis=1)))


def test_carving_workspace_comes_from_the_config():
    ws = carving_workspace(ScanPathConfig())
    assert ws == {"x": [225.0, 525.0], "y": [200.0, 500.0], "z": [-315.0, -70.0]}


@pytest.fixture(scope="module")
def small_twin():
    cfg = Config()
    return DigitalTwin.from_config(cfg, plant="chenopodium", seed=3, scale=0.25)


def test_run_scan_writes_images_and_ground_truth(tmp_path, small_twin):
    cfg = Config()
    path = cfg.scan.with_views(6)
    scan = open_scan(tmp_path / "db" / "s", create=True)
    done = []
    with open_rig(cfg.rig, twin=small_twin, fluorometer=False) as rig:
        res = run_scan(scan, rig, path, twin=small_twin, progress=lambda i, n: done.append((i, n)))
    assert res.views == 6 and done[-1] == (6, 6) and done[0] == (0, 6)
    assert res.rig_seconds > 6 * path.settle_s
    images = scan.get_fileset(IMAGES)
    assert images.list_files() == [f"{i:05d}_rgb" for i in range(6)]
    assert images.get_metadata("workspace") == carving_workspace(path)
    gt = scan.get_fileset(GROUND_TRUTH)
    cams = read_true_cameras(scan).cameras
    kin = small_twin.kinematics
    for f in images.get_files():
        img = read_image(f)
        assert img.shape == (small_twin.intrinsics.height, small_twin.intrinsics.width, 3)
        md = f.get_metadata()
        assert md["channel"] == "rgb" and md["shot_id"] == f.id[:5]
        x, y, z, pan, tilt = md["approximate_pose"]
        # the approximate pose (mm, device degrees) gives back the exact camera pose
        pose = kin.camera_pose(np.array([x, y, z]) / 1000, np.radians(pan), np.radians(tilt))
        exact = CameraPose.from_romi(cams[f.id].rotmat, cams[f.id].tvec)
        np.testing.assert_allclose(pose.rotation, exact.rotation, atol=1e-9)
        np.testing.assert_allclose(pose.translation, exact.translation, atol=1e-9)
        # the camera looks at the aim point
        aim = np.asarray(path.aim_m)
        fwd = (aim - pose.centre) / np.linalg.norm(aim - pose.centre)
        assert fwd @ pose.forward > 0.9999
        ids = decode_leaf_id_png(gt.get_file(f"{f.id[:5]}_leafid").read_raw())
        assert ids.shape == img.shape[:2] and ids.max() >= 0
    leaves = read_true_leaves(scan).leaves
    assert len(leaves) == len(small_twin.plant.leaves)
    assert leaves[0].physiology["state"] == small_twin.plant.leaves[0].physiology["state"]
    ply = PlyData.read(str(gt.get_file("mesh").path))
    assert "units mm" in ply.comments
    assert ply["face"]["leaf_id"].min() == -1 and ply["face"]["leaf_id"].max() == len(leaves) - 1
    v = np.column_stack([ply["vertex"][k] for k in "xyz"])
    np.testing.assert_allclose(v / 1000, small_twin.plant.mesh.vertices, atol=1e-5)
    md = read_scan_record(scan)
    assert md.plant.kind == "chenopodium" and md.views == 6
    assert md.intrinsics.width == small_twin.intrinsics.width
    assert md.scan_path["rings"][0]["views"] == 3
    assert md.rig["cnc"]["backend"] == "sim"
    json.dumps(scan.get_metadata("leafprobe"))  # plain JSON on disk


class FailingCamera(SimCamera):
    """A simulated camera that fails on its third picture."""

    def grab(self):
        self.count = getattr(self, "count", 0) + 1
        if self.count == 3:
            raise DeviceError("sim-camera: frame lost")
        return super().grab()


def test_failure_leaves_nothing_half_written(tmp_path, small_twin):
    cfg = Config()
    scan = open_scan(tmp_path / "db" / "s", create=True)
    rig = open_rig(cfg.rig, twin=small_twin, fluorometer=False)
    rig.camera = Camera(FailingCamera(small_twin))
    with rig, pytest.raises(DeviceError, match="frame lost"):
        run_scan(scan, rig, cfg.scan.with_views(5), twin=small_twin)
    assert scan.list_filesets() == []
    assert sorted(p.name for p in scan.path.iterdir()) == ["files.json", "metadata"]
    assert scan.get_metadata() == {}


def test_path_outside_the_workspace_is_refused_before_moving(tmp_path, small_twin):
    cfg = Config()
    scan = open_scan(tmp_path / "db" / "s", create=True)
    path = cfg.scan.model_copy(update={"radius_m": 0.5})
    with open_rig(cfg.rig, twin=small_twin, fluorometer=False) as rig:
        with pytest.raises(WorkspaceLimitError, match="radius_m"):
            run_scan(scan, rig, path, twin=small_twin)
        assert not rig.cnc.is_homed  # nothing moved
    assert scan.list_filesets() == []
