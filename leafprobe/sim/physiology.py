"""Per-leaf physiology for the digital twin: parameters of the Kitajima-Butler leaf model.

:func:`sample_leaf_physiology` draws one leaf's parameters for a physiological state; the plant
generator stores the returned dict (JSON) in the ground truth, and the simulated fluorometer
hands it to :func:`leafprobe.fluorescence.simulate_trace`. The model that reads it is
:mod:`leafprobe.sim.leaf_model` (its docstring gives the equations).

The dict (``"model": "kitajima-butler/1"``)::

    {"state": "dark-acclimated" | "light-stressed",
     "model": "kitajima-butler/1",
     "params": {name: value, ...},            # see PARAM_DOC
     "gradient": {name: [g_u, g_v], ...}}     # within-leaf heterogeneity

Within-leaf heterogeneity: at the leaf-local normalised point (u, v) ∈ [-1, 1]², a
multiplicative parameter is ``p·(1 + g_u·u + g_v·v)`` and an additive one (``d0``, ``n0``,
``npq0``) is ``p + g_u·u + g_v·v`` (clipped to its range); see :func:`params_at`.

States:

``dark-acclimated``  Calvin cycle inactive (``a0`` = 0.1), no NPQ (``n0`` = 0), no
                     photo-inactivation: Fv/Fm = kP/(1 + kP) ≈ 0.80-0.84.
``light-stressed``   30 min of high light just before: Calvin cycle active (``a0`` ≈ 0.9),
                     residual NPQ (``n0`` ≈ 0.6, a sustained part ``npq0`` ≈ 0.15), primed and
                     faster NPQ (lower ``npq_k_umol``, shorter ``tau_on_s``), some
                     photo-inactivated centres (``d0`` ≈ 0.08): Fv/Fm ≈ 0.65-0.72.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["sample_leaf_physiology", "params_at", "STATES", "PARAM_DOC", "MODEL_TAG", "default_params"]

MODEL_TAG = "kitajima-butler/1"
STATES = ("dark-acclimated", "light-stressed")

#: Parameter names, units and meaning.
PARAM_DOC: dict[str, str] = {
    "k_p": "photochemical rate constant of open PSII relative to kF + kD = 1 (Fv/Fm = kP/(1 + kP))",
    "fm_rel": "relative maximal fluorescence (pigment content, leaf optics); scales the counts",
    "sigma": "excitation rate per PSII per unit light, s^-1 per µmol m^-2 s^-1",
    "k_ox_max": "maximal QA- re-oxidation (electron sink) rate, s^-1",
    "a0": "initial Calvin-cycle/PSI activation A in [0, 1]",
    "tau_a_s": "time constant of the activation A, s",
    "n0": "initial NPQ (Stern-Volmer units)",
    "npq0": "NPQ in the dark (sustained part), relaxation target",
    "npq_max": "maximal NPQ at saturating light",
    "npq_k_umol": "half-saturation light of the NPQ target, µmol m^-2 s^-1",
    "npq_n": "Hill exponent of the NPQ target",
    "tau_ph_s": "lag of lumen acidification driving NPQ, s",
    "tau_on_s": "NPQ induction time constant at low light, s (shortened at high light)",
    "k_on_umol": "light at which the induction time constant halves, µmol m^-2 s^-1",
    "tau_off_s": "NPQ relaxation time constant, s",
    "d0": "initial fraction of photo-inactivated PSII (behave as closed)",
    "k_pi": "photo-inactivation rate per unit light, (µmol m^-2 s^-1 · s)^-1",
    "tau_repair_s": "repair time constant of photo-inactivated centres, s",
}

_ADDITIVE = {"d0", "n0", "npq0", "a0"}
_RANGES = {"d0": (0.0, 0.9), "n0": (0.0, 10.0), "npq0": (0.0, 10.0), "a0": (0.0, 1.0)}


def default_params(state: str = "dark-acclimated") -> dict[str, float]:
    """Typical (mean) parameters of a state, without random variation.

    Parameters
    ----------
    state : {"dark-acclimated", "light-stressed"}

    Returns
    -------
    dict of str to float
        One value per :data:`PARAM_DOC` key.
    """
    _check_state(state)
    p = {
        "k_p": 4.88,          # Fv/Fm 0.83
        "fm_rel": 1.0,
        "sigma": 1.2,         # ~2 nm² PSII cross-section at red light (5000 µE ≈ 6000 s⁻¹)
        "k_ox_max": 220.0,    # Ik ~ k_ox / sigma ~ 180 µE, ETRmax per PSII ~ 100-200 e-/s
        "a0": 0.1,
        "tau_a_s": 90.0,
        "n0": 0.0,
        "npq0": 0.0,
        "npq_max": 2.5,
        "npq_k_umol": 600.0,
        "npq_n": 2.0,
        "tau_ph_s": 5.0,
        "tau_on_s": 60.0,
        "k_on_umol": 300.0,
        "tau_off_s": 90.0,
        "d0": 0.0,
        "k_pi": 5e-7,
        "tau_repair_s": 2400.0,
    }
    if state == "light-stressed":
        p.update({
            "a0": 0.9,
            "n0": 0.6,
            "npq0": 0.15,
            "npq_max": 2.8,
            "npq_k_umol": 400.0,
            "tau_on_s": 30.0,
            "d0": 0.08,
            "k_pi": 2e-6,
        })
    return p


def sample_leaf_physiology(state: str, rng: np.random.Generator) -> dict:
    """Draw one leaf's physiology for a state, with leaf-to-leaf and within-leaf variation.

    Parameters
    ----------
    state : {"dark-acclimated", "light-stressed"}
        Physiological state of the leaf at the start of a measurement.
    rng : numpy.random.Generator
        Source of randomness (the only one).

    Returns
    -------
    dict
        JSON-serialisable: ``state``, ``model`` (``"kitajima-butler/1"``), ``params`` (see
        :data:`PARAM_DOC`), ``gradient`` (within-leaf linear gradients per unit of the leaf-local
        coordinates u, v).

    Raises
    ------
    ValueError
        Unknown state.

    Examples
    --------
    >>> import numpy as np
    >>> phys = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    >>> phys["state"], round(phys["params"]["k_p"] / (1 + phys["params"]["k_p"]), 2)
    ('dark-acclimated', 0.83)
    """
    p = default_params(state)

    def jitter(name: str, rel: float, lo: float | None = None, hi: float | None = None) -> None:
        v = p[name] * float(np.exp(rng.normal(0.0, rel)))
        if lo is not None:
            v = max(v, lo)
        if hi is not None:
            v = min(v, hi)
        p[name] = v

    # Leaf-to-leaf variation (log-normal, a few per cent; Fv/Fm of healthy leaves 0.832 ± 0.004).
    jitter("k_p", 0.04)
    jitter("fm_rel", 0.12)
    jitter("sigma", 0.05)
    jitter("k_ox_max", 0.10)
    jitter("npq_max", 0.10)
    jitter("npq_k_umol", 0.10)
    jitter("tau_on_s", 0.10)
    jitter("tau_off_s", 0.10)
    if state == "light-stressed":
        jitter("a0", 0.05, hi=1.0)
        jitter("n0", 0.15)
        jitter("d0", 0.25, hi=0.5)
    # Within-leaf gradients (per unit of u, v): pigment/optics, electron-sink capacity and NPQ
    # capacity vary by ~5-10 % across a leaf; a light-stressed leaf was also unevenly exposed.
    gradient = {
        "fm_rel": _grad(rng, 0.10),
        "k_p": _grad(rng, 0.02),
        "npq_max": _grad(rng, 0.08),
        "k_ox_max": _grad(rng, 0.08),
    }
    if state == "light-stressed":
        gradient["d0"] = _grad(rng, 0.02)
        gradient["a0"] = _grad(rng, 0.06)
    return {
        "state": state,
        "model": MODEL_TAG,
        "params": {k: float(round(v, 6)) for k, v in p.items()},
        "gradient": gradient,
    }


def params_at(physiology: dict, location: tuple[float, float] | None = None) -> dict[str, float]:
    """Model parameters at a point of the leaf.

    Parameters
    ----------
    physiology : dict
        As returned by :func:`sample_leaf_physiology` (``params`` may be partial: missing names
        take the state's defaults).
    location : (float, float), optional
        Leaf-local normalised coordinates (u, v) ∈ [-1, 1]²; None = the leaf centre (0, 0). Points
        outside are clamped to the square (the gradient is not extrapolated).

    Returns
    -------
    dict of str to float

    Raises
    ------
    ValueError
        Unknown state or model, unknown parameter name, non-finite location.
    """
    if not isinstance(physiology, dict):
        raise ValueError(f"physiology must be a dict from sample_leaf_physiology, got {type(physiology).__name__}")
    state = physiology.get("state", "dark-acclimated")
    _check_state(state)
    model = physiology.get("model", MODEL_TAG)
    if model != MODEL_TAG:
        raise ValueError(f"physiology model {model!r} is not {MODEL_TAG!r}")
    p = default_params(state)
    given: dict[str, Any] = physiology.get("params", {})
    unknown = sorted(set(given) - set(p))
    if unknown:
        raise ValueError(f"unknown physiology parameter(s) {unknown}; known: {sorted(p)}")
    p.update({k: float(v) for k, v in given.items()})
    u, v = (0.0, 0.0) if location is None else (float(location[0]), float(location[1]))
    if not (math.isfinite(u) and math.isfinite(v)):
        raise ValueError(f"location (u, v) must be finite numbers, got {location}")
    # A point past the leaf edge (a sensor footprint overlapping it) takes the edge's values: the
    # linear gradient is not extrapolated.
    u, v = min(max(u, -1.0), 1.0), min(max(v, -1.0), 1.0)
    for name, g in (physiology.get("gradient") or {}).items():
        if name not in p:
            raise ValueError(f"unknown gradient parameter {name!r}")
        du = float(g[0]) * u + float(g[1]) * v
        if name in _ADDITIVE:
            lo, hi = _RANGES[name]
            p[name] = min(max(p[name] + du, lo), hi)
        else:
            p[name] = p[name] * max(1.0 + du, 0.05)
    return p


def _grad(rng: np.random.Generator, scale: float) -> list[float]:
    return [float(round(x, 6)) for x in rng.normal(0.0, scale, 2)]


def _check_state(state: str) -> None:
    if state not in STATES:
        raise ValueError(f"unknown physiological state {state!r}; use one of {list(STATES)}")
