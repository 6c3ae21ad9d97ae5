import itertools

import numpy as np
import pytest

from leafprobe.planning import solve_order
from leafprobe.planning._order import held_karp, improve, nearest_neighbour, tour_cost


def _cost(n, seed):
    p = np.random.default_rng(seed).uniform(0, 1, (n + 1, 2))
    return np.linalg.norm(p[:, None] - p[None], axis=2)


@pytest.mark.parametrize("seed", range(4))
def test_held_karp_is_exact(seed):
    c = _cost(7, seed)
    best = min(tour_cost(c, list(p)) for p in itertools.permutations(range(1, 8)))
    order = held_karp(c)
    assert sorted(order) == list(range(1, 8))
    assert tour_cost(c, order) == pytest.approx(best)


def test_local_search_improves_and_keeps_every_leaf():
    c = _cost(25, 5)
    start = list(range(1, 26))
    out = improve(c, start)
    assert sorted(out) == start
    assert tour_cost(c, out) < tour_cost(c, start)
    nn = nearest_neighbour(c)
    assert tour_cost(c, improve(c, nn)) <= tour_cost(c, nn) + 1e-12
    big = solve_order(c, exact_max=10, baseline=start)
    assert sorted(big) == start
    assert tour_cost(c, big) <= min(tour_cost(c, out), tour_cost(c, improve(c, nn))) + 1e-9
    # no 2-opt move improves the result (local optimum)
    n = len(big)
    for i, j in itertools.combinations(range(n + 1), 2):
        cand = big[:i] + big[i:j][::-1] + big[j:]
        assert tour_cost(c, cand) >= tour_cost(c, big) - 1e-9


def test_trivial_sizes():
    assert held_karp(np.zeros((1, 1))) == []
    assert held_karp(np.zeros((2, 2))) == [1]
    assert solve_order(np.zeros((3, 3))) in ([1, 2], [2, 1])
