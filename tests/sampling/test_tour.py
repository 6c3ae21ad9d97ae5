"""The tour of the leaves still to visit, re-solved at each decision (leafprobe.sampling)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from leafprobe.errors import InputDataError
from leafprobe.sampling import Prior, SamplingPlan, decide, open_tour

PRIOR = Prior(mean=0.5, between_sd=0.1, within_sd=0.01)


def _length(start: np.ndarray, pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(np.vstack([start, pts]), axis=0), axis=1).sum())


@pytest.mark.parametrize("seed", range(6))
def test_open_tour_is_as_short_as_the_best_order_on_small_sets(seed):
    rng = np.random.default_rng(seed)
    start, pts = rng.uniform(0, 0.3, 3), rng.uniform(0, 0.3, (7, 3))
    order, length = open_tour(start, pts)
    assert sorted(order.tolist()) == list(range(7))
    assert length == pytest.approx(_length(start, pts[order]))
    best = min(_length(start, pts[list(p)]) for p in itertools.permutations(range(7)))
    assert length <= best * 1.02  # 2-opt: the optimum here, or within 2 % of it


def test_open_tour_of_nothing_and_bad_points():
    order, length = open_tour([0, 0, 0], np.zeros((0, 3)))
    assert order.size == 0 and length == 0.0
    with pytest.raises(InputDataError, match="finite"):
        open_tour([0, 0, 0], [[np.nan, 0, 0]])


def _line(xs: list[float]) -> np.ndarray:
    pos = np.zeros((len(xs), 1, 3))
    pos[:, 0, 0] = xs
    return pos


def test_policy_goes_first_where_the_tour_starts_not_to_the_nearest_leaf():
    # sensor at x = 0, one leaf 9 cm to the left, four 9 .. 36 cm to the right, every leaf as
    # informative: nearest-first would go right and come back (36 + 46 cm); the tour goes left
    # first (9 + 46 cm), and the decision carries that order
    xs = [-0.09, 0.08, 0.17, 0.26, 0.35]
    plan = SamplingPlan(_line(xs), PRIOR, target="spread", sensor_s=1.0, speed_m_s=0.05, leaf_switch_s=0.0)
    d = decide(plan, [], [], [], at_m=[0.0, 0.0, 0.0], at_leaf=-1)
    assert d.leaf == 0
    assert d.tour == (0, 1, 2, 3, 4)
    assert d.tour_m == pytest.approx(0.09 + 0.44)
    assert d.cost_s == pytest.approx(1.0 + 0.09 / 0.05)


def test_each_decision_replans_the_remaining_leaves_from_where_the_sensor_is():
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 0.2, (8, 1, 3))
    plan = SamplingPlan(pos, PRIOR, target="spread", sensor_s=1.0, speed_m_s=0.05, leaf_switch_s=0.0)
    li, lo, y = [], [], []
    at = np.zeros(3)
    for _ in range(8):
        d = decide(plan, li, lo, y, at_m=at, at_leaf=-1 if not li else li[-1])
        assert not d.stop
        left = sorted(set(range(8)) - set(li))
        assert d.tour[0] == d.leaf and sorted(d.tour) == left  # every open leaf once, the chosen first
        rest = np.array(d.tour[1:], dtype=int)
        assert d.tour_m == pytest.approx(np.linalg.norm(pos[d.leaf, 0] - at) + open_tour(pos[d.leaf, 0], pos[rest, 0])[1])
        li.append(d.leaf)
        lo.append(0)
        y.append(0.5 + 0.1 * rng.standard_normal())
        at = pos[d.leaf, 0]
    assert decide(plan, li, lo, y, at_m=at).stop
