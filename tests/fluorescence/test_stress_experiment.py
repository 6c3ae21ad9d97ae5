"""The paper's experiment in simulation: one dark-acclimated and one high-light leaf, 5
locations each, the stress protocol. The stress ratio must separate the groups with no overlap.
Plots of both traces and of a light-response curve with its fits go to tests/artifacts/."""

from __future__ import annotations

import json

import numpy as np

from leafprobe.fluorescence import analyze_trace

from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.fluorescence._plot import plot_light_curve, plot_traces, save_figure
from leafprobe.sim.physiology import sample_leaf_physiology


def test_stress_ratio_separates_dark_acclimated_from_high_light(paper_experiment, artifacts):
    groups = {}
    analyses = {}
    for state, (_, traces) in paper_experiment.items():
        res = [analyze_trace(tr) for tr in traces]
        # the high-light leaf's Fm after 25 s dark is quenched: NPQ against it is flagged
        expected = {"npq_quenched_fm", "implausible:npq", "drift:fo"} if state == "high-light" else {"drift:fo"}
        assert all(set(r.flags) <= expected for r in res), [r.flags for r in res]
        assert all(("npq_quenched_fm" in r.flags) == (state == "high-light") for r in res)
        analyses[state] = res
        groups[state] = np.array([r.parameters["stress_ratio"] for r in res])
    dark, light = groups["dark-acclimated"], groups["high-light"]
    assert dark.size == light.size == 5
    # no overlap: every stressed location above every dark-acclimated one
    assert light.min() > dark.max()
    pooled = np.sqrt((dark.var(ddof=1) + light.var(ddof=1)) / 2)
    cohen_d = (light.mean() - dark.mean()) / pooled
    assert cohen_d > 4
    summary = {
        "dark_acclimated": dark.round(4).tolist(),
        "high_light": light.round(4).tolist(),
        "cohen_d": round(float(cohen_d), 2),
        "gap": round(float(light.min() - dark.max()), 4),
        "fv_fm": {s: [round(r.parameters["fv_fm"], 4) for r in a] for s, a in analyses.items()},
        "npq": {s: [round(r.parameters["npq"], 4) for r in a] for s, a in analyses.items()},
    }
    (artifacts / "stress_experiment.json").write_text(json.dumps(summary, indent=1))
    print(f"stress ratio dark {dark.round(3)}, stressed {light.round(3)}, Cohen's d = {cohen_d:.1f}")
    traces = [paper_experiment[s][1][0] for s in ("dark-acclimated", "high-light")]
    res = [analyses[s][0] for s in ("dark-acclimated", "high-light")]
    fig = plot_traces(traces, res, labels=["dark-acclimated", "high-light"],
                      title=f"stress protocol: stress ratio {dark[0]:.3f} vs {light[0]:.3f}")
    assert save_figure(fig, artifacts / "stress_traces.png").stat().st_size > 10_000
    fig = plot_traces(traces, res, labels=["dark-acclimated", "high-light"], normalise=True,
                      title="stress protocol, normalised by Fm")
    save_figure(fig, artifacts / "stress_traces_normalised.png")


def test_light_curve_plot_with_its_fit(light_curve, artifacts):
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(2))
    res = analyze_trace(simulate_trace(leaf, light_curve, rng=np.random.default_rng(3)))
    assert res.light_curve_fits["eilers-peeters"].r2 > 0.97
    path = save_figure(plot_light_curve(res, title="light curve, dark-acclimated leaf"), artifacts / "light_curve.png")
    assert path.stat().st_size > 10_000
