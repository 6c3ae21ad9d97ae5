"""Leaf order: a travelling-salesman tour over the planner's own path lengths (``robotics.md`` §8.2).

Node 0 is the depot (the start, and the end when the plan returns home); nodes 1..n are leaves.
``cost[i, j]`` is the length (or time) of the planned move from node i's exit to node j's entry.
For an open plan (no return), set ``cost[:, 0] = 0``.

- :func:`held_karp`: exact dynamic programme, O(2^n n^2); used up to ``exact_max`` leaves.
- :func:`improve`: 2-opt and Or-opt (moving runs of 1-3 leaves) until no move improves, started
  from the nearest-neighbour tour and from the caller's baseline; the best tour wins.
"""

from __future__ import annotations


import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["tour_cost", "held_karp", "nearest_neighbour", "improve", "solve_order"]


def tour_cost(cost: NDArray[np.float64], order: list[int]) -> float:
    """Cost of depot -> order[0] -> ... -> order[-1] -> depot (node 0)."""
    nodes = [0, *order, 0]
    return float(sum(cost[a, b] for a, b in zip(nodes[:-1], nodes[1:])))


def held_karp(cost: NDArray[np.float64]) -> list[int]:
    """Exact optimal visiting order (leaf node indices 1..n) of the closed tour from node 0."""
    c = np.asarray(cost, dtype=float)
    n = len(c) - 1
    if n <= 0:
        return []
    if n == 1:
        return [1]
    full = (1 << n) - 1
    dp = np.full((1 << n, n), np.inf)
    parent = np.full((1 << n, n), -1, dtype=np.int64)
    for j in range(n):
        dp[1 << j, j] = c[0, j + 1]
    leaf = c[1:, 1:]
    for mask in range(1, full + 1):
        row = dp[mask]
        if not np.isfinite(row).any():
            continue
        # best predecessor k (in mask) for every next leaf j
        tot = row[:, None] + leaf
        best_k = np.argmin(tot, axis=0)
        best = tot[best_k, np.arange(n)]
        for j in range(n):
            if mask & (1 << j):
                continue
            m2 = mask | (1 << j)
            if best[j] < dp[m2, j]:
                dp[m2, j] = best[j]
                parent[m2, j] = best_k[j]
    last = int(np.argmin(dp[full] + c[1:, 0]))
    order = []
    mask = full
    j = last
    while j >= 0:
        order.append(j + 1)
        pj = int(parent[mask, j])
        mask ^= 1 << j
        j = pj
    return order[::-1]


def nearest_neighbour(cost: NDArray[np.float64]) -> list[int]:
    """Greedy tour from the depot."""
    n = len(cost) - 1
    left = set(range(1, n + 1))
    order, cur = [], 0
    while left:
        nxt = min(left, key=lambda j: cost[cur, j])
        order.append(nxt)
        left.remove(nxt)
        cur = nxt
    return order


def improve(cost: NDArray[np.float64], order: list[int], *, max_rounds: int = 100) -> list[int]:
    """2-opt and Or-opt local search on a tour (first improvement, until a local optimum).

    Moves are scored by their cost change (leaf-to-leaf costs are assumed symmetric, as the
    planner's are; moves touching the depot are scored exactly even when ``cost[:, 0]`` differs
    from ``cost[0, :]``) and every accepted move is re-checked on the full tour cost.
    """
    c = np.asarray(cost, dtype=float)
    cl = c.tolist()
    best = list(order)
    best_cost = tour_cost(c, best)
    n = len(best)
    for _ in range(max_rounds):
        improved = False
        # 2-opt: reverse best[i:j]
        for i in range(n - 1):
            for j in range(i + 2, n + 1):
                a = best[i - 1] if i > 0 else 0
                b = best[j] if j < n else 0
                x, y = best[i], best[j - 1]
                delta = cl[a][y] + cl[x][b] - cl[a][x] - cl[y][b]
                if delta < -1e-12:
                    cand = best[:i] + best[i:j][::-1] + best[j:]
                    cc = tour_cost(c, cand)
                    if cc < best_cost - 1e-12:
                        best, best_cost, improved = cand, cc, True
        # Or-opt: move a run of 1-3 leaves elsewhere (either direction)
        for run in (1, 2, 3):
            i = 0
            while i <= len(best) - run:
                seg = best[i:i + run]
                prev = best[i - 1] if i > 0 else 0
                nxt = best[i + run] if i + run < n else 0
                rest = best[:i] + best[i + run:]
                gain = cl[prev][seg[0]] + cl[seg[-1]][nxt] - cl[prev][nxt]
                moved = False
                for k in range(len(rest) + 1):
                    if k == i:
                        continue
                    u = rest[k - 1] if k > 0 else 0
                    v = rest[k] if k < len(rest) else 0
                    for sg in (seg, seg[::-1]):
                        delta = cl[u][sg[0]] + cl[sg[-1]][v] - cl[u][v] - gain
                        if delta < -1e-12:
                            cand = rest[:k] + sg + rest[k:]
                            cc = tour_cost(c, cand)
                            if cc < best_cost - 1e-12:
                                best, best_cost, improved, moved = cand, cc, True, True
                                break
                    if moved:
                        break
                i += 1
        if not improved:
            break
    return best


def solve_order(cost: ArrayLike, *, exact_max: int = 11, baseline: list[int] | None = None) -> list[int]:
    """Visiting order (leaf node indices 1..n) minimising the tour cost.

    Parameters
    ----------
    cost : (n + 1, n + 1) array_like
        Move costs, node 0 the depot; ``inf`` for impossible moves.
    exact_max : int
        Largest n solved exactly (Held-Karp); beyond, 2-opt + Or-opt from the nearest-neighbour
        tour and from ``baseline``.
    baseline : list of int, optional
        A tour to start the local search from as well (e.g. the azimuth order).
    """
    c = np.asarray(cost, dtype=float)
    c = np.where(np.isfinite(c), c, 1e6)  # impossible moves: large but comparable
    n = len(c) - 1
    if n <= exact_max:
        return held_karp(c)
    starts = [nearest_neighbour(c)]
    if baseline is not None:
        starts.append(list(baseline))
    tours = [improve(c, s) for s in starts]
    return min(tours, key=lambda t: tour_cost(c, t))
