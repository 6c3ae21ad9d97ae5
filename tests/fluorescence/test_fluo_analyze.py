"""Analysis of simulated traces with known parameters, and of bad traces."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from leafprobe.errors import ProtocolError, TraceError
from leafprobe.fluorescence import Trace, analyze_trace
from leafprobe.sim.leaf_model import SensorModel, simulate_trace, true_parameters
from leafprobe.sim.physiology import sample_leaf_physiology

NOISE_LEVELS = [0.0, 0.5, 1.0, 2.0]


@pytest.fixture(scope="module")
def leaves():
    rng = np.random.default_rng(11)
    return [sample_leaf_physiology(s, rng) for s in ("dark-acclimated", "dark-acclimated", "shade")]


def test_recovers_fv_fm_within_0_01_and_npq_within_5_percent(stress, leaves):
    """The Fm estimator on realistic flashes (I-P rise, in-flash decline, noise) against what the
    flashes really reach (``*_flash``); the flashes themselves fall short of perfect saturation
    by a few per cent in an activated leaf, bounded here (the physics, not the estimator)."""
    worst = {"fv_fm": 0.0, "npq": 0.0}
    for i, leaf in enumerate(leaves):
        truth = true_parameters(leaf, stress)
        assert abs(truth["fv_fm_flash"] - truth["fv_fm"]) < 0.01
        assert truth["npq_flash"] == pytest.approx(truth["npq"], rel=0.12)
        assert 0.9 < truth["saturation2"] < 1.0
        for noise in NOISE_LEVELS:
            tr = simulate_trace(leaf, stress, noise=noise, gap_m=0.001 + 0.001 * i,
                                rng=np.random.default_rng(100 * i + int(10 * noise)))
            res = analyze_trace(tr)
            p = res.parameters
            assert res.flags == []
            assert abs(p["fv_fm"] - truth["fv_fm_flash"]) < 0.01, (leaf["state"], noise)
            assert p["npq"] == pytest.approx(truth["npq_flash"], rel=0.05), (leaf["state"], noise)
            worst["fv_fm"] = max(worst["fv_fm"], abs(p["fv_fm"] - truth["fv_fm_flash"]))
            worst["npq"] = max(worst["npq"], abs(p["npq"] / truth["npq_flash"] - 1))
    print(f"worst errors: |dFv/Fm| = {worst['fv_fm']:.4f}, |dNPQ|/NPQ = {100 * worst['npq']:.1f} %")


def test_ratios_do_not_depend_on_the_gap(stress, leaves):
    leaf = leaves[0]
    out = [analyze_trace(simulate_trace(leaf, stress, gap_m=g, noise=0.0)).parameters for g in (0.0015, 0.003, 0.005)]
    assert out[0]["fm"] > 2 * out[2]["fm"]  # absolute counts fall with the gap
    for k in ("fv_fm", "npq", "phi_psii", "stress_ratio"):
        assert max(o[k] for o in out) - min(o[k] for o in out) < 0.005, k


def test_all_stress_protocol_parameters_are_reported(stress, leaves):
    res = analyze_trace(simulate_trace(leaves[0], stress, rng=np.random.default_rng(0)))
    names = {"fo", "fm", "fv_fm", "fm_dark_s", "fs", "fm_prime", "phi_psii", "npq", "qp", "ql", "qn", "phi_no",
             "phi_npq", "fo_prime", "fvp_fmp", "retr", "etr", "stress_ratio", "f_post1", "f_dark"}
    assert names <= set(res.parameters)
    assert "npq_t" not in res.parameters and res.fo_prime_source == "calculated"  # no NPQ(T) from a calculated Fo'
    assert res.parameters["fm_dark_s"] == 25.0
    assert res.parameters["etr"] == pytest.approx(res.parameters["phi_psii"] * 400.0 * 0.84 * 0.5)
    p = res.parameters
    assert 0 <= p["phi_psii"] <= p["fvp_fmp"] <= p["fv_fm"] < 1
    assert 0 <= p["qp"] <= 1 and 0 <= p["ql"] <= 1
    assert p["phi_psii"] + p["phi_npq"] + p["phi_no"] == pytest.approx(1.0)
    assert p["retr"] == pytest.approx(p["phi_psii"] * 400.0)
    assert set(res.windows) == {"fo", "fm", "fs", "fm_prime", "f_post1", "f_dark"}
    assert res.windows["fo"]["phase"] == "dark1" and res.windows["fo"]["n"] >= 55
    assert res.windows["f_post1"]["start_s"] == pytest.approx(26.52, abs=0.1)


# ------------------------------------------------------------------------------- bad traces
def test_too_short_trace_is_an_error(stress, leaves):
    tr = simulate_trace(leaves[0], stress, rng=np.random.default_rng(0))
    cut = Trace(time_s=tr.time_s[:400], fluorescence=tr.fluorescence[:400], actinic_umol=tr.actinic_umol[:400],
                protocol="stress", phase=tr.phase[:400], metadata=tr.metadata)
    with pytest.raises(TraceError, match="too short for protocol 'stress'.*actinic, flash2, dark2"):
        analyze_trace(cut)
    # without phase indices the same is found from the times
    with pytest.raises(TraceError, match="too short"):
        analyze_trace(replace(cut, phase=None))


def test_all_zero_trace_is_an_error(stress, leaves):
    tr = simulate_trace(leaves[0], stress, rng=np.random.default_rng(0))
    with pytest.raises(TraceError, match="all zero.*no fluorescence signal"):
        analyze_trace(replace(tr, fluorescence=np.zeros(len(tr))))


def test_nan_trace_is_an_error(stress, leaves):
    tr = simulate_trace(leaves[0], stress, rng=np.random.default_rng(0))
    f = tr.fluorescence.copy()
    f[500] = np.nan
    with pytest.raises(TraceError, match="1 NaN"):
        analyze_trace(replace(tr, fluorescence=f))


def test_clipped_flash_is_flagged_and_gives_no_number(stress, leaves):
    hot = SensorModel(gain_counts=120000.0)  # at zero gap the flash saturates the 16-bit detector
    tr = simulate_trace(leaves[0], stress, gap_m=0.0, sensor=hot, rng=np.random.default_rng(0))
    assert tr.fluorescence.max() == 65535
    res = analyze_trace(tr)
    assert "clipped" in res.flags and "clipped:fm" in res.flags
    for k in ("fm", "fv_fm", "npq", "stress_ratio"):
        assert res.parameters[k] is None
    assert res.parameters["fo"] is not None  # the unclipped windows still count


def test_low_signal_is_flagged(stress, leaves):
    tr = simulate_trace(leaves[0], stress, angle_rad=1.55, rng=np.random.default_rng(0))
    res = analyze_trace(tr)
    assert "low_signal" in res.flags


def test_non_saturating_flash_is_flagged(stress, leaves):
    tr = simulate_trace(leaves[0], stress, noise=0.0)
    f = tr.fluorescence.copy()
    idx = np.flatnonzero(tr.phase == 1)
    f[idx] = f[idx[0]] * np.linspace(0.7, 1.0, idx.size)  # still rising at the end of the flash
    res = analyze_trace(replace(tr, fluorescence=f))
    assert "flash_not_saturating:flash1" in res.flags


def test_drift_in_the_dark_is_flagged(stress, leaves):
    tr = simulate_trace(leaves[0], stress, noise=0.0)
    f = tr.fluorescence * np.exp(0.01 * tr.time_s)  # 1 %/s gain drift
    res = analyze_trace(replace(tr, fluorescence=f))
    assert "drift:fo" in res.flags and "drift:f_dark" in res.flags


def test_unknown_protocol_is_an_error():
    tr = Trace(time_s=np.arange(10.0), fluorescence=np.arange(10.0) + 1)
    with pytest.raises(ProtocolError, match="does not say which protocol"):
        analyze_trace(tr)
