"""Per-leaf physiology: schema, states, heterogeneity."""

from __future__ import annotations

import json

import numpy as np
import pytest

from leafprobe.sim.physiology import PARAM_DOC, STATES, params_at, sample_leaf_physiology


@pytest.mark.parametrize("state", STATES)
def test_schema_is_json_and_complete(state):
    phys = sample_leaf_physiology(state, np.random.default_rng(0))
    assert json.loads(json.dumps(phys)) == phys
    assert phys["state"] == state and phys["model"] == "kitajima-butler/1"
    assert set(phys["params"]) == set(PARAM_DOC)
    assert all(len(g) == 2 for g in phys["gradient"].values())


def test_same_seed_same_leaf_and_leaves_differ():
    a = sample_leaf_physiology("dark-acclimated", np.random.default_rng(1))
    b = sample_leaf_physiology("dark-acclimated", np.random.default_rng(1))
    c = sample_leaf_physiology("dark-acclimated", np.random.default_rng(2))
    assert a == b and a != c


def test_states_differ_as_documented():
    rng = np.random.default_rng(3)
    dark = [params_at(sample_leaf_physiology("dark-acclimated", rng)) for _ in range(30)]
    light = [params_at(sample_leaf_physiology("light-stressed", rng)) for _ in range(30)]
    fvfm = lambda p: (1 - p["d0"]) * p["k_p"] / (1 + p["n0"] + p["k_p"])  # noqa: E731
    d = np.array([fvfm(p) for p in dark])
    s = np.array([fvfm(p) for p in light])
    assert 0.78 < d.mean() < 0.86 and d.std() < 0.02  # healthy leaves: 0.83 (Björkman & Demmig 1987)
    assert s.max() < d.min()
    assert all(p["a0"] > 0.5 and p["n0"] > 0 for p in light) and all(p["n0"] == 0 for p in dark)


def test_within_leaf_gradient():
    phys = {"state": "dark-acclimated", "params": {"fm_rel": 1.0, "d0": 0.1},
            "gradient": {"fm_rel": [0.1, 0.0], "d0": [0.0, 0.05]}}
    assert params_at(phys, (1.0, 0.0))["fm_rel"] == pytest.approx(1.1)
    assert params_at(phys, (-1.0, 0.0))["fm_rel"] == pytest.approx(0.9)
    assert params_at(phys, (0.0, 1.0))["d0"] == pytest.approx(0.15)  # additive
    assert params_at(phys)["fm_rel"] == 1.0
    assert params_at(phys, (3.0, 0.0))["fm_rel"] == pytest.approx(1.1)  # clamped at the edge


@pytest.mark.parametrize("phys, loc, message", [
    ({"state": "tired"}, None, "unknown physiological state"),
    ({"state": "dark-acclimated", "params": {"bogus": 1}}, None, "unknown physiology parameter"),
    ({"state": "dark-acclimated"}, (float("nan"), 0.0), "finite"),
    ({"state": "dark-acclimated", "model": "other"}, None, "is not 'kitajima-butler/1'"),
])
def test_errors(phys, loc, message):
    with pytest.raises(ValueError, match=message):
        params_at(phys, loc)
    with pytest.raises(ValueError, match="unknown physiological state"):
        sample_leaf_physiology("tired", np.random.default_rng(0))
