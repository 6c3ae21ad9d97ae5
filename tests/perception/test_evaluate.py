"""Matching found leaves to the truth: exact counts and errors on hand-made lists."""

from __future__ import annotations

import numpy as np
import pytest

from leafprobe.errors import FilesetMissingError
from leafprobe.perception._evaluate import EVALUATION_KEYS, match_leaves, point_leaf_from_mesh


def _leaf(i, c, n=(0, 0, 1), area=1e-3):
    return {"id": i, "centroid_m": list(c), "normal": list(n), "area_m2": area}


def test_hungarian_match_counts_and_errors():
    truth = [_leaf(0, (0, 0, 0)), _leaf(1, (0.05, 0, 0)), _leaf(2, (0.1, 0, 0)),
             _leaf(3, (0.2, 0, 0), area=1e-4)]  # leaf 3 is below 4 cm2
    s = np.sin(np.radians(10))
    found = [_leaf(0, (0.049, 0, 0)), _leaf(1, (0.002, 0, 0), n=(s, 0, np.cos(np.radians(10)))),
             _leaf(2, (0.5, 0, 0)), _leaf(3, (0.2, 0.001, 0))]
    r = match_leaves(found, truth)
    assert list(r)[:10] == list(EVALUATION_KEYS)
    assert r["leaves_true"] == 3 and r["leaves_found"] == 4 and r["matched"] == 2
    assert r["precision"] == pytest.approx(3 / 4)  # the match to the small leaf is no false positive
    assert r["recall"] == pytest.approx(2 / 3)
    assert r["f1"] == pytest.approx(2 * 0.75 * (2 / 3) / (0.75 + 2 / 3))
    assert r["centroid_error_mm_median"] == pytest.approx(1.5)
    assert r["centroid_error_mm_max"] == pytest.approx(2.0)
    assert r["normal_error_deg_max"] == pytest.approx(10.0)
    assert r["normal_error_deg_median"] == pytest.approx(5.0)


def test_flipped_normal_is_180_degrees_and_far_is_no_match():
    r = match_leaves([_leaf(0, (0, 0, 0.001), n=(0, 0, -1))], [_leaf(0, (0, 0, 0))])
    assert r["normal_error_deg_max"] == pytest.approx(180.0)
    r = match_leaves([_leaf(0, (0.016, 0, 0))], [_leaf(0, (0, 0, 0))])
    assert r["matched"] == 0 and r["f1"] == 0.0 and r["centroid_error_mm_median"] is None


def test_empty_lists():
    r = match_leaves([], [_leaf(0, (0, 0, 0))])
    assert r["recall"] == 0.0 and r["precision"] == 0.0
    r = match_leaves([], [])
    assert r["f1"] == 1.0


def test_point_labels_from_mesh():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    out = point_leaf_from_mesh([[0.2, 0.2, 0.1], [5.2, 5.2, 0]], v, f, [-1, 4])
    assert out.tolist() == [-1, 4]


def test_real_scan_has_no_ground_truth(tmp_path):
    from leafprobe.perception._evaluate import evaluate
    from leafprobe.store import open_scan

    scan = open_scan(tmp_path / "db" / "real", create=True)
    with scan.write_fileset("leaves") as w:
        w.write_raw("leaves", b"[]", "json")
    with pytest.raises(FilesetMissingError, match="simulated scan"):
        evaluate(scan)
