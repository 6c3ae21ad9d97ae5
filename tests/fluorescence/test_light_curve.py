"""Light-response models and fits: closed-form identities, recovery of known parameters."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.fluorescence import analyze_trace, fit_light_curve, load_protocol
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.fluorescence._light_curve import eilers_peeters, platt
from leafprobe.sim.leaf_model import simulate_states
from leafprobe.sim.physiology import sample_leaf_physiology

I = np.array([25, 50, 100, 200, 400, 800, 1200, 1600, 2400, 3500, 5000.0])


def test_platt_without_photoinhibition_is_webb():
    ps, alpha = 4.0, 0.02
    assert np.allclose(platt(I, ps, alpha, 0.0), ps * (1 - np.exp(-alpha * I / ps)))


def test_closed_form_derived_parameters():
    ps, alpha, beta = 4.5, 0.02, 1e-3
    fit = fit_light_curve(I, platt(I, ps, alpha, beta))
    s = alpha + beta
    assert fit.pmax == pytest.approx(ps * (alpha / s) * (beta / s) ** (beta / alpha), rel=1e-6)
    assert fit.iopt == pytest.approx(ps / alpha * np.log(s / beta), rel=1e-5)
    # the curve's numerical maximum is Pmax, reached at Iopt
    xx = np.linspace(1, 20000, 200001)
    assert platt(xx, ps, alpha, beta).max() == pytest.approx(fit.pmax, rel=1e-6)
    a, b, c = 1e-5, 0.1, 20.0
    ep = fit_light_curve(I, eilers_peeters(I, a, b, c), model="eilers-peeters")
    assert ep.alpha == pytest.approx(1 / c, rel=1e-4)
    assert ep.pmax == pytest.approx(1 / (b + 2 * np.sqrt(a * c)), rel=1e-4)
    assert ep.iopt == pytest.approx(np.sqrt(c / a), rel=1e-3)
    assert ep.ik == pytest.approx(ep.pmax / ep.alpha, rel=1e-9)


@pytest.mark.parametrize("noise", [0.005, 0.01, 0.02])
@pytest.mark.parametrize("beta", [0.0, 2e-4, 1e-3])
def test_platt_recovers_known_alpha_and_maximum(noise, beta):
    rng = np.random.default_rng(int(noise * 1000) + int(beta * 1e5))
    ps, alpha = 4.5, 0.02
    y = platt(I, ps, alpha, beta)
    true_max = fit_light_curve(I, y).pmax
    for _ in range(5):
        fit = fit_light_curve(I, y + rng.normal(0, noise * y.max(), I.size))
        assert fit.alpha == pytest.approx(alpha, rel=0.10)
        assert fit.pmax == pytest.approx(true_max, rel=0.10)
        assert fit.converged and fit.r2 > 0.93
        assert 0 < fit.se["alpha"] < 0.5 * fit.alpha and 0 < fit.se["pmax"] < 0.2 * fit.pmax


@pytest.mark.parametrize("noise", [0.01, 0.03])
def test_eilers_peeters_recovers_known_alpha_and_maximum(noise):
    rng = np.random.default_rng(7)
    a, b, c = 1e-5, 0.1, 20.0
    y = eilers_peeters(I, a, b, c)
    for _ in range(5):
        fit = fit_light_curve(I, y + rng.normal(0, noise * y.max(), I.size), model="eilers-peeters")
        assert fit.alpha == pytest.approx(1 / c, rel=0.10)
        assert fit.pmax == pytest.approx(1 / (b + 2 * np.sqrt(a * c)), rel=0.10)


def test_standard_errors_match_the_scatter_of_refits():
    rng = np.random.default_rng(3)
    y = platt(I, 4.5, 0.02, 2e-4)
    fits = [fit_light_curve(I, y + rng.normal(0, 0.05, I.size)) for _ in range(30)]
    spread = np.std([f.alpha for f in fits])
    mean_se = np.mean([f.se["alpha"] for f in fits])
    assert 0.5 < mean_se / spread < 2.0


@pytest.mark.parametrize("x, y, message", [
    (I[:3], I[:3], "at least 4 points"),
    (I, -np.ones(I.size), "nowhere positive"),
    (np.r_[0.0, I[1:]], np.ones(I.size), "> 0"),
    (I, np.r_[np.nan, np.ones(I.size - 1)], "finite"),
])
def test_bad_input(x, y, message):
    with pytest.raises(InputDataError, match=message):
        fit_light_curve(x, y)


@pytest.mark.parametrize("seed", [0, 1])
def test_closure_curve_fits_are_robust_to_noise_and_gap(light_curve, seed):
    """The flash-less protocol (a): F̄/Fo - 1 per pulse, a PSII closure and sink-activation
    curve (not ETR), reported as ``fcurve_*``. Fits on noisy traces at several gaps recover the
    fit of the model's own noise-free response: maximum within 10 %, initial slope within 20 %."""
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(seed))
    s = simulate_states(leaf, light_curve)
    fo_yield = s["yield"][s["phase"] == 0][-10:].mean()
    pulses = [k for k, ph in enumerate(light_curve.phases) if ph.kind == "pulse"]
    x = np.array([light_curve.phases[k].actinic_umol for k in pulses])
    y_true = np.array([s["yield"][s["phase"] == k].mean() for k in pulses]) / fo_yield - 1
    ref = fit_light_curve(x, y_true, model="eilers-peeters")
    for noise, gap in [(0.5, 0.001), (1.0, 0.002), (2.0, 0.004)]:
        res = analyze_trace(simulate_trace(leaf, light_curve, noise=noise, gap_m=gap,
                                           rng=np.random.default_rng(seed + 100)))
        assert res.light_curve["kind"] == "closure"
        ep = res.light_curve_fits["eilers-peeters"]
        assert ep.pmax == pytest.approx(ref.pmax, rel=0.10)
        assert ep.alpha == pytest.approx(ref.alpha, rel=0.20)
        assert res.parameters["fcurve_alpha"] == res.light_curve_fits["platt"].alpha
        assert res.parameters["fcurve_ep_max"] == ep.pmax
        assert not any(k.startswith(("lc_", "etr_")) for k in res.parameters)


def test_etr_curve_is_measured_with_a_flash_per_step():
    """light-curve-etr: ΦPSII and ETR = ΦPSII·PAR·0.84·0.5 per step agree with what the model's
    flashes reach; Platt and Eilers-Peeters are fitted on ETR; ETRmax is of the leaf order."""
    proto = load_protocol("light-curve-etr")
    leaf = sample_leaf_physiology("moderate-light", np.random.default_rng(4))
    s = simulate_states(leaf, proto)
    res = analyze_trace(simulate_trace(leaf, proto, rng=np.random.default_rng(5)))
    lc = res.light_curve
    assert lc["kind"] == "etr" and len(lc["steps"]) == 7
    for j, (name, par) in enumerate(zip(lc["steps"], lc["intensity_umol"])):
        ka = proto.phase_index(name)
        fs = s["yield"][s["phase"] == ka][-5:].mean()
        fmp = s["yield"][s["phase"] == ka + 1].max()
        phi = (fmp - fs) / fmp
        assert lc["phi_psii"][j] == pytest.approx(phi, abs=0.02), name
        assert lc["response"][j] == pytest.approx(lc["phi_psii"][j] * par * 0.84 * 0.5, rel=1e-3)
    assert np.all(np.diff(lc["phi_psii"]) < 0)  # ΦPSII falls with light
    p = res.parameters
    assert 60 < p["etr_max"] < 250 and 60 < p["etr_ep_max"] < 250  # µmol e- m-2 s-1, leaf order
    assert 0.15 < p["etr_ep_alpha"] < 0.42  # e- per incident photon: <= 0.84 x 0.5
    assert "stress_ratio" not in p and "fcurve_alpha" not in p


def test_robust_loss_resists_one_bad_step():
    x = np.array([50, 100, 200, 400, 700, 1100, 1600.0])
    y = eilers_peeters(x, 2e-5, 5e-3, 2.5)
    bad = y.copy()
    bad[5] *= 0.5  # one flash that missed the leaf
    clean = fit_light_curve(x, y, model="eilers-peeters").pmax
    robust = fit_light_curve(x, bad, model="eilers-peeters", loss="soft_l1").pmax
    plain = fit_light_curve(x, bad, model="eilers-peeters").pmax
    assert abs(robust / clean - 1) < abs(plain / clean - 1)
    with pytest.raises(InputDataError, match="loss"):
        fit_light_curve(x, y, loss="huber-ish")


def test_no_standard_error_at_a_bound():
    """A saturating curve without decline drives Platt's β to its bound 0: its standard error
    (and that of what depends on it) is not reported, the others are."""
    x = np.array([50, 100, 200, 400, 700, 1100, 1600.0])
    y = platt(x, 120.0, 0.3, 0.0) * (1 + 0.01 * np.array([1, -1, 1, -1, 1, -1, 1]))
    fit = fit_light_curve(x, y)
    assert fit.params["beta"] < 1e-12
    assert np.isnan(fit.se["beta"]) and fit.to_dict()["se"]["beta"] is None
    assert np.isfinite(fit.se["alpha"]) and fit.se["alpha"] > 0


def test_light_curve_etr_fits_one_ambit_run():
    from leafprobe.devices.ambit._segments import MAX_POINTS, MAX_SEGMENTS, encode_protocol

    runs = encode_protocol(load_protocol("light-curve-etr"))
    assert len(runs) == 1 and runs[0].points <= MAX_POINTS and len(runs[0].segments) <= MAX_SEGMENTS
