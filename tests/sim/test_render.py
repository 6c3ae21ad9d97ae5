"""The renderer (leafprobe/sim/render.py): ground-truth images agree with the plant."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.config import IntrinsicsConfig
from leafprobe.geometry import HeadKinematics, aim_angles
from leafprobe.sim.plants import Part, generate_plant
from leafprobe.sim.render import Renderer, decode_leaf_id_png, encode_leaf_id_png

AIM = np.array([0.375, 0.35, -0.22])


def pose_at(angle: float, z: float, radius: float = 0.30):
    kin = HeadKinematics()
    pos = np.array([0.375 + radius * np.cos(angle), 0.35 + radius * np.sin(angle), z])
    pan, tilt = aim_angles(pos, AIM)
    return kin.camera_pose(pos, *kin.device_angles(pan, tilt))


@pytest.fixture(scope="module")
def scene():
    plant = generate_plant("pilea", seed=0)
    return plant, Renderer(plant, threads=2)


@pytest.fixture(scope="module")
def intr():
    return IntrinsicsConfig().to_intrinsics().scaled(0.5)


@pytest.mark.parametrize("angle, z", [(0.3, 0.0), (2.0, -0.2), (4.4, 0.0)])
def test_projected_centroid_falls_on_its_leaf(scene, intr, angle, z):
    plant, renderer = scene
    pose = pose_at(angle, z)
    res = renderer.render(pose, intr)
    uv, depth = pose.project(np.array([leaf.centroid_m for leaf in plant.leaves]), intr)
    checked = 0
    for leaf, (u, v), d in zip(plant.leaves, uv, depth):
        x, y = int(round(u)), int(round(v))
        assert 0 <= x < intr.width and 0 <= y < intr.height, "every leaf is in the picture"
        view = np.asarray(leaf.centroid_m) - pose.centre
        if abs(np.dot(leaf.normal, view)) < 0.2 * np.linalg.norm(view):
            continue  # seen nearly edge-on: may be thinner than a pixel
        if abs(res.depth[y, x] - d) < 0.002:  # the centroid is not hidden behind something
            assert res.leaf_id[y, x] == leaf.id
            assert res.part[y, x] == Part.LEAF
            checked += 1
        else:
            assert res.depth[y, x] < d  # hidden, so something is in front
    assert checked >= len(plant.leaves) // 2


def test_picture_looks_like_the_real_scanners(scene, intr):
    plant, renderer = scene
    res = renderer.render(pose_at(0.3, 0.0), intr)
    rgb = res.rgb.astype(float)
    # black background (above the floor's far edge), dark grey floor, green textured leaves
    assert np.all(rgb[res.part == Part.NONE] == 0)
    assert (res.part[0] == Part.NONE).all()
    floor = rgb[res.part == Part.FLOOR]
    assert 15 < floor.mean() < 90 and np.abs(floor[:, 0] - floor[:, 1]).mean() < 3
    leaf = rgb[res.leaf_id >= 0]
    assert np.all(leaf[:, 1].mean() > 1.5 * leaf[:, [0, 2]].mean(axis=0))
    assert leaf[:, 1].std() > 8  # textured, not flat
    # labels agree: leaf pixels are exactly the LEAF part pixels
    assert np.array_equal(res.leaf_id >= 0, res.part == Part.LEAF)
    assert set(np.unique(res.leaf_id)) <= set(range(-1, len(plant.leaves)))
    assert res.rays < intr.width * intr.height  # only near the plant


def test_noise_is_seeded_and_has_its_sigma(scene, intr):
    _, renderer = scene
    pose = pose_at(1.0, 0.0)
    clean = renderer.render(pose, intr).rgb.astype(float)
    a = renderer.render(pose, intr, noise_sigma=3.0, rng=np.random.default_rng(1)).rgb.astype(float)
    b = renderer.render(pose, intr, noise_sigma=3.0, rng=np.random.default_rng(1)).rgb.astype(float)
    assert np.array_equal(a, b)
    diff = (a - clean)[clean > 10]
    assert diff.std() == pytest.approx(3.0, rel=0.1)
    assert abs(diff.mean()) < 0.1
    with pytest.raises(ValueError, match="rng"):
        renderer.render(pose, intr, noise_sigma=1.0)


def test_distortion_moves_pixels_like_the_camera_model(scene, intr):
    plant, renderer = scene
    from dataclasses import replace

    dist = replace(intr, k1=-0.1, k2=0.02)
    pose = pose_at(0.3, 0.0)
    res = renderer.render(pose, dist)
    uv, depth = pose.project(np.array([leaf.centroid_m for leaf in plant.leaves]), dist)
    hits = [res.leaf_id[int(round(v)), int(round(u))] == leaf.id
            for leaf, (u, v), d in zip(plant.leaves, uv, depth)
            if abs(res.depth[int(round(v)), int(round(u))] - d) < 0.002]
    assert len(hits) >= len(plant.leaves) // 2 and all(hits)


def test_leaf_id_png_round_trip():
    ids = np.array([[-1, 0, 1], [41, -1, 65534]], dtype=np.int32)
    data = encode_leaf_id_png(ids)
    from PIL import Image
    import io

    with Image.open(io.BytesIO(data)) as im:
        assert im.mode.startswith("I")  # 16-bit greyscale
        assert np.asarray(im).max() == 65535
    np.testing.assert_array_equal(decode_leaf_id_png(data), ids)
    with pytest.raises(ValueError, match="16-bit"):
        encode_leaf_id_png(np.array([[70000]]))
