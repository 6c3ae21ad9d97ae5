"""Simulated leaf and fluorometer: the Kitajima-Butler leaf model and a sensor model.

Leaf (reference fluorescence.md §10; parameters in :mod:`leafprobe.sim.physiology`). Rate
constants are normalised so that kF + kD = 1. State variables: C (fraction of closed PSII, QA⁻),
N (NPQ, Stern-Volmer units), H (lumen acidification driving NPQ, 0..1), A (Calvin/PSI
activation, 0..1), D (photo-inactivated PSII, behave closed). With C_eff = D + (1 - D)·C the
fluorescence yield is

    F(C, N) = [(1 - C_eff)/(1 + N + kP) + C_eff/(1 + N)]        (× fm_rel in counts)

so that Fo = 1/(1 + kP), Fm = 1 (N = 0): Fv/Fm = kP/(1 + kP); Fm' = 1/(1 + N): NPQ = N; Fo' =
1/(1 + N + kP) (Oxborough-Baker identically). Dynamics under actinic light I (µmol m⁻² s⁻¹)
plus the measuring light:

    dC/dt = σ·I·(1 - C)·kP/(1 + N + kP) - k_ox·C,   k_ox = k_ox_max·(0.2 + 0.8·A)
    dA/dt = (A* - A)/τ_A,                           A* = 1 if I > 20 else 0.1
    dH/dt = (h(I) - H)/τ_pH,                        h(I) = Iⁿ/(Kⁿ + Iⁿ)
    dN/dt = (N* - N)/τ,  N* = NPQ0 + (NPQmax - NPQ0)·H,
                         τ = τ_on·K_on/(K_on + I) if N* > N else τ_off
    dD/dt = k_pi·I·(1 - D) - D/τ_repair

Each equation is linear in its own variable with the others frozen over a sub-step, so it is
advanced by the exact exponential step (stable at any step, also in a 5000 µE flash where the
closure rate is ~5000 s⁻¹). H adds the few-second lag of qE induction, so that a 1-s flash
barely builds NPQ.

Sensor (the Ambit's modulated measuring light reads the yield, not the actinic light):

    counts = G·g(d)·a(θ)·fm_rel·F·(1 + drift·t) + leak·I + noise,  clipped to [0, 65535], integers
    g(d) = 1/(1 + (d/d0)²)   (gap d between aperture and leaf, 0-5 mm; d0 = 2.5 mm)
    a(θ) = cos²θ             (angle θ between the sensor axis and the leaf normal; 0 past 90°)
    noise: N(0, σ²), σ² = read² + shot·S + (rel·S)²   (S = expected signal), all × ``noise``

Samples follow the device timing: a phase of nominal rate f is sampled every tick_factor/f s
(tick_factor 0.854); each sample reads the yield at the end of its tick.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from leafprobe.fluorescence._protocols import DEFAULT_TICK_FACTOR, FluorescenceProtocol
from leafprobe.fluorescence._trace import SATURATION_COUNTS, Trace
from leafprobe.sim.physiology import params_at

logger = logging.getLogger(__name__)

__all__ = [
    "fluorescence_yield",
    "simulate_states",
    "true_parameters",
    "SensorModel",
    "simulate_leaf_trace",
]

_A_LIGHT_UMOL = 20.0
_A_DARK = 0.1


def fluorescence_yield(c: NDArray | float, n: NDArray | float, d: NDArray | float, k_p: float) -> NDArray | float:
    """Kitajima-Butler fluorescence yield relative to the dark Fm.

    Parameters
    ----------
    c : float or ndarray
        Fraction of closed PSII (QA⁻), 0..1.
    n : float or ndarray
        NPQ, Stern-Volmer units (≥ 0).
    d : float or ndarray
        Fraction of photo-inactivated PSII, 0..1.
    k_p : float
        Photochemical rate constant of open centres (kF + kD = 1).

    Returns
    -------
    float or ndarray
        F / Fm(dark, N = 0).

    References
    ----------
    Kitajima M, Butler WL (1975) Biochim Biophys Acta 376:105-115.
    """
    c_eff = d + (1.0 - d) * c
    return (1.0 - c_eff) / (1.0 + n + k_p) + c_eff / (1.0 + n)


def _relax(x: float, target: float, rate: float, dt: float) -> float:
    return target + (x - target) * math.exp(-rate * dt)


def simulate_states(physiology: dict, protocol: FluorescenceProtocol, *,
                    location: tuple[float, float] | None = None,
                    tick_factor: float = DEFAULT_TICK_FACTOR,
                    measuring_umol: float = 0.1) -> dict[str, NDArray]:
    """Integrate the leaf model over a protocol, noise-free.

    Parameters
    ----------
    physiology : dict
        From :func:`leafprobe.sim.physiology.sample_leaf_physiology`.
    protocol : FluorescenceProtocol
        The light protocol.
    location : (float, float), optional
        Leaf-local (u, v) ∈ [-1, 1]² of the measurement point; None = leaf centre.
    tick_factor : float
        Device sample-period factor (period = tick_factor / rate_hz).
    measuring_umol : float
        Mean actinic effect of the modulated measuring light, µmol m⁻² s⁻¹.

    Returns
    -------
    dict of str to (N,) ndarray
        ``time_s``, ``phase``, ``actinic_umol``, and at each sample ``C``, ``N``, ``H``, ``A``,
        ``D`` and ``yield`` (F relative to the dark Fm, before ``fm_rel``).
    """
    p = params_at(physiology, location)
    t, phase, act = protocol.timeline(tick_factor)
    periods = np.array([tick_factor / protocol.phases[k].rate_hz for k in phase])
    n_s = t.size
    out = {k: np.empty(n_s) for k in ("C", "N", "H", "A", "D", "yield")}
    k_p, sigma, k_ox_max = p["k_p"], p["sigma"], p["k_ox_max"]
    tau_a, tau_ph, tau_on, k_on, tau_off = p["tau_a_s"], p["tau_ph_s"], p["tau_on_s"], p["k_on_umol"], p["tau_off_s"]
    npq0, npq_max, npq_k, npq_n = p["npq0"], p["npq_max"], p["npq_k_umol"], p["npq_n"]
    k_pi, tau_rep = p["k_pi"], p["tau_repair_s"]
    c, n, h, a, d = 0.0, p["n0"], 0.0, p["a0"], p["d0"]
    for i in range(n_s):
        light = float(act[i])
        i_tot = light + measuring_umol
        dt_max = 0.01 if light > 0 else 0.05
        steps = max(1, int(math.ceil(periods[i] / dt_max - 1e-9)))
        dt = periods[i] / steps
        h_target = light**npq_n / (npq_k**npq_n + light**npq_n) if light > 0 else 0.0
        a_target = 1.0 if light > _A_LIGHT_UMOL else _A_DARK
        for _ in range(steps):
            k_ox = k_ox_max * (0.2 + 0.8 * a)
            exc = sigma * i_tot * k_p / (1.0 + n + k_p)
            rate = exc + k_ox
            c = _relax(c, exc / rate, rate, dt)
            a = _relax(a, a_target, 1.0 / tau_a, dt)
            h = _relax(h, h_target, 1.0 / tau_ph, dt)
            n_target = npq0 + (npq_max - npq0) * h
            tau = tau_on * k_on / (k_on + light) if n_target > n else tau_off
            n = _relax(n, n_target, 1.0 / tau, dt)
            d_rate = k_pi * i_tot + 1.0 / tau_rep
            d = _relax(d, k_pi * i_tot / d_rate, d_rate, dt)
        out["C"][i], out["N"][i], out["H"][i], out["A"][i], out["D"][i] = c, n, h, a, d
    out["yield"] = np.asarray(fluorescence_yield(out["C"], out["N"], out["D"], k_p))
    out.update(time_s=t, phase=phase, actinic_umol=act)
    out["params"] = p  # type: ignore[assignment]
    return out


def true_parameters(physiology: dict, protocol: FluorescenceProtocol, *,
                    location: tuple[float, float] | None = None,
                    tick_factor: float = DEFAULT_TICK_FACTOR) -> dict[str, float]:
    """The physiological truth behind a simulated trace, from the model's state variables.

    For each saturating flash the truth assumes perfect saturation (C = 1) with the NPQ and D
    of the leaf at the flash onset; Fo uses C = 0 at the end of the dark phase before it.

    Returns
    -------
    dict of str to float
        ``fv_fm`` = (Fm - Fo)/Fm = (1 - D)·kP/(1 + N + kP) at flash 1 (when preceded by dark),
        ``npq`` = (1 + N₂)/(1 + N₁) - 1 (flash 2 relative to flash 1), ``n_flash1``,
        ``n_flash2`` (model NPQ at the flashes), ``phi_psii`` = (Fm' - Fs)/Fm' with Fs the model
        yield at the end of the phase before flash 2; keys absent when the protocol lacks them.
    """
    s = simulate_states(physiology, protocol, location=location, tick_factor=tick_factor)
    k_p = s["params"]["k_p"]  # type: ignore[index]
    flashes = [i for i, ph in enumerate(protocol.phases) if ph.kind == "flash"]
    res: dict[str, float] = {"k_p": float(k_p)}

    def onset(k: int) -> int:
        return int(np.flatnonzero(s["phase"] == k)[0])

    if flashes:
        k1 = flashes[0]
        i1 = onset(k1)
        n1, d1 = float(s["N"][i1]), float(s["D"][i1])
        res["n_flash1"] = n1
        fm = float(fluorescence_yield(1.0, n1, d1, k_p))
        if k1 > 0 and protocol.phases[k1 - 1].kind == "dark":
            fo = float(fluorescence_yield(0.0, float(s["N"][i1 - 1]), float(s["D"][i1 - 1]), k_p))
            res["fv_fm"] = (fm - fo) / fm
        if len(flashes) > 1:
            k2 = flashes[1]
            i2 = onset(k2)
            n2, d2 = float(s["N"][i2]), float(s["D"][i2])
            res["n_flash2"] = n2
            fmp = float(fluorescence_yield(1.0, n2, d2, k_p))
            res["npq"] = (1.0 + n2) / (1.0 + n1) - 1.0
            fs = float(s["yield"][i2 - 1])
            res["phi_psii"] = (fmp - fs) / fmp
    return res


@dataclass(frozen=True, kw_only=True)
class SensorModel:
    """The fluorometer's optics and electronics (Ambit-like).

    Parameters
    ----------
    gain_counts : float
        Counts for the dark Fm of a leaf with ``fm_rel`` 1 at zero gap and normal incidence.
    d0_m : float
        Gap at which the geometric coupling halves, m.
    read_noise_counts : float
        Read noise, counts (standard deviation).
    shot_counts : float
        Shot-noise factor: variance contribution ``shot_counts · S`` for a signal S in counts.
    rel_noise : float
        Relative (measuring-LED) noise, fraction of the signal.
    drift_per_s : float
        Standard deviation of the relative gain drift rate, s⁻¹ (one draw per trace).
    leak_counts_per_umol : float
        Residual actinic light after the lit - dark subtraction, counts per µmol m⁻² s⁻¹.
    saturation_counts : int
        Detector ceiling (16 bit).
    tick_factor : float
        Sample period factor (period = tick_factor / f).
    """

    gain_counts: float = 50000.0
    d0_m: float = 0.0025
    read_noise_counts: float = 5.0
    shot_counts: float = 2.0
    rel_noise: float = 0.002
    drift_per_s: float = 5e-6
    leak_counts_per_umol: float = 0.01
    saturation_counts: int = SATURATION_COUNTS
    tick_factor: float = DEFAULT_TICK_FACTOR

    def coupling(self, gap_m: float, angle_rad: float = 0.0) -> float:
        """Geometric gain g(d)·a(θ) (1 at zero gap, normal incidence).

        Parameters
        ----------
        gap_m : float
            Aperture-to-leaf distance, m (≥ 0).
        angle_rad : float
            Angle between the sensor axis and the leaf normal, radians.
        """
        if not math.isfinite(gap_m) or gap_m < 0:
            raise ValueError(f"gap_m must be a distance ≥ 0 m, got {gap_m}")
        if not math.isfinite(angle_rad):
            raise ValueError(f"angle_rad must be finite, got {angle_rad}")
        g = 1.0 / (1.0 + (gap_m / self.d0_m) ** 2)
        cos = math.cos(angle_rad)
        return g * (cos * cos if cos > 0 else 0.0)

    def counts(self, yield_rel: NDArray, actinic_umol: NDArray, time_s: NDArray, *, scale: float,
               rng: np.random.Generator, noise: float = 1.0) -> NDArray[np.float64]:
        """Detector counts for a yield series.

        Parameters
        ----------
        yield_rel : (N,) ndarray
            Fluorescence yield relative to the dark Fm.
        actinic_umol : (N,) ndarray
            Actinic light during each sample, µmol m⁻² s⁻¹.
        time_s : (N,) ndarray
            Sample times, s.
        scale : float
            ``coupling · fm_rel`` (dimensionless).
        rng : numpy.random.Generator
        noise : float
            Multiplier of every noise term (0 = noise-free, still quantised and clipped).

        Returns
        -------
        (N,) float64 ndarray
            Integer-valued counts in [0, saturation_counts].
        """
        drift = 1.0 + noise * rng.normal(0.0, self.drift_per_s) * time_s
        s = self.gain_counts * scale * yield_rel * drift + self.leak_counts_per_umol * actinic_umol
        var = self.read_noise_counts**2 + self.shot_counts * np.maximum(s, 0.0) + (self.rel_noise * s) ** 2
        x = s + noise * np.sqrt(var) * rng.standard_normal(s.shape)
        return np.clip(np.round(x), 0, self.saturation_counts)


def simulate_leaf_trace(physiology: dict, protocol: FluorescenceProtocol, *, gap_m: float = 0.002,
                        angle_rad: float = 0.0, location: tuple[float, float] | None = None,
                        rng: np.random.Generator | None = None, noise: float = 1.0,
                        sensor: SensorModel | None = None) -> Trace:
    """A simulated raw trace: leaf model + sensor model (see the module docstring).

    Parameters are those of :func:`leafprobe.fluorescence.simulate_trace`, plus ``sensor``
    (default :class:`SensorModel`).

    Returns
    -------
    Trace
        Counts with device timing, ``phase`` per sample, metadata ``source`` "simulated",
        ``state``, ``gap_mm``, ``angle_deg``, ``location``, ``tick_factor``, ``noise``,
        ``protocol_spec``.
    """
    sensor = sensor or SensorModel()
    if noise < 0 or not math.isfinite(noise):
        raise ValueError(f"noise must be a multiplier ≥ 0, got {noise}")
    rng = rng if rng is not None else np.random.default_rng()
    s = simulate_states(physiology, protocol, location=location, tick_factor=sensor.tick_factor)
    p = s["params"]
    scale = sensor.coupling(gap_m, angle_rad) * p["fm_rel"]  # type: ignore[index]
    counts = sensor.counts(s["yield"], s["actinic_umol"], s["time_s"], scale=scale, rng=rng, noise=noise)
    md = {
        "source": "simulated",
        "state": physiology.get("state"),
        "gap_mm": round(gap_m * 1000.0, 4),
        "angle_deg": round(math.degrees(angle_rad), 4),
        "location": None if location is None else [float(location[0]), float(location[1])],
        "tick_factor": sensor.tick_factor,
        "noise": noise,
        "protocol_spec": protocol.to_dict(),
    }
    return Trace(time_s=s["time_s"], fluorescence=counts, actinic_umol=s["actinic_umol"],
                 protocol=protocol.name, phase=s["phase"], metadata=md)
