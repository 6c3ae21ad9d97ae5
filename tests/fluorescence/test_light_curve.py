"""Light-response models and fits: closed-form identities, recovery of known parameters."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.fluorescence import analyze_trace, fit_light_curve, simulate_trace
from leafprobe.fluorescence._light_curve import eilers_peeters, platt
from leafprobe.sim.leaf_model import simulate_states
from leafprobe.sim.physiology import params_at, sample_leaf_physiology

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
def test_simulated_light_curve_recovers_the_leaf_model_alpha_and_maximum(light_curve, seed):
    """Dark-acclimated leaf, protocol (a): in the Kitajima-Butler model with N = D = 0 the pulse
    response F̄/Fo - 1 = kP·C with C = σIq/(σIq + k_ox), q = kP/(1 + kP): initial slope
    α = kP·σ·q/k_ox (k_ox of the dark-acclimated activation). The maximum is the model's own
    noise-free maximum over the pulses. Eilers-Peeters (hyperbolic) recovers both within 10 %
    at every noise level and gap; Platt's maximum too."""
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(seed))
    p = params_at(leaf)
    q = p["k_p"] / (1 + p["k_p"])
    alpha_true = p["k_p"] * p["sigma"] * q / (p["k_ox_max"] * (0.2 + 0.8 * p["a0"]))
    s = simulate_states(leaf, light_curve)
    fo_yield = s["yield"][s["phase"] == 0][-10:].mean()
    pulses = [k for k, ph in enumerate(light_curve.phases) if ph.kind == "pulse"]
    max_true = max(s["yield"][s["phase"] == k].mean() for k in pulses) / fo_yield - 1
    for noise, gap in [(0.5, 0.001), (1.0, 0.002), (2.0, 0.004)]:
        res = analyze_trace(simulate_trace(leaf, light_curve, noise=noise, gap_m=gap,
                                           rng=np.random.default_rng(seed + 100)))
        ep = res.light_curve_fits["eilers-peeters"]
        assert ep.alpha == pytest.approx(alpha_true, rel=0.10)
        assert ep.pmax == pytest.approx(max_true, rel=0.10)
        assert res.light_curve_fits["platt"].pmax == pytest.approx(max_true, rel=0.10)
        assert res.light_curve["best"] == "eilers-peeters"
        assert res.parameters["lc_alpha"] == res.light_curve_fits["platt"].alpha
