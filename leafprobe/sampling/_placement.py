"""Where to mount N leaf sensors so that they represent the plant: from a measured map.

Given each leaf's measured values of the indicator (its locations), choose N leaves whose means
reproduce the plant's mean ``M`` and between-leaf spread ``B`` (sd of the leaf means, ddof 1):
the subset S minimises::

    loss(S) = ((mean_S - M) / B)² + ((sd_S - B) / B)² + mean_{i∈S}(w_i) / B²

(the spread term only for N >= 2; ``w_i`` the leaf's within-leaf variance, so that a leaf whose
locations disagree, which one fixed sensor would represent badly, is avoided). Every subset is
scored when there are at most :data:`EXHAUSTIVE_MAX` of them, otherwise a local search (single swaps until
none helps) from the quantile-spread choice and :data:`RESTARTS` seeded random choices. On each chosen leaf the point is the measured location
whose value is closest to the leaf's mean.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import InputDataError

__all__ = ["Placement", "advise_placement", "EXHAUSTIVE_MAX"]

#: Largest number of subsets scored exhaustively.
EXHAUSTIVE_MAX = 200_000
#: Random starts of the local search beyond :data:`EXHAUSTIVE_MAX` subsets.
RESTARTS = 30


@dataclass(frozen=True)
class Placement:
    """The advice.

    Parameters
    ----------
    leaves : (N,) int ndarray
        Indices of the chosen leaves (into the input), sorted by their mean.
    locations : (N,) int ndarray
        On each chosen leaf, the index of the chosen location (into that leaf's values).
    leaf_means, leaf_within_sd : (L,) ndarray
        Every leaf's mean and within-leaf sd (0 for a leaf with one value).
    plant_mean, plant_spread : float
        M and B of the whole measured plant.
    chosen_mean, chosen_spread : float
        The same from the chosen leaves (spread NaN for one leaf).
    loss : float
        The minimised loss (module docstring).
    """

    leaves: NDArray[np.int64]
    locations: NDArray[np.int64]
    leaf_means: NDArray[np.float64]
    leaf_within_sd: NDArray[np.float64]
    plant_mean: float
    plant_spread: float
    chosen_mean: float
    chosen_spread: float
    loss: float


def _loss(means: NDArray, within_var: NDArray, subsets: NDArray, M: float, B: float) -> NDArray:
    m = means[subsets]
    out = ((m.mean(-1) - M) / B) ** 2 + within_var[subsets].mean(-1) / B**2
    if subsets.shape[-1] >= 2:
        out = out + ((m.std(-1, ddof=1) - B) / B) ** 2
    return out


def _swap_search(means: NDArray, within: NDArray, start: NDArray, M: float, B: float) -> tuple[NDArray, float]:
    best = np.asarray(start, dtype=np.int64)
    n, L = best.size, means.size
    current = float(_loss(means, within, best[None], M, B)[0])
    while True:
        outside = np.setdiff1d(np.arange(L), best)
        cands = np.repeat(best[None], n * outside.size, 0)
        cands[np.arange(cands.shape[0]), np.repeat(np.arange(n), outside.size)] = np.tile(outside, n)
        losses = _loss(means, within, cands, M, B)
        j = int(np.argmin(losses))
        if losses[j] >= current - 1e-12:
            return best, current
        best, current = cands[j], float(losses[j])


def advise_placement(leaf_values: list[ArrayLike], n_devices: int) -> Placement:
    """Choose ``n_devices`` leaves (and a point on each) that represent the plant.

    Parameters
    ----------
    leaf_values : list of (K_i,) array_like
        The indicator at each measured location of each leaf (non-finite values are dropped).
    n_devices : int
        Number of leaf-mounted sensors, 1 <= n_devices <= the number of measured leaves.

    Returns
    -------
    Placement

    Raises
    ------
    InputDataError
        Fewer than two leaves with a value, ``n_devices`` out of range, or leaves all equal.
    """
    raw = [np.asarray(v, dtype=float).ravel() for v in leaf_values]
    vals = [v[np.isfinite(v)] for v in raw]
    keep = np.array([i for i, v in enumerate(vals) if v.size], dtype=np.int64)
    if keep.size < 2:
        raise InputDataError("placement advice needs at least two measured leaves; measure more leaves first")
    if not (1 <= n_devices <= keep.size):
        raise InputDataError(f"--devices must be between 1 and the {keep.size} measured leaves, got {n_devices}")
    means = np.array([vals[i].mean() for i in keep])
    within = np.array([vals[i].var(ddof=1) if vals[i].size > 1 else 0.0 for i in keep])
    M, B = float(means.mean()), float(means.std(ddof=1))
    if not B > 0:
        raise InputDataError("every measured leaf has the same mean: any leaf represents the plant")
    L = keep.size
    if math.comb(L, n_devices) <= EXHAUSTIVE_MAX:
        subsets = np.array(list(itertools.combinations(range(L), n_devices)), dtype=np.int64)
        losses = _loss(means, within, subsets, M, B)
        best = subsets[int(np.argmin(losses))]
    else:
        # local search: single swaps while the loss falls, from the quantile-spread choice and from
        # RESTARTS seeded random choices (deterministic); the best local optimum wins
        order = np.argsort(means)
        rng = np.random.default_rng(0)
        starts = [order[np.round((np.arange(n_devices) + 0.5) / n_devices * L - 0.5).astype(int)]]
        starts += [rng.choice(L, n_devices, replace=False) for _ in range(RESTARTS)]
        found = [_swap_search(means, within, s0, M, B) for s0 in starts]
        best = min(found, key=lambda x: x[1])[0]
    best = best[np.argsort(means[best])]
    chosen = keep[best]
    locs = np.array([int(np.nanargmin(np.abs(raw[i] - vals[i].mean()))) for i in chosen], dtype=np.int64)
    full_means = np.full(len(vals), np.nan)
    full_within = np.full(len(vals), np.nan)
    full_means[keep], full_within[keep] = means, np.sqrt(within)
    sel = means[best]
    return Placement(
        leaves=chosen, locations=locs, leaf_means=full_means, leaf_within_sd=full_within, plant_mean=M,
        plant_spread=B, chosen_mean=float(sel.mean()),
        chosen_spread=float(sel.std(ddof=1)) if sel.size > 1 else float("nan"),
        loss=float(_loss(means, within, best[None], M, B)[0]),
    )
