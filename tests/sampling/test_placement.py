"""Placement of leaf-mounted sensors: the core (advise_placement) and `leafprobe advise`."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from leafprobe.artifacts import Leaf, LeavesFile, write_leaves
from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.errors import InputDataError
from leafprobe.fluorescence import analyze, analyze_trace, load_protocol
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sampling import advise_placement
from leafprobe.sampling._placement import _loss
from leafprobe.sim.physiology import sample_leaf_physiology
from leafprobe.sim.plants import PLANT_KINDS, generate_plant
from leafprobe.store import LEAVES, MEASUREMENTS, open_scan


def test_one_device_goes_to_the_typical_leaf_whose_locations_agree():
    leaves = [[0.30, 0.31], [0.50, 0.62, 0.38], [0.50, 0.501, 0.499], [0.70, 0.70]]
    p = advise_placement(leaves, 1)
    # leaves 1 and 2 both have mean 0.5 = the plant's; leaf 1's locations disagree
    assert p.leaves.tolist() == [2]
    assert p.locations.tolist() == [0]  # its value closest to the leaf mean
    assert p.chosen_mean == pytest.approx(0.5)


def test_two_devices_reproduce_mean_and_spread_and_failed_values_are_skipped():
    leaves = [[0.30, np.nan], [0.40], [0.45], [0.50], [0.55], [0.60], [0.70]]
    p = advise_placement(leaves, 2)
    assert abs(p.chosen_mean - p.plant_mean) < 0.02
    assert abs(p.chosen_spread - p.plant_spread) / p.plant_spread < 0.15
    assert p.locations.tolist() == [0, 0]


def test_greedy_search_on_large_plants_beats_random_subsets():
    rng = np.random.default_rng(0)
    leaves = [list(rng.normal(m, 0.01, 3)) for m in rng.normal(0.5, 0.1, 30)]
    p = advise_placement(leaves, 6)  # C(30, 6) = 593 775 subsets: greedy with swaps
    means = np.array([np.mean(v) for v in leaves])
    within = np.array([np.var(v, ddof=1) for v in leaves])
    rand = np.array([rng.choice(30, 6, replace=False) for _ in range(3000)])
    assert p.loss <= _loss(means, within, rand, means.mean(), means.std(ddof=1)).min()


def test_bad_requests_are_refused():
    with pytest.raises(InputDataError, match="between 1 and the 3"):
        advise_placement([[0.1], [0.2], [0.3]], 4)
    with pytest.raises(InputDataError, match="at least two"):
        advise_placement([[0.1], [np.nan]], 1)
    with pytest.raises(InputDataError, match="same mean"):
        advise_placement([[0.1], [0.1]], 1)


@pytest.mark.slow
def test_named_leaves_represent_the_twin_plant_better_than_random_leaves():
    """16 twin plants of every kind (``generate_plant``: light histories, within-leaf gradients),
    each leaf measured at the probe's 5 locations by the real trace model (pose errors included);
    truth = the leaf's noise-free stress ratio averaged over a 3 x 3 grid of the leaf. Three devices
    against every choice of three of the measured (reachable) leaves."""
    proto = load_protocol("stress")
    rng = np.random.default_rng(17)

    def ratio(tr) -> float:
        return float(analyze_trace(tr, proto).parameters["stress_ratio"])

    uvs = ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (-0.5, 0.0), (0.0, -0.5))
    grid = [(u, v) for u in (-0.75, 0.0, 0.75) for v in (-0.75, 0.0, 0.75)]
    err_adv, err_rand, better = [], [], 0
    for seed in range(2000, 2016):
        plant = generate_plant(PLANT_KINDS[seed % len(PLANT_KINDS)], seed=seed, leaves=8)
        phys = [lf.physiology for lf in plant.leaves]
        truth = np.array([np.mean([ratio(simulate_trace(p, proto, location=uv, noise=0.0)) for uv in grid])
                          for p in phys])
        measured = [[ratio(simulate_trace(p, proto, location=uv, rng=rng, gap_m=rng.uniform(0.001, 0.004),
                                          angle_rad=rng.uniform(0, 0.3))) for uv in uvs] for p in phys]
        M, B = truth.mean(), truth.std(ddof=1)
        chosen = truth[advise_placement(measured, 3).leaves]
        err_adv.append((abs(chosen.mean() - M), abs(chosen.std(ddof=1) - B) / B))
        t = truth[np.array(list(itertools.combinations(range(truth.size), 3)))]
        err_rand.append((np.abs(t.mean(1) - M).mean(), (np.abs(t.std(1, ddof=1) - B) / B).mean()))
        better += err_adv[-1][0] < err_rand[-1][0] and err_adv[-1][1] < err_rand[-1][1]
    adv, rnd = np.mean(err_adv, 0), np.mean(err_rand, 0)
    assert adv[0] < 0.5 * rnd[0] and adv[1] < 0.5 * rnd[1], (adv, rnd)
    assert better >= 14, better  # and on (almost) every plant, not only on average


def _analysed_scan(path):
    scan = open_scan(path, create=True)
    rng = np.random.default_rng(5)
    proto = load_protocol("stress")
    centroids = {}
    for leaf_id, history in enumerate(("dark-acclimated", "high-light", "shade", "moderate-light", "dark-acclimated")):
        leaf = sample_leaf_physiology(history, rng)
        centroids[leaf_id] = [0.30 + 0.02 * leaf_id, 0.35, -0.20]
        for k, uv in enumerate(((0.0, 0.0), (0.5, 0.0))):
            tr = simulate_trace(leaf, proto, location=uv, rng=rng)
            scan.append_file(MEASUREMENTS, f"leaf{leaf_id}_loc{k}", tr.to_json().encode(), "json", {
                "leaf_id": leaf_id, "location": k, "offset_m": [0.002 * k, 0.0, 0.0], "protocol": "stress"})
    with scan.write_fileset(LEAVES) as w:
        write_leaves(w, LeavesFile(leaves=[Leaf(id=i, centroid_m=c, normal=[0, 0, 1], area_m2=1e-3)
                                           for i, c in centroids.items()]))
    analyze(scan, Config())
    return scan


def test_advise_cli_names_leaves_points_and_reasons(tmp_path):
    scan_path = tmp_path / "db" / "plant-1"
    _analysed_scan(scan_path)
    runner = CliRunner()
    r = runner.invoke(app, ["advise", str(scan_path), "--devices", "2", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["devices"] == 2 and doc["measured_leaves"] == 5 and len(doc["leaves"]) == 2
    for lf in doc["leaves"]:
        assert lf["leaf_id"] in range(5) and lf["location"] in (0, 1)
        assert lf["point_mm"][0] == pytest.approx(1000 * (0.30 + 0.02 * lf["leaf_id"]) + 2.0 * lf["location"])
        assert "percentile" in lf["reason"] and "mean and spread" in lf["reason"]
    assert abs(doc["chosen"]["mean"] - doc["plant"]["mean"]) < 0.5 * doc["plant"]["between_leaf_sd"]
    r = runner.invoke(app, ["advise", str(scan_path), "--devices", "2"])
    assert r.exit_code == 0 and r.output.count("leaf ") >= 2 and " mm: " in r.output
    r = runner.invoke(app, ["advise", str(scan_path), "--devices", "9"])
    assert r.exit_code == 2 and "between 1 and the 5 measured leaves" in r.output
    r = runner.invoke(app, ["advise", str(tmp_path / "db" / "nope"), "--devices", "1"])
    assert r.exit_code == 2 and r.output.startswith("error:")
