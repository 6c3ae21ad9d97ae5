"""Simulated leaf and fluorometer: the Kitajima-Butler leaf model and a sensor model.

Leaf (reference fluorescence.md §10; parameters in :mod:`leafprobe.sim.physiology`). Rate
constants are normalised so that kF + kD = 1. State variables: C (closed fraction of the active
PSII, QA⁻), Q (reduced fraction of the plastoquinone pool), A (Calvin/PSI activation, 0..1), H
(lumen acidification driving qE, 0..1), N (fast qE), Z (slow zeaxanthin-type qZ), D (fraction of
photo-inactivated PSII).

Yield. Photo-inactivated centres do no photochemistry *and quench*: the connected antenna
passes excitation to them, where it becomes heat (Matsubara & Chow 2004, PNAS 101:18234), a
sustained Stern-Volmer term k_Q·D. With N' = N + Z + k_Q·D and C_eff = D + (1 - D)·C::

    F = (1 - C_eff)/(1 + N' + kP) + C_eff/(1 + N')          (× fm_rel in counts)

so Fo = (1 - D)/(1 + k_Q·D + kP) + D/(1 + k_Q·D), Fm = 1/(1 + N + Z + k_Q·D); with N = Z = 0:
Fv/Fm = (1 - D)·kP/(1 + k_Q·D + kP) and qI = Fm/Fm'' - 1 = k_Q·D; an undamaged leaf has
Fv/Fm = kP/(1 + kP), NPQ = Fm/Fm' - 1 = N + Z, Fo' = 1/(1 + N + Z + kP) (Oxborough-Baker
identically) and ΦPSII = (1 - C)·kP/(1 + N + Z + kP).

Dynamics under light I (µmol m⁻² s⁻¹: actinic + measuring light + ambient leak)::

    dC/dt = σ·I·(1 - C)·kP/(1 + N' + kP) - k_AB·(1 - Q)·C          QA⁻ → PQ pool
    dQ/dt = [k_AB·(1 - Q)·C·(1 - D) - k_ox·Q]/n_PQ,  k_ox = k_ox_max·(0.2 + 0.8·A) + k_FR·FR
                                                     (FR = 1 in a far-red phase: PSI drains the pool)
    dA/dt = (A* - A)/τ_A,            A* = 1 if I > 20 else 0.1
    dH/dt = (h(I) - H)/τ_pH,         h(I) = Iⁿ/(Kⁿ + Iⁿ)
    dN/dt = (NPQmax·H - N)/τ,        τ = τ_on·K_on/(K_on + I) rising, τ_off relaxing
    dZ/dt = (Z* - Z)/τ_Z,            Z* = Zmax·I²/(K_Z² + I²), τ_Z = τ_Z,on rising, τ_Z,off relaxing
    dD/dt = k_pi·I·(1 - D) - D/τ_R,  τ_R = τ_repair·(1 + (I/K_R)²)   (repair slowed by strong light)

The plastoquinone pool gives the flash its I-P rise: from the dark the pool is oxidised, QA⁻ is
re-oxidised at k_AB and F first jumps to an intermediate level (O-J-I within the first 10 ms
sample); as the pool fills (n_PQ electrons per PSII) F rises to P over ~0.1-0.3 s. In a leaf
whose electron sink is active, the sink keeps some centres open during a 5000 µE flash: a 1-s
flash then under-saturates Fm' by a few per cent, as measured (Loriaux et al. 2013).

Each equation is linear in its own variable with the others frozen over a sub-step, so it is
advanced by the exact exponential step (stable at any step). The same integrator runs the
protocols (sub-steps of 2-50 ms) and the leaf's light history (:func:`run_history`, steps of
1 s for the first 2 min of a light step, then 10 s, then 60 s after 20 min, where C and Q follow
their quasi-steady state).

Sensor (the Ambit's modulated measuring light reads the yield, not the actinic light):

    counts = G·g(d)·a(θ)·fm_rel·F·(1 + drift·t) + leak·I + noise,  clipped to [0, 65535], integers
    g(d) = 1/(1 + (d/d0)²)   (gap d between aperture and leaf, 0-5 mm; d0 = 2.5 mm)
    a(θ) = cos²θ             (angle θ between the sensor axis and the leaf normal; 0 past 90°)
    noise: N(0, σ²), σ² = read² + shot·S + (rel·S)²   (S = expected signal), all × ``noise``

Ambient light (greenhouse light reaching the leaf around the sensor, ``ambient_umol``, 0 in the
closed rig) adds to the light the leaf sees in every phase, so a "dark" phase is not dark; the
sensor's ambient channel records it (extra series ``ambient_par_umol``, µmol m⁻² s⁻¹, and
``ambient_sun_vis``, counts at :data:`AMBIENT_COUNTS_PER_UMOL` on a 120-count dark level).

Samples follow the device timing: a phase of nominal rate f is sampled every tick_factor/f s
(tick_factor 0.854); each sample reads the yield at the end of its tick.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from leafprobe.fluorescence import DEFAULT_TICK_FACTOR, SATURATION_COUNTS, FluorescenceProtocol, Trace
from leafprobe.sim._kinetics import _integrate, _vectors, fluorescence_yield, run_history
from leafprobe.sim.physiology import params_at

logger = logging.getLogger(__name__)

__all__ = [
    "fluorescence_yield",
    "simulate_states",
    "run_history",
    "true_parameters",
    "SensorModel",
    "simulate_trace",
    "AMBIENT_COUNTS_PER_UMOL",
]

#: Counts of the simulated ambient ("sun") photodiode per µmol m⁻² s⁻¹ of ambient PAR.
AMBIENT_COUNTS_PER_UMOL = 4.0
_AMBIENT_DARK_COUNTS = 120.0


def simulate_states(physiology: dict, protocol: FluorescenceProtocol, *,
                    location: tuple[float, float] | None = None,
                    tick_factor: float = DEFAULT_TICK_FACTOR,
                    measuring_umol: float = 0.1, ambient_umol: float = 0.0) -> dict[str, NDArray]:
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
    ambient_umol : float
        Ambient light reaching the leaf in every phase, µmol m⁻² s⁻¹ (0 in the closed rig).

    Returns
    -------
    dict of str to (N,) ndarray
        ``time_s``, ``phase``, ``actinic_umol``, and at each sample ``C``, ``Q``, ``N`` (= qE +
        qZ), ``qE``, ``qZ``, ``H``, ``A``, ``D`` and ``yield`` (F relative to the dark Fm, before
        ``fm_rel``); ``params`` the parameters at ``location``.
    """
    if not math.isfinite(ambient_umol) or ambient_umol < 0:
        raise ValueError(f"ambient_umol must be a light level >= 0 µmol m-2 s-1, got {ambient_umol}")
    p = params_at(physiology, location)
    t, phase, act = protocol.timeline(tick_factor)
    periods = np.array([tick_factor / protocol.phases[k].rate_hz for k in phase])
    dt_max = np.where(act > 1000, 0.002, np.where(act > 0, 0.01, 0.05))
    pv, s0 = _vectors(p)
    fr = np.array([1.0 if protocol.phases[k].far_red else 0.0 for k in phase])
    rec = _integrate(pv, s0, act + measuring_umol + ambient_umol, fr, periods, dt_max)
    out: dict = {k: rec[:, j].copy() for j, k in enumerate(("C", "Q", "A", "H", "qE", "qZ", "D"))}
    out["N"] = out["qE"] + out["qZ"]
    out["yield"] = np.asarray(fluorescence_yield(out["C"], out["N"], out["D"], p["k_p"], p["k_q"]))
    out.update(time_s=t, phase=phase, actinic_umol=act)
    out["params"] = p
    return out


def true_parameters(physiology: dict, protocol: FluorescenceProtocol, *,
                    location: tuple[float, float] | None = None,
                    tick_factor: float = DEFAULT_TICK_FACTOR) -> dict[str, float]:
    """The physiological truth behind a simulated trace, from the model's state variables.

    For each saturating flash the truth assumes perfect saturation (C = 1) with the NPQ and D
    of the leaf at the flash onset; Fo uses C = 0 at the end of the dark phase before it.

    Parameters
    ----------
    physiology, protocol, location, tick_factor
        As :func:`simulate_states`.

    Returns
    -------
    dict of str to float
        ``fv_fm`` = (Fm - Fo)/Fm at flash 1 (when preceded by dark), ``npq`` = Fm(flash 1)/Fm'
        (flash 2) - 1, ``n_flash1``, ``n_flash2`` (model qE + qZ at the flashes), ``d_flash1``,
        ``phi_psii`` = (Fm' - Fs)/Fm' with Fs the model yield at the end of the phase before
        flash 2; and what the flashes really reach (a 5000 µE flash does not fully close PSII
        in a leaf whose sinks are active): ``fv_fm_flash``, ``npq_flash`` from the highest
        noise-free yield of each flash, ``saturation1``, ``saturation2`` = that yield / the
        perfectly saturated one. Keys absent when the protocol lacks them.
    """
    s = simulate_states(physiology, protocol, location=location, tick_factor=tick_factor)
    p = s["params"]
    k_p, k_q = p["k_p"], p["k_q"]
    flashes = [i for i, ph in enumerate(protocol.phases) if ph.kind == "flash"]
    res: dict[str, float] = {"k_p": float(k_p)}

    def onset(k: int) -> int:
        return int(np.flatnonzero(s["phase"] == k)[0])

    if flashes:
        k1 = flashes[0]
        i1 = onset(k1)
        n1, d1 = float(s["N"][i1]), float(s["D"][i1])
        res["n_flash1"], res["d_flash1"] = n1, d1
        fm = float(fluorescence_yield(1.0, n1, d1, k_p, k_q))
        peak1 = float(s["yield"][s["phase"] == k1].max())
        res["saturation1"] = peak1 / fm
        if k1 > 0 and protocol.phases[k1 - 1].kind == "dark":
            fo = float(fluorescence_yield(0.0, float(s["N"][i1 - 1]), float(s["D"][i1 - 1]), k_p, k_q))
            res["fv_fm"] = (fm - fo) / fm
            res["fv_fm_flash"] = (peak1 - fo) / peak1
        if len(flashes) > 1:
            k2 = flashes[1]
            i2 = onset(k2)
            n2, d2 = float(s["N"][i2]), float(s["D"][i2])
            res["n_flash2"] = n2
            fmp = float(fluorescence_yield(1.0, n2, d2, k_p, k_q))
            res["npq"] = fm / fmp - 1.0
            peak2 = float(s["yield"][s["phase"] == k2].max())
            res["saturation2"] = peak2 / fmp
            res["npq_flash"] = peak1 / peak2 - 1.0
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


def simulate_trace(physiology: dict, protocol: FluorescenceProtocol, *, gap_m: float = 0.002,
                   angle_rad: float = 0.0, location: tuple[float, float] | None = None,
                   rng: np.random.Generator | None = None, noise: float = 1.0,
                   sensor: SensorModel | None = None, ambient_umol: float = 0.0) -> Trace:
    """Simulate the raw trace a fluorometer would record on a leaf: leaf model + sensor model
    (see the module docstring).

    Parameters
    ----------
    physiology : dict
        Leaf physiology from :func:`leafprobe.sim.physiology.sample_leaf_physiology`.
    protocol : FluorescenceProtocol
        The light protocol (e.g. ``load_protocol("stress")``).
    gap_m : float
        Aperture-to-leaf distance, m (the robot aims for 0-5 mm).
    angle_rad : float
        Angle between the sensor axis and the leaf normal, radians.
    location : (float, float), optional
        Measurement point in leaf-local normalised coordinates (u, v) ∈ [-1, 1]² (within-leaf
        heterogeneity; points outside are clamped to the edge); None = leaf centre.
    rng : numpy.random.Generator, optional
        Noise source; default a fresh unseeded generator.
    noise : float
        Multiplier of the sensor noise (0 = noise-free, still quantised to counts and clipped).
    sensor : SensorModel, optional
        The sensor (default :class:`SensorModel`).
    ambient_umol : float
        Ambient (greenhouse) light reaching the leaf in every phase, also in the "dark" ones,
        µmol m⁻² s⁻¹; recorded by the ambient channel (extra series ``ambient_par_umol``).

    Returns
    -------
    Trace
        Counts with device timing (Ambit, tick factor 0.854), ``phase`` per sample, extra series
        ``ambient_par_umol`` (µmol m⁻² s⁻¹) and ``ambient_sun_vis`` (counts), metadata ``source``
        "simulated", ``state``, ``gap_mm``, ``angle_deg``, ``location``, ``tick_factor``,
        ``noise``, ``ambient_umol``, ``protocol_spec``.

    Raises
    ------
    ValueError
        Unknown light history or parameter, negative gap or ambient light, non-finite location.

    Examples
    --------
    >>> import numpy as np
    >>> from leafprobe.fluorescence import load_protocol
    >>> from leafprobe.sim.leaf_model import simulate_trace
    >>> from leafprobe.sim.physiology import sample_leaf_physiology
    >>> leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    >>> trace = simulate_trace(leaf, load_protocol("stress"), rng=np.random.default_rng(1))
    >>> len(trace), trace.protocol
    (1933, 'stress')
    """
    sensor = sensor or SensorModel()
    if noise < 0 or not math.isfinite(noise):
        raise ValueError(f"noise must be a multiplier ≥ 0, got {noise}")
    rng = rng if rng is not None else np.random.default_rng()
    s = simulate_states(physiology, protocol, location=location, tick_factor=sensor.tick_factor,
                        ambient_umol=ambient_umol)
    p = s["params"]
    scale = sensor.coupling(gap_m, angle_rad) * p["fm_rel"]  # type: ignore[index]
    counts = sensor.counts(s["yield"], s["actinic_umol"], s["time_s"], scale=scale, rng=rng, noise=noise)
    n = counts.size
    amb_par = np.maximum(ambient_umol * (1.0 + noise * 0.02 * rng.standard_normal(n)), 0.0)
    sun = np.round(_AMBIENT_DARK_COUNTS + AMBIENT_COUNTS_PER_UMOL * amb_par + noise * 3.0 * rng.standard_normal(n))
    md = {
        "source": "simulated",
        "state": physiology.get("state"),
        "gap_mm": round(gap_m * 1000.0, 4),
        "angle_deg": round(math.degrees(angle_rad), 4),
        "location": None if location is None else [float(location[0]), float(location[1])],
        "tick_factor": sensor.tick_factor,
        "noise": noise,
        "ambient_umol": float(ambient_umol),
        "protocol_spec": protocol.to_dict(),
    }
    return Trace(time_s=s["time_s"], fluorescence=counts, actinic_umol=s["actinic_umol"],
                 protocol=protocol.name, phase=s["phase"], metadata=md,
                 extra={"ambient_par_umol": np.round(amb_par, 2), "ambient_sun_vis": np.clip(sun, 0, 65535)})
