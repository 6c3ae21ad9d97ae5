"""Leaf/other scoring: the shipped model file, the forest export, rules and smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.perception._features import compute_features
from leafprobe.perception._leafstem import (
    load_leaf_classifier,
    rule_leaf_probability,
    smooth_labels,
    train_leaf_classifier,
)

from leafclouds import carved_plant


def test_shipped_model_loads_without_pickle_and_separates_a_carved_plant():
    model = load_leaf_classifier()
    assert model.info["scales"] == [30, 100, 300]
    p, lab, _, _ = carved_plant(6, seed=3)
    f = compute_features(p, seed_voxel_m=0.002)
    prob = model.predict_proba(f.values, f.names)
    assert prob.min() >= 0 and prob.max() <= 1
    acc = ((prob > 0.5) == lab[f.seeds]).mean()
    assert acc > 0.85


def test_export_matches_sklearn_and_round_trips(tmp_path):
    from sklearn.ensemble import RandomForestClassifier

    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 3))
    y = (x[:, 0] + 0.5 * x[:, 1] > 0).astype(int)
    m = train_leaf_classifier(x, y, ["a", "b", "c"], n_trees=5, max_depth=4, min_samples_leaf=5)
    ref = RandomForestClassifier(n_estimators=5, max_depth=4, min_samples_leaf=5, random_state=0,
                                 n_jobs=1, class_weight="balanced").fit(x, y)
    np.testing.assert_allclose(m.predict_proba(x, ["a", "b", "c"]), ref.predict_proba(x)[:, 1], atol=1e-12)
    m.save(tmp_path / "m.npz")
    m2 = load_leaf_classifier(tmp_path / "m.npz")
    # columns are picked by name, in any order
    np.testing.assert_allclose(m2.predict_proba(x[:, ::-1], ["c", "b", "a"]), m.predict_proba(x, ["a", "b", "c"]))
    with pytest.raises(InputDataError, match="needs features"):
        m2.predict_proba(x[:, :2], ["a", "b"])
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    with pytest.raises(InputDataError, match="not a leaf classifier"):
        load_leaf_classifier(tmp_path / "bad.npz")


def test_rules_and_smoothing():
    names = ["linearity_k300", "planarity_k300"]
    x = np.array([[0.9, 0.05], [0.1, 0.8]])
    prob = rule_leaf_probability(x, names)
    assert prob[0] < 0.01 and prob[1] > 0.99
    # a lone leaf vote among stem neighbours is smoothed away; a path graph of 5 nodes
    p = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    nb = np.array([[0, 1, 1], [1, 0, 2], [2, 1, 3], [3, 2, 4], [4, 3, 3]])
    ps, lab = smooth_labels(p, nb, iterations=1)
    assert ps[2] == pytest.approx(1 / 3)
    assert lab.tolist() == [0, 0, 0, 0, 0]
    ps0, lab0 = smooth_labels(p, nb, iterations=0)
    assert lab0.tolist() == [0, 0, 1, 0, 0]
    with pytest.raises(InputDataError):
        smooth_labels(p, nb[:3])
    assert smooth_labels(np.zeros(0), np.zeros((0, 3), int))[1].size == 0
