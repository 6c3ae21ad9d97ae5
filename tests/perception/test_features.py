"""Eigen-features: exact values on hand-made line / plane / blob clouds, seeds, errors."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.perception._features import FEATURES_PER_SCALE, compute_features, feature_names, voxel_downsample


def _grid_plane(n=40, step=0.001):
    u, v = np.meshgrid(np.arange(n) * step, np.arange(n) * step)
    return np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])


def test_plane_is_planar_and_horizontal():
    f = compute_features(_grid_plane(), scales=(10, 30, 90))
    centre = np.argmin(np.linalg.norm(_grid_plane() - [0.02, 0.02, 0], axis=1))
    for k in (10, 30, 90):
        assert f.column(f"scattering_k{k}")[centre] == pytest.approx(0.0, abs=1e-9)
        assert f.column(f"curvature_k{k}")[centre] == pytest.approx(0.0, abs=1e-9)
        assert f.column(f"verticality_k{k}")[centre] == pytest.approx(0.0, abs=1e-9)
        lin, pla = f.column(f"linearity_k{k}")[centre], f.column(f"planarity_k{k}")[centre]
        assert lin + pla == pytest.approx(1.0)  # L + P + S = 1
        assert pla > 0.6  # a square grid is not isotropic at small k
    assert abs(f.normals[centre, 2]) == pytest.approx(1.0)
    assert f.spacing_m == pytest.approx(0.001)


def test_line_is_linear_with_exact_lambda_convention():
    x = np.arange(200) * 0.001
    line = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    f = compute_features(line + [[0, 0, 0]], scales=(5, 11, 21))
    i = 100
    assert f.column("linearity_k21")[i] == pytest.approx(1.0)
    # lambda convention: for a symmetric neighbourhood of 21 points spaced 1 mm, lambda1 =
    # var = (n^2 - 1) / 12 mm^2 ; width = sqrt(lambda2) = 0
    assert f.column("width_mm_k21")[i] == pytest.approx(0.0, abs=1e-6)
    assert f.column("radius_mm_k21")[i] == pytest.approx(10.0)


def test_lambda_not_sqrt_lambda():
    # 7 points: the centre and +-4, +-2, +-1 mm on the axes: lambda ~ (16, 4, 1), so with
    # e_i = lambda_i / sum: L = 0.75, P = 0.1875, S = 1/16 (the sqrt-lambda variant gives 0.5)
    p = np.array([[0, 0, 0], [4, 0, 0], [-4, 0, 0], [0, 2, 0], [0, -2, 0], [0, 0, 1], [0, 0, -1]]) * 0.001
    f = compute_features(p, scales=(3, 5, 7))
    assert f.column("linearity_k7")[0] == pytest.approx(0.75)
    assert f.column("planarity_k7")[0] == pytest.approx(0.1875)
    assert f.column("scattering_k7")[0] == pytest.approx(1 / 16)
    assert f.column("curvature_k7")[0] == pytest.approx(1 / 21)
    assert f.column("verticality_k7")[0] == pytest.approx(0.0)
    assert f.column("width_mm_k7")[0] == pytest.approx(np.sqrt(2 * 4 / 7))
    assert f.column("thickness_mm_k7")[0] == pytest.approx(np.sqrt(2 * 1 / 7))


def test_seeds_cover_every_point_and_keep_names():
    rng = np.random.default_rng(1)
    p = rng.random((5000, 3)) * [0.05, 0.05, 0.0005]
    f = compute_features(p, seed_voxel_m=0.002)
    assert len(f.seeds) < len(p) / 3
    assert f.values.shape == (len(f.seeds), 3 * len(FEATURES_PER_SCALE))
    assert f.per_point().shape == (len(p), f.values.shape[1])
    assert f.names == feature_names((30, 100, 300))
    assert f.neighbors.shape == (len(f.seeds), 16)
    assert (f.neighbors[:, 0] == np.arange(len(f.seeds))).mean() > 0.95  # itself first
    # the nearest seed really is the nearest
    d_near = np.linalg.norm(p - p[f.seeds][f.nearest_seed], axis=1)
    assert d_near.max() < 0.002 * np.sqrt(3)
    assert f.seed_k[2] < 300


def test_voxel_downsample_one_per_cell():
    p = np.array([[0.0001, 0, 0], [0.0004, 0, 0], [0.0011, 0, 0], [0.0031, 0.0031, 0]])
    idx = voxel_downsample(p, 0.001)
    assert idx.tolist() == [1, 2, 3]  # 0.4 mm is nearer the centre of cell [0, 1) mm than 0.1 mm
    assert voxel_downsample(np.zeros((0, 3)), 0.001).size == 0
    with pytest.raises(InputDataError):
        voxel_downsample(p, 0.0)


def test_errors():
    with pytest.raises(InputDataError, match="at least 4"):
        compute_features(np.zeros((3, 3)))
    with pytest.raises(InputDataError, match="increasing"):
        compute_features(_grid_plane(), scales=(30, 30, 300))
    f = compute_features(_grid_plane(5), scales=(30, 100, 300))  # fewer points than k: clipped
    assert np.isfinite(f.values).all()
    with pytest.raises(KeyError, match="no feature"):
        f.column("nonsense")
