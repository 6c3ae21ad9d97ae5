"""Ambient light leaking into the "dark" phases: simulated by the twin's Ambit, read from its
ambient channel, flagged by the analysis."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.config import config_from_dict
from leafprobe.devices.factory import open_fluorometer
from leafprobe.fluorescence import analyze_trace
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sim.physiology import sample_leaf_physiology


def test_dark_phases_with_ambient_light_are_flagged(stress):
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    closed = analyze_trace(simulate_trace(leaf, stress, rng=np.random.default_rng(1)))
    assert not any(f.startswith("ambient_light") for f in closed.flags)
    leaky = analyze_trace(simulate_trace(leaf, stress, rng=np.random.default_rng(1), ambient_umol=60.0))
    assert {"ambient_light:dark1", "ambient_light:dark2"} <= set(leaky.flags)
    # the leak is physiology, not only a flag: the "Fo" is raised and Fv/Fm(25 s) falls
    assert leaky.parameters["fo"] > closed.parameters["fo"] * 1.03
    assert leaky.parameters["fv_fm"] < closed.parameters["fv_fm"] - 0.01
    # below the threshold: no flag
    faint = analyze_trace(simulate_trace(leaf, stress, rng=np.random.default_rng(1), ambient_umol=2.0))
    assert not any(f.startswith("ambient_light") for f in faint.flags)
    strict = analyze_trace(simulate_trace(leaf, stress, rng=np.random.default_rng(1), ambient_umol=2.0),
                           ambient_dark_max_umol=1.0)
    assert "ambient_light:dark1" in strict.flags


def test_sim_ambit_reads_the_configured_ambient_light(stress):
    cfg = config_from_dict({"rig": {"ambit": {"backend": "sim", "ambient_umol": 80.0}}})
    with open_fluorometer(cfg.rig) as ambit:
        assert ambit.backend.ambient_umol == 80.0  # the simulated sensor below the frontend
        trace = ambit.run(stress)
    assert trace.extra["ambient_par_umol"].mean() == pytest.approx(80.0, rel=0.05)
    assert trace.extra["ambient_sun_vis"].mean() > 300
    default = config_from_dict({})
    with open_fluorometer(default.rig) as ambit:
        assert ambit.backend.ambient_umol == 0.0
