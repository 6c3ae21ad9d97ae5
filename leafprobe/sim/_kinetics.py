"""The compiled kinetics of the Kitajima-Butler leaf: the fluorescence yield, the integrator of
the state variables, and :func:`run_history`.

The equations are given in :mod:`leafprobe.sim.leaf_model`, which builds traces on them; this
module sits below both it and :mod:`leafprobe.sim.physiology` (which runs a leaf's light history
with :func:`run_history`), so neither has to import the other to run the model.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = ["fluorescence_yield", "run_history"]

_A_LIGHT_UMOL = 20.0
_A_DARK = 0.1


def fluorescence_yield(c: NDArray | float, n: NDArray | float, d: NDArray | float, k_p: float,
                       k_q: float = 2.0) -> NDArray | float:
    """Fluorescence yield relative to the dark Fm of an undamaged, unquenched leaf.

    Parameters
    ----------
    c : float or ndarray
        Fraction of closed active PSII (QA⁻), 0..1.
    n : float or ndarray
        Regulated NPQ, qE + qZ, Stern-Volmer units (≥ 0).
    d : float or ndarray
        Fraction of photo-inactivated PSII, 0..1 (no photochemistry, quenching k_q·d).
    k_p : float
        Photochemical rate constant of open centres (kF + kD = 1).
    k_q : float
        Quenching strength of inactivated centres.

    Returns
    -------
    float or ndarray
        F / Fm(dark, N = 0, D = 0).

    References
    ----------
    Kitajima M, Butler WL (1975) Biochim Biophys Acta 376:105-115.
    """
    nq = n + k_q * d
    c_eff = d + (1.0 - d) * c
    return (1.0 - c_eff) / (1.0 + nq + k_p) + c_eff / (1.0 + nq)


#: Order of the parameters in the compiled integrator's parameter vector.
_PV = ("k_p", "k_q", "sigma", "k_ab", "pq_pool", "k_ox_max", "tau_a_s", "npq_n", "npq_k_umol", "tau_ph_s",
       "npq_max", "tau_on_s", "k_on_umol", "tau_off_s", "z_max", "z_k_umol", "tau_z_on_s", "tau_z_off_s",
       "k_pi", "tau_repair_s", "repair_k_umol", "k_fr")
_STATE = ("c0", "q0", "a0", "h0", "n0", "z0", "d0")


@nb.njit(cache=True, inline="always")
def _relax(x: float, target: float, rate: float, dt: float) -> float:
    return target + (x - target) * math.exp(-rate * dt)


@nb.njit(cache=True)
def _step(s: NDArray, pv: NDArray, light: float, far_red: float, dt: float) -> None:  # pragma: no cover - compiled
    """Advance the state ``s`` = [C, Q, A, H, N, Z, D] by ``dt`` s at light ``light`` with far-red
    ``far_red`` (0 or 1), in place; ``pv`` holds the parameters in :data:`_PV` order."""
    c, q, a, h, n, z, d = s[0], s[1], s[2], s[3], s[4], s[5], s[6]
    k_p, k_q, sigma, k_ab, pq_pool, k_ox_max, tau_a = pv[0], pv[1], pv[2], pv[3], pv[4], pv[5], pv[6]
    npq_n, npq_k, tau_ph, npq_max, tau_on, k_on, tau_off = pv[7], pv[8], pv[9], pv[10], pv[11], pv[12], pv[13]
    z_max, z_k, tau_z_on, tau_z_off, k_pi, tau_rep, rep_k = pv[14], pv[15], pv[16], pv[17], pv[18], pv[19], pv[20]
    nq = n + z + k_q * d
    exc = sigma * light * k_p / (1.0 + nq + k_p)
    reox = k_ab * (1.0 - q)
    c = _relax(c, exc / (exc + reox) if exc + reox > 0 else 0.0, exc + reox, dt)
    k_ox = k_ox_max * (0.2 + 0.8 * a) + far_red * pv[21]
    fill = k_ab * c * (1.0 - d)
    q = _relax(q, fill / (fill + k_ox), (fill + k_ox) / pq_pool, dt)
    a = _relax(a, 1.0 if light > _A_LIGHT_UMOL else _A_DARK, 1.0 / tau_a, dt)
    hn = light ** npq_n
    h = _relax(h, hn / (npq_k ** npq_n + hn), 1.0 / tau_ph, dt)
    n_target = npq_max * h
    tau = tau_on * k_on / (k_on + light) if n_target > n else tau_off
    n = _relax(n, n_target, 1.0 / tau, dt)
    z_target = z_max * light * light / (z_k * z_k + light * light)
    z = _relax(z, z_target, 1.0 / (tau_z_on if z_target > z else tau_z_off), dt)
    d_rate = k_pi * light + 1.0 / (tau_rep * (1.0 + (light / rep_k) ** 2))
    d = _relax(d, k_pi * light / d_rate, d_rate, dt)
    s[0], s[1], s[2], s[3], s[4], s[5], s[6] = c, q, a, h, n, z, d


@nb.njit(cache=True)
def _integrate(pv: NDArray, s0: NDArray, lights: NDArray, far_red: NDArray, periods: NDArray,
               dt_max: NDArray) -> NDArray:  # pragma: no cover - compiled
    """State after each interval i (light ``lights[i]``, far-red ``far_red[i]``, for
    ``periods[i]`` s, sub-steps of at most ``dt_max[i]``), (n, 7)."""
    s = s0.copy()
    out = np.empty((lights.size, 7))
    for i in range(lights.size):
        steps = max(1, int(math.ceil(periods[i] / dt_max[i] - 1e-9)))
        dt = periods[i] / steps
        for _ in range(steps):
            _step(s, pv, lights[i], far_red[i], dt)
        out[i] = s
    return out


def _vectors(p: dict[str, float]) -> tuple[NDArray, NDArray]:
    return (np.array([float(p[k]) for k in _PV], dtype=np.float64),
            np.array([float(p[k]) for k in _STATE], dtype=np.float64))


def run_history(params: dict[str, float], steps: list[list[float]]) -> dict[str, float]:
    """Simulate a light history from the state in ``params``; return the final state.

    Parameters
    ----------
    params : dict
        Leaf parameters (:data:`leafprobe.sim.physiology.PARAM_DOC`), initial state ``c0`` ...
        ``d0``.
    steps : list of [duration_s, umol]
        Constant-light steps, in order.

    Returns
    -------
    dict
        ``c0``, ``q0``, ``a0``, ``h0``, ``n0``, ``z0``, ``d0`` after the history.
    """
    pv, s = _vectors(params)
    lights, periods = [], []
    for duration, umol in steps:
        t = 0.0
        while t < duration - 1e-9:
            dt = min(1.0 if t < 120.0 else (10.0 if t < 1200.0 else 60.0), duration - t)
            lights.append(float(umol))
            periods.append(dt)
            t += dt
    if lights:
        per = np.asarray(periods)
        s = _integrate(pv, s, np.asarray(lights), np.zeros(per.size), per, per)[-1]
    return {k: float(v) for k, v in zip(_STATE, s)}
