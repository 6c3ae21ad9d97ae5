"""Fluorescence benchmark: speed of simulation and analysis, accuracy against the model truth,
and the paper's stress experiment, over seeds.

``python benchmarks/run.py fluorescence --json [--seeds 0 1 2] [--noise 0 0.5 1 2]``

Figures:
- ``time_ms``: simulate / analyse one stress trace and one light-curve trace (median);
- ``stress``: the Fm estimator on realistic flashes: worst |Fv/Fm - truth|, worst |NPQ/truth - 1|
  (%), mean NPQ bias (%), over dark-acclimated, shade and high-light-recovery leaves (unquenched
  Fm), seeds and noise levels; truth = what the flashes reach (the highest noise-free yield,
  :func:`leafprobe.sim.leaf_model.true_parameters` ``*_flash``); ``saturation_deficit``: how far
  those flashes fall below perfect saturation (the physics, not the estimator), Fv/Fm and NPQ;
- ``light_curve``: worst |α/α_ref - 1| and |max/max_ref - 1| (%) of the Eilers-Peeters fit of the
  flash-less closure curve on dark-acclimated leaves (ref = the fit of the noise-free model
  response); ``etr``: ETRmax (Eilers-Peeters, robust) of ``light-curve-etr`` per history;
- ``experiment``: per seed one dark-acclimated and one high-light leaf, 5 locations each:
  Cohen's d of the stress ratio, the gap min(high light) - max(dark), and how many seeds overlap.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _parse(args: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="bench_fluorescence")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0])
    return ap.parse_args(args)


def run(args: list[str]) -> dict:
    from leafprobe.fluorescence import analyze_trace, fit_light_curve, load_protocol
    from leafprobe.sim.leaf_model import simulate_trace
    from leafprobe.sim.leaf_model import simulate_states, true_parameters
    from leafprobe.sim.physiology import sample_leaf_physiology

    opt = _parse(args)
    stress, lc = load_protocol("stress"), load_protocol("light-curve")
    locations = [(0.0, 0.0), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]

    # speed
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    t_sim, t_an, t_sim_lc, t_an_lc = [], [], [], []
    for i in range(5):
        t0 = time.perf_counter()
        tr = simulate_trace(leaf, stress, rng=np.random.default_rng(i))
        t1 = time.perf_counter()
        analyze_trace(tr)
        t2 = time.perf_counter()
        trl = simulate_trace(leaf, lc, rng=np.random.default_rng(i))
        t3 = time.perf_counter()
        analyze_trace(trl)
        t4 = time.perf_counter()
        t_sim.append(t1 - t0), t_an.append(t2 - t1), t_sim_lc.append(t3 - t2), t_an_lc.append(t4 - t3)
    med = lambda v: round(1000 * float(np.median(v)), 2)  # noqa: E731

    # stress-protocol accuracy
    fv_err, npq_err, sat_fv, sat_npq = [], [], [], []
    for seed in opt.seeds:
        rng = np.random.default_rng(1000 + seed)
        for state in ("dark-acclimated", "shade", "high-light-recovery"):
            leaf = sample_leaf_physiology(state, rng)
            truth = true_parameters(leaf, stress)
            sat_fv.append(truth["fv_fm_flash"] - truth["fv_fm"])
            sat_npq.append(truth["npq_flash"] / truth["npq"] - 1)
            for noise in opt.noise:
                p = analyze_trace(simulate_trace(leaf, stress, noise=noise, gap_m=rng.uniform(0.001, 0.004),
                                                 rng=rng)).parameters
                fv_err.append(p["fv_fm"] - truth["fv_fm_flash"])
                npq_err.append(p["npq"] / truth["npq_flash"] - 1)

    # light-curve accuracy (dark-acclimated: analytic initial slope)
    a_err, m_err = [], []
    pulses = [k for k, ph in enumerate(lc.phases) if ph.kind == "pulse"]
    x = np.array([lc.phases[k].actinic_umol for k in pulses])
    for seed in opt.seeds:
        leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(2000 + seed))
        s = simulate_states(leaf, lc)
        fo = s["yield"][s["phase"] == 0][-10:].mean()
        ref = fit_light_curve(x, np.array([s["yield"][s["phase"] == k].mean() for k in pulses]) / fo - 1,
                              model="eilers-peeters")
        alpha_true, max_true = ref.alpha, ref.pmax
        for noise in opt.noise:
            ep = analyze_trace(simulate_trace(leaf, lc, noise=noise, rng=np.random.default_rng(seed))).light_curve_fits["eilers-peeters"]
            a_err.append(ep.alpha / alpha_true - 1)
            m_err.append(ep.pmax / max_true - 1)

    etr = {}
    etr_proto = load_protocol("light-curve-etr")
    for state in ("dark-acclimated", "moderate-light", "high-light", "shade"):
        vals = [analyze_trace(simulate_trace(sample_leaf_physiology(state, np.random.default_rng(4000 + seed)), etr_proto,
                                             rng=np.random.default_rng(seed))).parameters["etr_ep_max"] for seed in opt.seeds]
        etr[state] = round(float(np.mean([v for v in vals if v is not None])), 1)

    # the paper's experiment
    ds, gaps, overlaps, unusable = [], [], 0, 0
    for seed in opt.seeds:
        rng = np.random.default_rng(3000 + seed)
        groups = {}
        for state in ("dark-acclimated", "high-light"):
            leaf = sample_leaf_physiology(state, rng)
            groups[state] = [analyze_trace(simulate_trace(leaf, stress, location=loc, gap_m=rng.uniform(0.001, 0.004),
                                                          angle_rad=rng.uniform(0, 0.3), rng=rng)
                                           ).parameters["stress_ratio"] for loc in locations]
        unusable += sum(int(v is None) for g in groups.values() for v in g)
        d, l = (np.array([v for v in groups[s] if v is not None], dtype=float)
                for s in ("dark-acclimated", "high-light"))
        ds.append((l.mean() - d.mean()) / np.sqrt((d.var(ddof=1) + l.var(ddof=1)) / 2))
        gaps.append(l.min() - d.max())
        overlaps += int(l.min() <= d.max())

    return {
        "time_ms": {"simulate_stress": med(t_sim), "analyze_stress": med(t_an),
                    "simulate_light_curve": med(t_sim_lc), "analyze_light_curve": med(t_an_lc)},
        "stress": {"n_traces": len(fv_err), "fv_fm_worst_abs_err": round(float(np.max(np.abs(fv_err))), 4),
                   "fv_fm_mean_err": round(float(np.mean(fv_err)), 4),
                   "npq_worst_rel_err_pct": round(100 * float(np.max(np.abs(npq_err))), 2),
                   "npq_mean_rel_err_pct": round(100 * float(np.mean(npq_err)), 2),
                   "saturation_deficit": {"fv_fm_worst": round(float(np.min(sat_fv)), 4),
                                          "npq_worst_rel_pct": round(100 * float(np.max(np.abs(sat_npq))), 2)}},
        "light_curve": {"n_traces": len(a_err),
                        "alpha_worst_rel_err_pct": round(100 * float(np.max(np.abs(a_err))), 2),
                        "max_worst_rel_err_pct": round(100 * float(np.max(np.abs(m_err))), 2)},
        "etr_max_umol_m2_s": etr,
        "experiment": {"seeds": len(opt.seeds), "cohen_d_min": round(float(np.min(ds)), 1),
                       "cohen_d_median": round(float(np.median(ds)), 1),
                       "gap_min": round(float(np.min(gaps)), 4), "seeds_with_overlap": overlaps,
                       "unusable_traces": unusable},
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(sys.argv[1:])))
