"""Measurements that did not measure a leaf are kept on record but left out of the leaf means."""

from __future__ import annotations

import pytest

from leafprobe.fluorescence._aggregate import aggregate_leaves


def _m(loc, sr, flags=()):
    return {"leaf_id": 3, "location_index": loc, "parameters": {"stress_ratio": sr}, "flags": list(flags), "error": None}


def test_low_signal_measurements_are_rejected_from_the_statistics():
    leaf = aggregate_leaves([_m(0, 0.2), _m(1, 0.3), _m(2, 0.9, ["low_signal"])])[0]
    assert leaf["n"] == 2 and leaf["n_rejected"] == 1 and leaf["n_failed"] == 0
    assert leaf["parameters"]["stress_ratio"]["mean"] == pytest.approx(0.25)
    assert leaf["flags"] == {"low_signal": 1}


def test_a_leaf_measured_only_off_leaf_has_no_value():
    leaf = aggregate_leaves([_m(0, 0.9, ["low_signal"])])[0]
    assert leaf["n"] == 0 and leaf["n_rejected"] == 1
    assert leaf["parameters"] == {}
