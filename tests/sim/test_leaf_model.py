"""The Kitajima-Butler leaf model and the sensor model."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.fluorescence import load_protocol, simulate_trace
from leafprobe.fluorescence import formulas as F
from leafprobe.sim.leaf_model import SensorModel, fluorescence_yield, simulate_states, true_parameters
from leafprobe.sim.physiology import sample_leaf_physiology


def test_kitajima_butler_identities():
    for kp in (3.0, 4.88, 6.0):
        fo, fm = fluorescence_yield(0.0, 0.0, 0.0, kp), fluorescence_yield(1.0, 0.0, 0.0, kp)
        assert fm == pytest.approx(1.0)
        assert F.fv_fm(fo, fm) == pytest.approx(kp / (1 + kp))
        for n in (0.3, 1.0, 2.5):
            fmp, fop = fluorescence_yield(1.0, n, 0.0, kp), fluorescence_yield(0.0, n, 0.0, kp)
            assert F.npq(fm, fmp) == pytest.approx(n)
            assert F.fo_prime_calculated(fo, fm, fmp) == pytest.approx(fop)
            for c in (0.2, 0.7):
                fs = fluorescence_yield(c, n, 0.0, kp)
                assert F.phi_psii(fs, fmp) == pytest.approx((1 - c) * kp / (1 + n + kp))
                assert F.qp(fs, fmp, fop) == pytest.approx(1 - c)
    assert F.fv_fm(1 / 5.88, 1.0) == pytest.approx(0.83, abs=0.001)
    # photo-inactivated centres lower Fv/Fm by the factor (1 - D)
    fo, fm = fluorescence_yield(0.0, 0.0, 0.2, 4.88), fluorescence_yield(1.0, 0.0, 0.2, 4.88)
    assert F.fv_fm(fo, fm) == pytest.approx(0.8 * 4.88 / 5.88)


def test_dynamics_on_the_stress_protocol():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    s = simulate_states(leaf, stress)
    ph = s["phase"]
    assert np.all((s["C"] >= 0) & (s["C"] <= 1)) and np.all(s["N"] >= 0)
    assert s["C"][ph == 0].max() < 0.01  # open in the dark
    assert s["C"][ph == 1].min() > 0.95  # closed by the 5000 µE flash
    assert s["N"][ph == 1].max() < 0.1  # a 1-s flash barely builds NPQ (lag of lumen acidification)
    n_act = s["N"][ph == 2]
    assert n_act[-1] > 0.3 and np.all(np.diff(n_act) >= -1e-12)  # NPQ builds at 400 µE...
    assert s["N"][ph == 4][-1] < s["N"][ph == 4][0]  # ...and relaxes in the dark
    assert s["A"][ph == 2][-1] > s["A"][ph == 2][0]  # Calvin cycle activates in the light
    y = s["yield"][ph == 2]
    assert y[0] > y[-1]  # Kautsky decline at moderate light
    truth = true_parameters(leaf, stress)
    assert truth["fv_fm"] == pytest.approx(leaf["params"]["k_p"] / (1 + leaf["params"]["k_p"]), abs=1e-3)


def test_light_curve_rises_saturates_then_declines():
    lc = load_protocol("light-curve")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    s = simulate_states(leaf, lc)
    means = [s["yield"][s["phase"] == k].mean() for k, p in enumerate(lc.phases) if p.kind == "pulse"]
    k_max = int(np.argmax(means))
    assert 0 < k_max < len(means) - 1
    assert np.all(np.diff(means[: k_max + 1]) > 0) and means[-1] < means[k_max]


def test_sensor_coupling_gap_and_angle():
    s = SensorModel()
    assert s.coupling(0.0) == 1.0
    gaps = np.linspace(0, 0.005, 11)
    g = [s.coupling(d) for d in gaps]
    assert np.all(np.diff(g) < 0) and s.coupling(s.d0_m) == pytest.approx(0.5)
    assert s.coupling(0.002, np.radians(60)) == pytest.approx(s.coupling(0.002) * 0.25)
    assert s.coupling(0.002, np.radians(95)) == 0.0
    with pytest.raises(ValueError, match="gap_m"):
        s.coupling(-0.001)


def test_trace_counts_timing_noise_and_clipping():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    tr = simulate_trace(leaf, stress, rng=np.random.default_rng(1))
    assert np.allclose(np.diff(tr.time_s[tr.phase == 0]), 0.854 / 10)
    assert np.allclose(np.diff(tr.time_s[tr.phase == 1]), 0.854 / 100)
    assert np.all(tr.fluorescence == np.round(tr.fluorescence)) and tr.fluorescence.max() <= 65535
    # deterministic with a seed, noise-free with noise=0
    again = simulate_trace(leaf, stress, rng=np.random.default_rng(1))
    assert np.array_equal(tr.fluorescence, again.fluorescence)
    clean = simulate_trace(leaf, stress, noise=0.0)
    fo_clean = clean.fluorescence[clean.phase == 0]
    assert fo_clean.std() < 2.0
    fo_noisy = tr.fluorescence[tr.phase == 0]
    assert 0.005 < fo_noisy.std() / fo_noisy.mean() < 0.05
    near = simulate_trace(leaf, stress, gap_m=0.0, noise=0.0)
    far = simulate_trace(leaf, stress, gap_m=0.005, noise=0.0)
    assert far.fluorescence.max() < 0.3 * near.fluorescence.max()
    hot = SensorModel(gain_counts=2e5)
    from leafprobe.sim.leaf_model import simulate_leaf_trace

    clipped = simulate_leaf_trace(leaf, stress, gap_m=0.0, sensor=hot, noise=0.0)
    assert clipped.fluorescence.max() == 65535
    with pytest.raises(ValueError, match="noise"):
        simulate_trace(leaf, stress, noise=-1)


def test_within_leaf_heterogeneity_changes_the_signal():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    a = simulate_trace(leaf, stress, location=(-1.0, -1.0), noise=0.0)
    b = simulate_trace(leaf, stress, location=(1.0, 1.0), noise=0.0)
    assert abs(a.fluorescence.max() / b.fluorescence.max() - 1) > 0.01
