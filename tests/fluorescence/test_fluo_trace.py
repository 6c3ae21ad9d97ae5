"""The Trace type and its file formats (leafprobe JSON, ambit.trace/3, CSV, MultispeQ)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from leafprobe.errors import TraceError
from leafprobe.fluorescence import Trace, parse_trace, read_trace
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sim.physiology import sample_leaf_physiology


@pytest.fixture(scope="module")
def sim_trace(stress):
    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(5))
    return simulate_trace(leaf, stress, rng=np.random.default_rng(6)).with_metadata(leaf_id=3, location=[0.5, 0.5])


def _same(a: Trace, b: Trace) -> None:
    assert np.allclose(a.time_s, b.time_s, atol=1e-6)
    assert np.array_equal(a.fluorescence, b.fluorescence)
    assert np.array_equal(a.actinic_umol, b.actinic_umol)
    assert (a.phase is None and b.phase is None) or np.array_equal(a.phase, b.phase)


def test_leafprobe_json_round_trip(sim_trace, tmp_path):
    text = sim_trace.to_json()
    assert json.loads(text)["schema"] == "leafprobe.trace/1"
    again = Trace.from_json(text)
    _same(sim_trace, again)
    assert again.protocol == "stress" and again.metadata["leaf_id"] == 3
    f = tmp_path / "t.json"
    f.write_text(text)
    _same(read_trace(f), sim_trace)


def test_nan_survives_json_as_null():
    tr = Trace(time_s=[0.0, 1.0], fluorescence=[1.0, np.nan])
    again = Trace.from_json(tr.to_json())
    assert np.isnan(again.fluorescence[1])


def test_csv_round_trip(sim_trace):
    again = parse_trace(sim_trace.to_csv())
    _same(sim_trace, again)


def test_plain_two_column_csv_without_header():
    tr = parse_trace("0,100\n0.1,110\n0.2,120\n")
    assert np.allclose(tr.time_s, [0, 0.1, 0.2]) and np.allclose(tr.fluorescence, [100, 110, 120])
    assert np.all(np.isnan(tr.actinic_umol)) and tr.phase is None


def test_ambit_round_trip_takes_actinic_from_the_protocol(sim_trace, stress):
    data = sim_trace.to_ambit_dict()
    assert data["schema"] == "ambit.trace/3"
    assert [s["pulses"] for s in data["protocol"]["segments"]] == stress.points()
    again = Trace.from_ambit_json(json.dumps(data), protocol=stress)
    _same(sim_trace, again)
    # without a protocol the actinic intensities are unknown, not invented
    bare = Trace.from_ambit_json(data)
    assert np.all(np.isnan(bare.actinic_umol)) and np.array_equal(bare.phase, sim_trace.phase)


def test_ambit_regular_series_t0_dt():
    data = {"schema": "ambit.trace/3", "protocol": {"segments": [{"pulses": 2, "freq": 10, "actinic": 0},
                                                                 {"pulses": 3, "freq": 100, "actinic": 255}]},
            "series": {"fluo_630_signal": {"u": "count", "t0": 0, "dt": 0.0854, "v": [1, 2, 3, 4, 5]},
                       "fluo_630_ref": {"u": "count", "t0": 0, "dt": 0.0854, "v": [9, 9, 9, 9, 9]}}}
    tr = parse_trace(json.dumps(data))
    assert np.allclose(tr.time_s, 0.0854 * np.arange(5))
    assert list(tr.phase) == [0, 0, 1, 1, 1] and "fluo_630_ref" in tr.extra


def test_multispeq_json_and_csv_agree(shared_data):
    folder = shared_data / "multispeq-example-trace"
    a = read_trace(folder / "trace.json")
    b = read_trace(folder / "trace.csv")
    assert len(a) == len(b) == 90
    assert np.array_equal(a.fluorescence, b.fluorescence)
    assert np.allclose(a.time_s, b.time_s)
    assert list(np.bincount(a.phase)) == [20, 50, 20]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"time_s": [0, 1, 2], "fluorescence": [1, 2]}, "3 times but 2"),
        ({"time_s": [0, 2, 1], "fluorescence": [1, 2, 3]}, "increase strictly"),
        ({"time_s": [], "fluorescence": []}, "empty"),
        ({"time_s": [[0, 1]], "fluorescence": [[1, 2]]}, "1-D"),
        ({"time_s": [0, 1], "fluorescence": [1, 2], "phase": [0]}, "phase must be 2 integers"),
    ],
)
def test_malformed_traces_are_refused(kwargs, message):
    with pytest.raises(TraceError, match=message):
        Trace(**kwargs)


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"schema": "other/1"}', "unknown JSON trace"),
        ('{"schema": "leafprobe.trace/1", "time_s": [0]}', "missing key 'fluorescence'"),
        ('{"schema": "ambit.trace/3", "series": {}}', "fluo_630_signal"),
        ("{not json", "not valid JSON"),
        ("when,what\n1,2\n", "needs a time column"),
        ("time_s,fluorescence\n0,abc\n", "non-numeric"),
    ],
)
def test_bad_files_give_clear_errors(content, message):
    with pytest.raises(TraceError, match=message):
        parse_trace(content)


def test_missing_file(tmp_path):
    with pytest.raises(TraceError, match="does not exist"):
        read_trace(tmp_path / "nope.json")


def test_phases_of_a_headerless_device_csv_follow_the_sample_counts(light_curve):
    """A 2-column CSV of a complete light-curve run: the 22 phases are found by sample count
    (the nominal durations drift by > 1 s from the device timing over the run)."""
    from leafprobe.fluorescence._parameters import phase_indices

    leaf = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
    tr = simulate_trace(leaf, light_curve, rng=np.random.default_rng(1))
    text = "\n".join(f"{t:.5f},{f:g}" for t, f in zip(tr.time_s, tr.fluorescence))
    bare = parse_trace(text)
    assert bare.phase is None
    idx = phase_indices(bare, light_curve)
    assert np.array_equal(np.concatenate([np.full(i.size, k) for k, i in enumerate(idx)]), tr.phase)
