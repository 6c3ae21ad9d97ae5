import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.planning import Occupancy
from leafprobe.planning._occupancy import densify


def test_distance_to_a_single_point():
    occ = Occupancy([[0.0, 0.0, 0.0]])
    d = occ.distance([[0.03, 0.04, 0.0], [1.0, 0.0, 0.0]], upper_m=0.5)
    assert d == pytest.approx([0.05, 0.5])
    assert Occupancy(np.zeros((0, 3))).distance([[0, 0, 0]], upper_m=0.2) == pytest.approx([0.2])


def test_voxel_pooling_is_conservative():
    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[7, 2, 5] = True
    exact = Occupancy.from_voxels(occ, (0.0, 0.0, 0.0), 0.001, cell_m=0.001)
    pooled = Occupancy.from_voxels(occ, (0.0, 0.0, 0.0), 0.001, cell_m=0.004)
    assert len(exact) == 1 and np.allclose(exact.points[0], [0.007, 0.002, 0.005])
    q = np.random.default_rng(0).uniform(-0.02, 0.03, (200, 3))
    true = np.linalg.norm(q - [0.007, 0.002, 0.005], axis=1)
    assert np.all(pooled.distance(q) <= true + 1e-12)
    assert np.all(exact.distance(q) <= true + 1e-12)
    with pytest.raises(InputDataError, match="3-D"):
        Occupancy.from_voxels(np.zeros((4, 4)), (0, 0, 0), 0.001)


def test_excluding_and_from_points():
    pts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    occ = Occupancy.from_points(pts, cell_m=0.0)
    assert occ.excluding([0.0, 0.0, 0.0], 0.01).distance([[0.0, 0.0, 0.0]]) == pytest.approx([0.1])
    thin = Occupancy.from_points(np.random.default_rng(1).uniform(0, 0.01, (1000, 3)), cell_m=0.005)
    assert len(thin) <= 8


def test_densify():
    w = densify([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]], 0.01)
    assert len(w) == 21 and np.allclose(w[-1], [0.1, 0.1, 0])
    assert np.max(np.linalg.norm(np.diff(w, axis=0), axis=1)) <= 0.01 + 1e-12


def test_slab_exclusion_keeps_leaves_above_the_target():
    pts = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.001], [0.0, 0.0, 0.03]])
    occ = Occupancy(pts)
    ball = occ.excluding([0, 0, 0], 0.05)
    slab = occ.excluding([0, 0, 0], 0.05, normal=[0, 0, 1], half_thickness_m=0.01)
    assert len(ball) == 0 and len(slab) == 1 and np.allclose(slab.points[0], [0, 0, 0.03])


def test_segment_distance_is_conservative_and_tight():
    occ = Occupancy(np.array([[0.0, 0.01, 0.0], [0.5, 0.5, 0.5]]))
    a = np.array([[-0.05, 0.0, 0.0], [0.1, 0.0, 0.0]])
    b = np.array([[0.05, 0.0, 0.0], [0.2, 0.0, 0.0]])
    d = occ.segment_distance(a, b, upper_m=0.5, step_m=0.001)
    exact = np.array([0.01, np.hypot(0.1, 0.01)])
    assert np.all(d <= exact + 1e-12) and np.all(d >= exact - 0.001)
