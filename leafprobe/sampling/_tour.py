"""The order of the leaves still to visit, as an open tour from where the robot is.

:func:`open_tour` solves it: nearest neighbour from the start, then 2-opt (reverse the stretch of
the path between two of its edges whenever that shortens it) and or-opt (move one point to
another place in the path) until neither helps. The tour is
open (it ends at its last point, the robot does not come back) and its length is the sum of the
straight-line hops, metres. Each 2-opt pass scores every reversal at once (numpy).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import InputDataError

__all__ = ["open_tour"]


def _two_opt(d: NDArray[np.float64], path: NDArray[np.int64]) -> NDArray[np.int64]:
    """Improve an open path over the distance matrix ``d`` (node 0 = the start, kept first)."""
    n = path.size
    if n < 3:
        return path
    i, j = np.triu_indices(n, 1)
    keep = i >= 1  # the start never moves
    i, j = i[keep], j[keep]
    for _ in range(4 * n * n):
        p = path
        nxt = np.where(j + 1 < n, p[np.minimum(j + 1, n - 1)], -1)
        old = d[p[i - 1], p[i]] + np.where(nxt >= 0, d[p[j], np.maximum(nxt, 0)], 0.0)
        new = d[p[i - 1], p[j]] + np.where(nxt >= 0, d[p[i], np.maximum(nxt, 0)], 0.0)
        gain = old - new
        b = int(np.argmax(gain))
        if gain[b] <= 1e-12:
            break
        path = np.concatenate([p[: i[b]], p[i[b]: j[b] + 1][::-1], p[j[b] + 1:]])
    return path


def _relocate(d: NDArray[np.float64], path: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """The open path with the one point moved that shortens it most, or None if no move helps."""
    n = path.size
    best, move = 1e-12, None
    for a in range(1, n):
        p = path
        nxt = p[a + 1] if a + 1 < n else -1
        saved = d[p[a - 1], p[a]] + (d[p[a], nxt] - d[p[a - 1], nxt] if nxt >= 0 else 0.0)
        rest = np.delete(p, a)
        # put it after rest[b] (b = 0 .. n - 2), before rest[b + 1] when there is one
        after = rest[1:]
        cost = d[rest, p[a]] + np.append(d[p[a], after] - d[rest[:-1], after], 0.0)
        b = int(np.argmin(cost))
        if saved - cost[b] > best:
            best, move = saved - cost[b], np.insert(rest, b + 1, p[a])
    return move


def open_tour(start_m: ArrayLike, points_m: ArrayLike) -> tuple[NDArray[np.int64], float]:
    """The shortest open tour (heuristic) from ``start_m`` through every point.

    Parameters
    ----------
    start_m : (3,) array_like
        Where the robot is, metres (world frame).
    points_m : (N, 3) array_like
        The points to visit, metres (world frame); N may be 0.

    Returns
    -------
    order : (N,) int ndarray
        Indices into ``points_m`` in visiting order.
    length_m : float
        Length of the tour (start to the last point), metres.

    Raises
    ------
    InputDataError
        A point or the start that is not finite, or wrong shapes.

    Examples
    --------
    >>> order, length = open_tour([0, 0, 0], [[3, 0, 0], [1, 0, 0], [2, 0, 0]])
    >>> order.tolist(), round(length, 6)
    ([1, 2, 0], 3.0)
    """
    start = np.asarray(start_m, dtype=float).reshape(-1)
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3) if np.size(points_m) else np.zeros((0, 3))
    if start.shape != (3,) or not np.isfinite(start).all() or not np.isfinite(pts).all():
        raise InputDataError("a tour needs a finite start (3,) and finite points (N, 3), metres")
    nodes = np.vstack([start, pts])
    d = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    n = nodes.shape[0]
    path = [0]
    left = np.ones(n, dtype=bool)
    left[0] = False
    for _ in range(n - 1):
        row = np.where(left, d[path[-1]], np.inf)
        k = int(np.argmin(row))
        path.append(k)
        left[k] = False
    best = _two_opt(d, np.array(path, dtype=np.int64))
    for _ in range(4 * n):
        moved = _relocate(d, best)
        if moved is None:
            break
        best = _two_opt(d, moved)
    length = float(d[best[:-1], best[1:]].sum())
    return best[1:] - 1, length
