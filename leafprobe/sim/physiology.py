"""Per-leaf physiology for the digital twin: leaf parameters plus a state made by a light history.

A leaf's state is not a preset: :func:`sample_leaf_physiology` draws the leaf's parameters
(leaf-to-leaf variation) and then *simulates its light history* with the leaf model itself
(:func:`leafprobe.sim.leaf_model.run_history`, the same equations that produce the traces,
compiled in :mod:`leafprobe.sim._kinetics`). The
state variables at the end of the history are the leaf's state when the sensor starts a
protocol. The model is :mod:`leafprobe.sim.leaf_model` (its docstring gives the equations).

The dict (``"model": "kitajima-butler/2"``, JSON, stored in ``ground_truth/leaves.json``)::

    {"state": "<history name>",                  # kept for existing callers: = history name
     "history": {"name": ..., "steps": [[duration_s, umol], ...], "description": ...},
     "model": "kitajima-butler/2",
     "params": {name: value, ...},               # see PARAM_DOC; the initial state c0 ... d0
                                                 # is the end of the history
     "gradient": {name: [g_u, g_v], ...},        # within-leaf heterogeneity
     "qE": ..., "qZ": ..., "qI": ..., "D": ..., "FvFm": ..., "FvFm_now": ...}

Ground truth at the end of the history (the start of a measurement): ``qE`` fast ΔpH/PsbS
quenching (Stern-Volmer units), ``qZ`` slow zeaxanthin-type quenching, ``qI`` = k_Q·D the
photoinhibitory quenching by inactivated centres (= Fm/Fm'' - 1 once qE and qZ have relaxed),
``D`` the fraction of photo-inactivated PSII, ``FvFm`` the Fv/Fm the leaf would show after qE and
qZ relax (photoinhibition only: what a long dark adaptation measures) and ``FvFm_now`` the Fv/Fm
of the leaf as it is (perfect saturation, no dark adaptation).

Histories (:data:`HISTORIES`; durations s, light µmol m⁻² s⁻¹, from a fully relaxed leaf):

``dark-acclimated``      2 h growth light (250), then 8 h dark (overnight);
``moderate-light``       2 h at 250, then 30 min at 400 (a sunny greenhouse bench);
``high-light``           2 h at 250, then 30 min at 1000-1500 (drawn per leaf): the paper's
                         treatment;
``high-light-recovery``  the high-light history, then 60 min at 30 (recovery in dim light);
``shade``                2 h at 60, with shade-leaf parameters (lower electron-sink and NPQ
                         capacity).

``"light-stressed"`` (the first version's preset) is accepted as an alias of ``high-light``.

Within-leaf heterogeneity: at the leaf-local normalised point (u, v) ∈ [-1, 1]², a
multiplicative parameter is ``p·(1 + g_u·u + g_v·v)`` and an additive one (the state variables
``a0``, ``n0``, ``z0``, ``d0``) is ``p + g_u·u + g_v·v`` (clipped to its range); see
:func:`params_at`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from leafprobe.sim._kinetics import run_history

__all__ = [
    "sample_leaf_physiology",
    "params_at",
    "STATES",
    "HISTORIES",
    "PARAM_DOC",
    "MODEL_TAG",
    "default_params",
    "history_steps",
    "truth_of_state",
]

MODEL_TAG = "kitajima-butler/2"

#: Light histories: name -> (description, steps as (duration_s, umol) with None = drawn per leaf).
HISTORIES: dict[str, tuple[str, tuple[tuple[float, float | None], ...]]] = {
    "dark-acclimated": ("2 h at 250 µE, then 8 h dark (overnight)", ((7200.0, 250.0), (28800.0, 0.0))),
    "moderate-light": ("2 h at 250 µE, then 30 min at 400 µE", ((7200.0, 250.0), (1800.0, 400.0))),
    "high-light": ("2 h at 250 µE, then 30 min at 1000-1500 µE", ((7200.0, 250.0), (1800.0, None))),
    "high-light-recovery": ("the high-light history, then 60 min at 30 µE",
                            ((7200.0, 250.0), (1800.0, None), (3600.0, 30.0))),
    "shade": ("2 h at 60 µE, shade-leaf parameters", ((7200.0, 60.0),)),
}
#: Names of the histories (the ``state`` values a twin leaf can have).
STATES = tuple(HISTORIES)
_ALIASES = {"light-stressed": "high-light"}
#: High-light intensity range of the paper's treatment, µmol m⁻² s⁻¹.
HIGH_LIGHT_UMOL = (1000.0, 1500.0)

#: Parameter names, units and meaning.
PARAM_DOC: dict[str, str] = {
    "k_p": "photochemical rate constant of open PSII relative to kF + kD = 1 (Fv/Fm = kP/(1 + kP))",
    "fm_rel": "relative maximal fluorescence (pigment content, leaf optics); scales the counts",
    "sigma": "effective absorption cross-section: PSII excitations per second per µmol m^-2 s^-1",
    "k_ab": "QA- re-oxidation rate by the oxidised plastoquinone pool, s^-1",
    "pq_pool": "plastoquinone pool size, electrons per PSII",
    "k_ox_max": "maximal plastoquinol oxidation (electron sink) rate, electrons s^-1 per PSII",
    "tau_a_s": "time constant of the Calvin-cycle/PSI activation A, s",
    "npq_max": "maximal fast NPQ (qE) at saturating light",
    "npq_k_umol": "half-saturation light of the qE target, µmol m^-2 s^-1",
    "npq_n": "Hill exponent of the qE target",
    "tau_ph_s": "lag of lumen acidification driving qE, s",
    "tau_on_s": "qE induction time constant at low light, s (shortened at high light)",
    "k_on_umol": "light at which the qE induction time constant halves, µmol m^-2 s^-1",
    "tau_off_s": "qE relaxation time constant, s",
    "z_max": "maximal slow (zeaxanthin-type) NPQ, qZ",
    "z_k_umol": "half-saturation light of the qZ target, µmol m^-2 s^-1",
    "tau_z_on_s": "qZ induction time constant, s",
    "tau_z_off_s": "qZ relaxation time constant, s",
    "k_pi": "photo-inactivation rate per unit light, (µmol m^-2 s^-1 · s)^-1",
    "tau_repair_s": "repair time constant of photo-inactivated centres in low light, s",
    "repair_k_umol": "light that doubles the repair time constant (x (1 + (I/K)^2)), µmol m^-2 s^-1",
    "k_q": "quenching strength of inactivated centres (qI = k_q·D), relative to kF + kD",
    "k_fr": "plastoquinol oxidation added by far-red light (PSI excitation), electrons s^-1 per PSII",
    "c0": "initial fraction of closed active PSII (QA-)",
    "q0": "initial reduced fraction of the plastoquinone pool",
    "a0": "initial Calvin-cycle/PSI activation A in [0, 1]",
    "h0": "initial lumen acidification H in [0, 1]",
    "n0": "initial qE (Stern-Volmer units)",
    "z0": "initial qZ (Stern-Volmer units)",
    "d0": "initial fraction of photo-inactivated PSII",
}

_STATE_VARS = ("c0", "q0", "a0", "h0", "n0", "z0", "d0")
_ADDITIVE = {"d0", "n0", "z0", "a0"}
_RANGES = {"d0": (0.0, 0.9), "n0": (0.0, 10.0), "z0": (0.0, 10.0), "a0": (0.0, 1.0)}


def default_params(state: str = "dark-acclimated") -> dict[str, float]:
    """Typical (mean) leaf parameters, with a fully relaxed initial state (no history applied).

    Parameters
    ----------
    state : str
        A history name (:data:`STATES`); ``shade`` gives shade-leaf parameters, every other
        history the same sun-leaf parameters.

    Returns
    -------
    dict of str to float
        One value per :data:`PARAM_DOC` key.

    Notes
    -----
    ``sigma`` (0.42 s⁻¹ per µmol m⁻² s⁻¹, ≈ 0.7 nm²): leaf absorptance 0.84 (0.838 ± 0.006 over 37
    C3 species, Björkman & Demmig 1987, Planta 170:489) times the PSII share 0.5, divided by a
    leaf PSII content of the order of 1 µmol m⁻² (1-2 µmol m⁻² in sun and shade leaves, Chow &
    Anderson 1987, Aust J Plant Physiol 14:1): the same factors as the leaf ETR formula, so that
    ETR per PSII = σ·I·ΦPSII. Its order of magnitude agrees with the O-J rise light calibration on
    leaves (Lahlou et al. 2024, Adv Sci 11:2304420; 0.5 s⁻¹ per µE at 630 nm in
    ``../shared/reference/fluorescence.md`` §4).
    ``k_pi`` 8e-8 per µmol m⁻²: PSII photo-inactivation is proportional to photon dose, 1/e after
    about 12 mol m⁻² without repair (Tyystjärvi & Aro 1996, PNAS 93:2213; Park, Chow & Anderson
    1995, Planta 196:401). Repair (τ 30 min in low light) is slowed by strong light
    (Nishiyama, Allakhverdiev & Murata 2006, BBA 1757:742): τ·(1 + (I/1000)²). Then 30 min at
    1000-1500 µmol m⁻² s⁻¹ leaves D ≈ 0.13-0.19 and a relaxed Fv/Fm ≈ 0.63-0.70, inside the
    measured 0.6-0.75; 30 min at 400 leaves D ≈ 0.05; the 147-s stress protocol adds < 0.003.
    """
    p = {
        "k_p": 4.88,          # Fv/Fm 0.83
        "fm_rel": 1.0,
        "sigma": 0.42,
        "k_ab": 400.0,        # QA- -> PQ with PQ exchange at the QB site, ~2.5 ms
        "pq_pool": 12.0,      # ~6 PQ per PSII, 2 electrons each
        "k_ox_max": 150.0,    # leaf ETRmax ~150 µmol e- m^-2 s^-1 at 1 µmol PSII m^-2
        "tau_a_s": 90.0,
        "npq_max": 2.2,
        "npq_k_umol": 700.0,
        "npq_n": 2.0,
        "tau_ph_s": 5.0,
        "tau_on_s": 60.0,
        "k_on_umol": 300.0,
        "tau_off_s": 60.0,
        "z_max": 0.6,
        "z_k_umol": 800.0,
        "tau_z_on_s": 600.0,
        "tau_z_off_s": 1500.0,
        "k_pi": 8e-8,
        "tau_repair_s": 1800.0,
        "repair_k_umol": 1000.0,
        "k_q": 2.0,
        "k_fr": 300.0,
        "c0": 0.0, "q0": 0.0, "a0": 0.1, "h0": 0.0, "n0": 0.0, "z0": 0.0, "d0": 0.0,
    }
    name = _ALIASES.get(state, state)
    _check_state(name)
    if name == "shade":
        p.update({"k_ox_max": 90.0, "npq_max": 1.6, "z_max": 0.4})
    return p


def history_steps(name: str, rng: np.random.Generator | None = None) -> list[list[float]]:
    """The light steps of a history, ``[[duration_s, umol], ...]``; a high-light intensity is
    drawn uniformly in 1000-1500 µmol m⁻² s⁻¹ (its mean 1250 without ``rng``).

    Parameters
    ----------
    name : str
        A history of :data:`HISTORIES`.
    rng : numpy.random.Generator, optional
        Draws the high-light intensity (default: its lowest value).
    """
    name = _ALIASES.get(name, name)
    _check_state(name)
    hl = float(rng.uniform(*HIGH_LIGHT_UMOL)) if rng is not None else float(np.mean(HIGH_LIGHT_UMOL))
    return [[float(d), round(hl, 1) if u is None else float(u)] for d, u in HISTORIES[name][1]]


def truth_of_state(p: dict[str, float]) -> dict[str, float]:
    """Quenching and Fv/Fm of a leaf in the state ``p`` (its ``n0``, ``z0``, ``d0``).

    Parameters
    ----------
    p : dict of str to float
        Leaf parameters with the state ``n0``, ``z0``, ``d0``.

    Returns
    -------
    dict
        ``qE``, ``qZ``, ``qI`` (= k_q·D), ``D``, ``FvFm`` (after qE and qZ relax:
        (1 - D)·kP/(1 + k_q·D + kP)) and ``FvFm_now`` ((1 - D)·kP/(1 + qE + qZ + k_q·D + kP)).
    """
    kp, d = p["k_p"], p["d0"]
    qi = p["k_q"] * d
    return {
        "qE": p["n0"], "qZ": p["z0"], "qI": qi, "D": d,
        "FvFm": (1.0 - d) * kp / (1.0 + qi + kp),
        "FvFm_now": (1.0 - d) * kp / (1.0 + p["n0"] + p["z0"] + qi + kp),
    }


def sample_leaf_physiology(state: str, rng: np.random.Generator) -> dict:
    """Draw one leaf's parameters and simulate its light history.

    Parameters
    ----------
    state : str
        History name (:data:`STATES`, or the alias ``"light-stressed"`` = ``"high-light"``).
    rng : numpy.random.Generator
        Source of randomness (the only one).

    Returns
    -------
    dict
        JSON-serialisable; see the module docstring.

    Raises
    ------
    ValueError
        Unknown history.

    Examples
    --------
    >>> import numpy as np
    >>> phys = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    >>> phys["state"], 0.80 < phys["FvFm"] < 0.85
    ('dark-acclimated', True)
    """
    name = _ALIASES.get(state, state)
    p = default_params(name)

    def jitter(key: str, rel: float) -> None:
        p[key] = p[key] * float(np.exp(rng.normal(0.0, rel)))

    # Leaf-to-leaf variation (log-normal, a few per cent; Fv/Fm of healthy leaves 0.832 ± 0.004).
    jitter("k_p", 0.04)
    jitter("fm_rel", 0.12)
    jitter("sigma", 0.05)
    jitter("k_ox_max", 0.10)
    jitter("npq_max", 0.10)
    jitter("npq_k_umol", 0.10)
    jitter("tau_on_s", 0.10)
    jitter("tau_off_s", 0.10)
    jitter("z_max", 0.15)
    jitter("k_pi", 0.10)
    jitter("tau_repair_s", 0.10)
    steps = history_steps(name, rng)
    p.update(run_history(p, steps))
    # Within-leaf gradients (per unit of u, v): pigment/optics, electron-sink capacity and NPQ
    # capacity vary by ~5-10 % across a leaf; a leaf that saw high light was unevenly exposed.
    gradient = {
        "fm_rel": _grad(rng, 0.10),
        "k_p": _grad(rng, 0.02),
        "npq_max": _grad(rng, 0.08),
        "k_ox_max": _grad(rng, 0.08),
    }
    if p["d0"] > 0.02:
        gradient["d0"] = _grad(rng, 0.1 * p["d0"])
    params = {k: float(round(v, 6)) for k, v in p.items()}
    truth = {k: float(round(v, 5)) for k, v in truth_of_state(params).items()}
    return {
        "state": name,
        "history": {"name": name, "steps": steps, "description": HISTORIES[name][0]},
        "model": MODEL_TAG,
        "params": params,
        "gradient": gradient,
        **truth,
    }


def params_at(physiology: dict, location: tuple[float, float] | None = None) -> dict[str, float]:
    """Model parameters (with the initial state) at a point of the leaf.

    Parameters
    ----------
    physiology : dict
        As returned by :func:`sample_leaf_physiology` (``params`` may be partial: missing names
        take the defaults of the state's leaf type with a relaxed initial state).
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
    if state not in HISTORIES:
        raise ValueError(f"unknown light history {state!r}; use one of {list(STATES)}")
