"""What the stress ratio means: the leaf model's light histories measured with ``stress-v2``.

``python benchmarks/run.py histories --json [--seeds 0 1 2] [--leaves 6]``

For each seed and each history of :data:`leafprobe.sim.physiology.STATES` (dark-acclimated,
moderate-light, high-light, high-light-recovery, shade), ``--leaves`` leaves are drawn (each its
own parameters and simulated history) and measured once with ``stress-v2`` (random gap 1-4 mm,
angle 0-0.3 rad, location on the leaf, nominal noise). Figures:

- ``table``: per history, mean and sd of the measured stress ratio, Fv/Fm after 25 s dark,
  NPQ, ΦPSII, qE and qI of the Fm'' split, and of the ground truth (qE, qZ, qI, D, relaxed
  Fv/Fm, the Calvin/PSI activation A at the start);
- ``tracks``: Spearman correlation of the stress ratio with each ground-truth variable over all
  leaves, and over the leaves that were in the light (no dark-acclimated); for the latter also
  the standardised regression of the ratio on sink capacity (k_ox_max), qE, qZ and D; and the
  Spearman correlation of each measured scalar with the true relaxed Fv/Fm (photoinhibition);
- ``separation``: for dark vs high light and moderate vs high light, per measured scalar:
  Cohen's d (pooled sd), whether the groups overlap, and the best threshold's accuracy;
- ``classifier``: 5-fold cross-validated accuracy of a linear discriminant classifying the five
  histories from the stress-v2 scalars, from the four scalars of the paper's ``stress``
  protocol (ratio, Fv/Fm, NPQ, ΦPSII), from the stress ratio alone, and with dictionary codes
  added. The dictionary (Lahlou et al.'s recipe, reference §8: phase-aware bins, sum-normalised,
  scikit-learn ``MiniBatchDictionaryLearning``, 4 atoms, ``lasso_lars`` codes) is fitted once on
  a separate reference set (12 leaves per history, seed 900), so every trace is coded by the same
  atoms. The codes added nothing here, so the package no longer computes them; this benchmark
  keeps the experiment that shows it;
- ``high_light_dark_adapted``: the high-light leaves measured again after 20 min of dark (the
  published Fv/Fm of 0.6-0.75 after high light are read after such a dark adaptation), with the
  paper's ``stress`` protocol: Fv/Fm mean, sd, min, max;
- plots in ``tests/artifacts/histories_*.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

SCALARS = ("stress_ratio", "fv_fm", "npq", "phi_psii", "qe", "qi", "fvpp_fmpp")
TRUTH = ("a0", "qE", "qZ", "qI", "D", "FvFm")
ARTIFACTS = Path(__file__).resolve().parents[1] / "tests" / "artifacts"


def _parse(args: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="bench_histories")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--leaves", type=int, default=6)
    ap.add_argument("--no-plots", action="store_true")
    return ap.parse_args(args)


def measure(histories, n_leaves: int, seed: int, protocol) -> list[dict]:
    """One stress-v2 trace per leaf: measured scalars, ground truth and the trace."""
    from leafprobe.fluorescence import analyze_trace
    from leafprobe.sim.leaf_model import simulate_trace
    from leafprobe.sim.physiology import sample_leaf_physiology

    rng = np.random.default_rng(np.random.SeedSequence([seed, 14]))
    rows = []
    for h in histories:
        for _ in range(n_leaves):
            leaf = sample_leaf_physiology(h, rng)
            tr = simulate_trace(leaf, protocol, gap_m=rng.uniform(0.001, 0.004), angle_rad=rng.uniform(0, 0.3),
                                location=tuple(rng.uniform(-0.7, 0.7, 2)), rng=rng)
            res = analyze_trace(tr)
            row = {"history": h, "seed": seed, "flags": res.flags, "trace": tr}
            row.update({k: res.parameters.get(k) for k in SCALARS})
            row.update({f"true_{k}": (leaf["params"]["a0"] if k == "a0" else leaf[k]) for k in TRUTH})
            row["true_k_ox_max"] = leaf["params"]["k_ox_max"]
            rows.append(row)
    return rows


def _cohen(a: np.ndarray, b: np.ndarray) -> dict:
    pooled = float(np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2))
    d = (b.mean() - a.mean()) / pooled if pooled > 0 else float("inf")
    overlap = not (a.max() < b.min() or b.max() < a.min())
    # best single threshold, either direction
    x = np.r_[a, b]
    y = np.r_[np.zeros(a.size), np.ones(b.size)]
    best = max(max(np.mean((x > t) == y), np.mean((x <= t) == y)) for t in np.unique(x))
    return {"cohen_d": round(float(d), 2), "overlap": bool(overlap), "threshold_accuracy": round(float(best), 3)}


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    from scipy.stats import spearmanr

    r = float(spearmanr(x, y).statistic)
    return round(r, 3) if np.isfinite(r) else None


def _regression(rows: list[dict]) -> dict:
    """Standardised least-squares coefficients of the stress ratio on the leaf's electron-sink
    capacity, qE, qZ and D (leaves that were in the light), and R²."""
    names = ("k_ox_max", "qE", "qZ", "D")
    x = np.array([[r[f"true_{k}"] for k in names] for r in rows], dtype=float)
    y = np.array([r["stress_ratio"] for r in rows], dtype=float)
    xs = (x - x.mean(0)) / x.std(0)
    ys = (y - y.mean()) / y.std()
    a = np.c_[np.ones(len(ys)), xs]
    coef, *_ = np.linalg.lstsq(a, ys, rcond=None)
    r2 = 1 - np.sum((ys - a @ coef) ** 2) / np.sum(ys**2)
    return {"standardised_coef": {k: round(float(c), 3) for k, c in zip(names, coef[1:])}, "r2": round(float(r2), 3)}


def classifier(rows: list[dict], codes: np.ndarray | None) -> dict:
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.model_selection import StratifiedKFold, cross_val_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    y = np.array([r["history"] for r in rows])
    xs = np.array([[r[k] for k in SCALARS] for r in rows], dtype=float)
    cv = StratifiedKFold(n_splits=5, shuffle=True, random_state=0)
    model = make_pipeline(StandardScaler(), LinearDiscriminantAnalysis())
    out = {"scalars": round(float(cross_val_score(model, xs, y, cv=cv).mean()), 3),
           "stress_ratio_only": round(float(cross_val_score(model, xs[:, :1], y, cv=cv).mean()), 3)}
    basic = xs[:, :4]  # what the paper's `stress` protocol gives: ratio, Fv/Fm(25 s), NPQ, ΦPSII
    out["stress_scalars"] = round(float(cross_val_score(model, basic, y, cv=cv).mean()), 3)
    if codes is not None:
        out["scalars_plus_codes"] = round(float(cross_val_score(model, np.c_[xs, codes], y, cv=cv).mean()), 3)
        out["stress_scalars_plus_codes"] = round(float(cross_val_score(model, np.c_[basic, codes], y, cv=cv).mean()), 3)
        out["codes_only"] = round(float(cross_val_score(model, codes, y, cv=cv).mean()), 3)
    return out


def _dark_adapted(seeds, n_leaves: int) -> dict:
    from leafprobe.fluorescence import analyze_trace, load_protocol
    from leafprobe.sim.leaf_model import simulate_trace
    from leafprobe.sim.leaf_model import run_history
    from leafprobe.sim.physiology import sample_leaf_physiology

    stress = load_protocol("stress")
    values = []
    for seed in seeds:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 15]))
        for _ in range(n_leaves):
            leaf = sample_leaf_physiology("high-light", rng)
            leaf["params"].update(run_history(leaf["params"], [[1200.0, 0.0]]))
            tr = simulate_trace(leaf, stress, gap_m=rng.uniform(0.001, 0.004), rng=rng)
            values.append(analyze_trace(tr).parameters["fv_fm"])
    v = np.array(values, dtype=float)
    return {"n": int(v.size), "fv_fm_mean": round(float(v.mean()), 3), "fv_fm_sd": round(float(v.std(ddof=1)), 3),
            "fv_fm_min": round(float(v.min()), 3), "fv_fm_max": round(float(v.max()), 3)}


def _features(traces, protocol) -> np.ndarray:
    """Phase-aware resampling (each phase cut into duration/2 s bins, 6-30 per phase, bin means),
    normalised by the sum: the shape of a trace without the sensor gain."""
    from leafprobe.fluorescence._parameters import phase_indices

    bins = [int(np.clip(round(p.duration_s / 2.0), 6, 30)) for p in protocol.phases]
    rows = []
    for tr in traces:
        parts = [float(np.mean(tr.fluorescence[c])) for idx, nb in zip(phase_indices(tr, protocol), bins)
                 for c in np.array_split(idx, nb)]
        rows.append(np.asarray(parts) / np.sum(parts))
    return np.vstack(rows)


def _fit_dictionary(traces, protocol, n_atoms: int = 4) -> tuple[np.ndarray, np.ndarray]:
    from sklearn.decomposition import MiniBatchDictionaryLearning

    x = _features(traces, protocol)
    mean = x.mean(axis=0)
    learner = MiniBatchDictionaryLearning(n_components=n_atoms, alpha=1e-6, batch_size=min(64, len(traces)),
                                          transform_algorithm="lasso_lars", transform_alpha=1e-6,
                                          random_state=0, max_iter=30)
    learner.fit(x - mean)
    return np.asarray(learner.components_), mean


def _codes(traces, protocol, atoms: np.ndarray, mean: np.ndarray) -> np.ndarray:
    from sklearn.decomposition import sparse_encode

    return sparse_encode(_features(traces, protocol) - mean, atoms, algorithm="lasso_lars", alpha=1e-6)


def _plots(rows: list[dict], histories) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    for ax, key, label in zip(axes, ("stress_ratio", "fv_fm", "qi", "true_D"),
                              ("stress ratio", "Fv/Fm after 25 s dark", "qI = Fm/Fm'' - 1 (60 s dark)",
                               "true D (inactivated PSII)")):
        data = [[r[key] for r in rows if r["history"] == h] for h in histories]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(histories) + 1), [h.replace("-", "\n") for h in histories], fontsize=8)
        ax.set_title(label)
    fig.tight_layout()
    p1 = ARTIFACTS / "histories_boxplots.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    colours = dict(zip(histories, ("k", "tab:green", "tab:red", "tab:orange", "tab:blue")))
    for ax, key, label in zip(axes, ("true_a0", "true_qE", "true_FvFm"),
                              ("true Calvin/PSI activation A", "true qE at the start", "true relaxed Fv/Fm")):
        for h in histories:
            sel = [r for r in rows if r["history"] == h]
            ax.scatter([r[key] for r in sel], [r["stress_ratio"] for r in sel], s=14, c=colours[h], label=h)
        ax.set_xlabel(label)
        ax.set_ylabel("stress ratio")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    p2 = ARTIFACTS / "histories_ratio_vs_truth.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [str(p1), str(p2)]


def run(args: list[str]) -> dict:
    from leafprobe.fluorescence import load_protocol
    from leafprobe.sim.physiology import STATES

    opt = _parse(args)
    proto = load_protocol("stress-v2")
    rows = [r for seed in opt.seeds for r in measure(STATES, opt.leaves, seed, proto)]
    table = {}
    for h in STATES:
        sel = [r for r in rows if r["history"] == h]
        stats = {}
        for k in SCALARS + tuple(f"true_{t}" for t in TRUTH):
            v = np.array([r[k] for r in sel], dtype=float)
            stats[k] = [round(float(np.nanmean(v)), 3), round(float(np.nanstd(v, ddof=1)), 3)]
        stats["n"] = len(sel)
        table[h] = stats
    lit = [r for r in rows if r["history"] != "dark-acclimated"]
    tracks = {
        "all_leaves": {t: _spearman(np.array([r["stress_ratio"] for r in rows]), np.array([r[f"true_{t}"] for r in rows]))
                       for t in TRUTH},
        "lit_leaves": {t: _spearman(np.array([r["stress_ratio"] for r in lit]), np.array([r[f"true_{t}"] for r in lit]))
                       for t in TRUTH},
        "lit_leaves_regression": _regression(lit),
        "photoinhibition_readouts": {k: _spearman(np.array([r[k] for r in rows], float),
                                                  np.array([r["true_FvFm"] for r in rows]))
                                     for k in ("stress_ratio", "fv_fm", "qi", "fvpp_fmpp")},
    }
    separation = {}
    for a, b in (("dark-acclimated", "high-light"), ("moderate-light", "high-light"),
                 ("high-light-recovery", "high-light")):
        ga = [r for r in rows if r["history"] == a]
        gb = [r for r in rows if r["history"] == b]
        separation[f"{a} vs {b}"] = {k: _cohen(np.array([r[k] for r in ga], float), np.array([r[k] for r in gb], float))
                                     for k in SCALARS}
    reference = measure(STATES, 12, 900, proto)
    atoms, mean = _fit_dictionary([r["trace"] for r in reference], proto)
    codes = _codes([r["trace"] for r in rows], proto, atoms, mean)
    out = {
        "protocol": proto.name,
        "seeds": opt.seeds,
        "leaves_per_history_per_seed": opt.leaves,
        "table": table,
        "tracks": tracks,
        "separation": separation,
        "classifier": classifier(rows, codes),
        "dictionary": {"atoms": int(atoms.shape[0]), "bins": int(atoms.shape[1]), "reference_traces": len(reference)},
        "flags": {h: sorted({f for r in rows if r["history"] == h for f in r["flags"]}) for h in STATES},
    }
    out["high_light_dark_adapted"] = _dark_adapted(opt.seeds, opt.leaves)
    if not opt.no_plots:
        out["plots"] = _plots(rows, STATES)
    return out
