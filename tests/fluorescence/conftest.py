"""Fixtures of the fluorescence tests: protocols, simulated leaves, the artifacts folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from leafprobe.fluorescence import load_protocol

from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sim.physiology import sample_leaf_physiology

#: PNG plots saved by tests (gitignored); look at them after a run.
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
#: The five measurement points of a leaf (leaf-local u, v).
LOCATIONS = [(0.0, 0.0), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="session")
def stress():
    return load_protocol("stress")


@pytest.fixture(scope="session")
def light_curve():
    return load_protocol("light-curve")


@pytest.fixture(scope="session")
def paper_experiment(stress):
    """One dark-acclimated and one high-light leaf (the paper's treatment, simulated), 5 locations
    each, stress protocol."""
    rng = np.random.default_rng(2024)
    out = {}
    for state in ("dark-acclimated", "high-light"):
        leaf = sample_leaf_physiology(state, rng)
        out[state] = (leaf, [simulate_trace(leaf, stress, location=loc, gap_m=rng.uniform(0.001, 0.004),
                                            angle_rad=rng.uniform(0, 0.3), rng=rng) for loc in LOCATIONS])
    return out
