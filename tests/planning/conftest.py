"""Fixtures of the planning tests: simulated plants (digital twin) and their occupancy."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from leafprobe.planning import Occupancy


@functools.lru_cache(maxsize=32)
def twin(kind: str, seed: int, leaves: int):
    """A generated plant and an occupancy from its mesh (vertices + surface samples), cached."""
    from leafprobe.sim.plants import generate_plant

    plant = generate_plant(kind, seed=seed, leaves=leaves)
    pts = np.concatenate([plant.mesh.vertices, plant.mesh.sample(20000, seed=seed)])
    return plant, Occupancy.from_points(pts, cell_m=0.004), pts


@pytest.fixture(scope="session")
def pilea():
    return twin("pilea", 0, 9)


@pytest.fixture(scope="session")
def make_twin():
    """``make_twin(kind, seed, leaves) -> (plant, occupancy, points)``, cached."""
    return twin
