"""The Kitajima-Butler leaf model (each property tested on the model's own dynamics) and the sensor model."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.fluorescence import load_protocol

from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.fluorescence import formulas as F
from leafprobe.sim.leaf_model import (SensorModel, fluorescence_yield, run_history, simulate_states,
                                      true_parameters)
from leafprobe.sim.physiology import default_params, sample_leaf_physiology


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


def test_inactivated_centres_quench_fm_and_fv_fm():
    """Photo-inactivated centres are quenchers, not closed centres: Fm falls with D, by exactly
    qI = Fm/Fm'' - 1 = k_Q·D, and Fv/Fm = (1 - D)·kP/(1 + k_Q·D + kP)."""
    kp, kq = 4.88, 2.0
    fm0 = fluorescence_yield(1.0, 0.0, 0.0, kp, kq)
    last_fm = fm0
    for d in (0.05, 0.1, 0.2, 0.3):
        fo, fm = fluorescence_yield(0.0, 0.0, d, kp, kq), fluorescence_yield(1.0, 0.0, d, kp, kq)
        assert fm < last_fm
        last_fm = fm
        assert fm0 / fm - 1 == pytest.approx(kq * d)
        assert F.fv_fm(fo, fm) == pytest.approx((1 - d) * kp / (1 + kq * d + kp))
        # a "closed" model (D behaves as QA-) would keep Fm at 1: this one does not
        assert fm < 0.95 * fm0 or d < 0.1


def _fv_fm_measured(leaf, protocol):
    tr = simulate_trace(leaf, protocol, noise=0.0)
    return tr.fluorescence[tr.phase == 1].max(), tr


def test_fm_falls_with_photoinhibition_made_by_the_model():
    """Longer high light, more D (simulated), lower measured Fm and Fv/Fm on the same leaf."""
    stress = load_protocol("stress")
    base = default_params("dark-acclimated")
    fms, ds = [], []
    for minutes in (0, 30, 90, 180):
        p = dict(base)
        p.update(run_history(p, [[minutes * 60.0, 1500.0], [1800.0, 0.0]] if minutes else [[1800.0, 0.0]]))
        leaf = {"state": "dark-acclimated", "params": p}
        fm, tr = _fv_fm_measured(leaf, stress)
        fms.append(fm)
        ds.append(p["d0"])
    assert np.all(np.diff(ds) > 0) and np.all(np.diff(fms) < 0), (ds, fms)
    assert fms[-1] < 0.85 * fms[0]


def test_high_light_rate_is_of_the_published_order():
    """30 min at 1500 µE then the qE/qZ relax: Fv/Fm 0.6-0.75 (measured values), not 0.3; the
    stress protocol itself adds almost no damage."""
    p = default_params("high-light")
    p.update(run_history(p, [[1800.0, 1500.0]]))
    relaxed = (1 - p["d0"]) * p["k_p"] / (1 + p["k_q"] * p["d0"] + p["k_p"])
    assert 0.6 < relaxed < 0.75, relaxed
    s = simulate_states({"state": "high-light", "params": p}, load_protocol("stress"))
    assert s["D"].max() - s["D"][0] < 0.005


def test_qi_appears_after_high_light_and_relaxes_slowly():
    p = default_params("high-light")
    p.update(run_history(p, [[1800.0, 1300.0]]))
    qe0, qi0 = p["n0"], p["k_q"] * p["d0"]
    assert qe0 > 1.0 and qi0 > 0.2
    after = dict(p)
    after.update(run_history(after, [[600.0, 0.0]]))
    assert after["n0"] < 0.05 * qe0  # qE relaxes within minutes
    assert after["k_q"] * after["d0"] > 0.7 * qi0  # qI does not
    later = dict(p)
    later.update(run_history(later, [[4 * 3600.0, 30.0]]))
    assert later["k_q"] * later["d0"] < 0.2 * qi0  # ... but it does over hours (repair)


def test_flash_has_an_ip_rise():
    """From the dark the plastoquinone pool is oxidised: the first 10 ms sample of a 5000 µE flash
    sits below the peak, which comes 0.1-0.5 s later (the I-P phase)."""
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    s = simulate_states(leaf, stress)
    y, t, q = s["yield"][s["phase"] == 1], s["time_s"][s["phase"] == 1], s["Q"][s["phase"] == 1]
    k = int(np.argmax(y))
    assert y[0] < 0.93 * y[k]
    assert 0.1 < t[k] - t[0] < 0.5
    assert q[0] < 0.5 < q[k]  # the pool fills during the rise
    assert y[-1] > 0.9 * y[k]  # and F stays near P for the rest of the flash


def test_dynamics_on_the_stress_protocol():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    s = simulate_states(leaf, stress)
    ph = s["phase"]
    assert np.all((s["C"] >= 0) & (s["C"] <= 1)) and np.all(s["N"] >= 0)
    assert s["C"][ph == 0].max() < 0.01  # open in the dark
    assert s["C"][ph == 1][-1] > 0.95  # closed by the end of the 5000 µE flash
    assert s["N"][ph == 1].max() < 0.1  # a 1-s flash barely builds NPQ (lag of lumen acidification)
    n_act = s["N"][ph == 2]
    assert n_act[-1] > 0.3 and np.all(np.diff(n_act) >= -1e-12)  # NPQ builds at 400 µE...
    assert s["N"][ph == 4][-1] < s["N"][ph == 4][0]  # ...and relaxes in the dark
    assert s["A"][ph == 2][-1] > s["A"][ph == 2][0]  # Calvin cycle activates in the light
    y = s["yield"][ph == 2]
    assert y[0] > y[-1]  # Kautsky decline at moderate light
    truth = true_parameters(leaf, stress)
    assert truth["fv_fm"] == pytest.approx(leaf["params"]["k_p"] / (1 + leaf["params"]["k_p"]), abs=2e-3)


def test_ambient_light_reaches_the_leaf_and_the_ambient_channel():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    dark = simulate_trace(leaf, stress, noise=0.0)
    lit = simulate_trace(leaf, stress, noise=0.0, ambient_umol=150.0)
    fo = lambda tr: tr.fluorescence[tr.phase == 0][-20:].mean()  # noqa: E731
    assert fo(lit) > 1.1 * fo(dark)  # the "dark" phase is not dark
    assert np.all(dark.extra["ambient_par_umol"] == 0)
    assert lit.extra["ambient_par_umol"].mean() == pytest.approx(150.0, rel=0.01)
    assert lit.extra["ambient_sun_vis"].mean() > dark.extra["ambient_sun_vis"].mean() + 500
    with pytest.raises(ValueError, match="ambient_umol"):
        simulate_trace(leaf, stress, ambient_umol=-1.0)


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
    clipped = simulate_trace(leaf, stress, gap_m=0.0, sensor=hot, noise=0.0)
    assert clipped.fluorescence.max() == 65535
    with pytest.raises(ValueError, match="noise"):
        simulate_trace(leaf, stress, noise=-1)


def test_within_leaf_heterogeneity_changes_the_signal():
    stress = load_protocol("stress")
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    a = simulate_trace(leaf, stress, location=(-1.0, -1.0), noise=0.0)
    b = simulate_trace(leaf, stress, location=(1.0, 1.0), noise=0.0)
    assert abs(a.fluorescence.max() / b.fluorescence.max() - 1) > 0.01
