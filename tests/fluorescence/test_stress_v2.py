"""The `stress-v2` protocol: a measured Fo' at the start of the final dark and an Fm'' flash at
its end (the qE/qI split), within the Ambit's limits."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.devices.ambit._segments import MAX_POINTS, MAX_SEGMENTS, encode_protocol
from leafprobe.fluorescence import FluorescenceProtocol, analyze_trace, load_protocol
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sim.leaf_model import fluorescence_yield, simulate_states
from leafprobe.sim.physiology import sample_leaf_physiology


@pytest.fixture(scope="module")
def v2():
    return load_protocol("stress-v2")


def test_fits_one_ambit_run_with_far_red_for_fo_prime(v2):
    runs = encode_protocol(v2)
    assert len(runs) == 1 and runs[0].points <= MAX_POINTS and len(runs[0].segments) <= MAX_SEGMENTS
    segs = runs[0].segments
    k = v2.phase_index("dark2a")
    assert (segs[k].type, segs[k].farred) == (1, 1)  # the Ambit's far-red LED, type-1 segment
    assert all(s.farred == 0 for i, s in enumerate(segs) if i != k)
    assert FluorescenceProtocol.from_dict(v2.to_dict()) == v2


def test_far_red_drains_the_plastoquinone_pool(v2):
    leaf = sample_leaf_physiology("high-light", np.random.default_rng(7))
    d = v2.to_dict()
    del d["phases"][v2.phase_index("dark2a")]["far_red"]
    without = FluorescenceProtocol.from_dict(d)
    k = v2.phase_index("dark2a")
    q_fr = simulate_states(leaf, v2)["Q"]
    q_no = simulate_states(leaf, without)["Q"]
    ph = simulate_states(leaf, v2)["phase"]
    assert q_fr[ph == k][3] < 0.5 * q_no[ph == k][3]
    assert [p.name for p in v2.phases[:4]] == [p.name for p in load_protocol("stress").phases[:4]]


@pytest.mark.parametrize("history", ["dark-acclimated", "high-light"])
def test_measured_fo_prime_and_the_qe_qi_split(v2, history):
    leaf = sample_leaf_physiology(history, np.random.default_rng(7))
    s = simulate_states(leaf, v2)
    p = s["params"]
    k2 = v2.phase_index("dark2a")
    i0 = int(np.flatnonzero(s["phase"] == k2)[0])
    fo_prime_true = fluorescence_yield(0.0, s["N"][i0], s["D"][i0], p["k_p"], p["k_q"])
    res = analyze_trace(simulate_trace(leaf, v2, noise=0.0, gap_m=0.0015))
    par = res.parameters
    assert res.fo_prime_source == "measured"
    scale = 50000.0 / (1 + (1.5 / 2.5) ** 2) * p["fm_rel"]  # the sensor's counts per unit yield
    assert par["fo_prime"] / scale == pytest.approx(fo_prime_true, rel=0.05)
    assert par["npq_t"] is not None and par["qe"] is not None and par["qi"] is not None
    assert par["qe"] + par["qi"] == pytest.approx(par["npq"], abs=1e-9)
    # qI as measured = the quenching not relaxed at the Fm'' flash, against the flash-1 Fm
    k1, k3 = v2.phase_index("flash1"), v2.phase_index("flash3")
    peak = lambda k: s["yield"][s["phase"] == k].max()  # noqa: E731
    assert par["qi"] == pytest.approx(peak(k1) / peak(k3) - 1, abs=0.02)
    if history == "dark-acclimated":
        # 60 s of dark relaxes only part of the NPQ built at 400 µE: "qI" here still holds the
        # qE tail; it is not photoinhibition (D = 0), which is why the docs call it an upper bound
        assert 0 < par["qi"] < par["npq"] and par["qe"] > 0.1
        assert leaf["D"] < 0.01 and "npq_quenched_fm" not in res.flags
    else:
        # the leaf's Fm after 25 s dark still carried qE: Fm'' recovers above it, qI < 0, flagged
        assert par["fm_pp"] > par["fm"] and par["qi"] < 0
        assert "npq_quenched_fm" in res.flags
