"""Hierarchical (random-effects) model of a leaf indicator across a plant: empirical Bayes.

The indicator (e.g. the stress ratio) measured at location ``j`` of leaf ``i`` is modelled as::

    y_ij = θ_i + e_ij,    θ_i ~ N(μ, τ²),    e_ij ~ N(0, σ_i²)

``θ_i`` is the leaf's indicator, ``τ`` the plant's between-leaf spread, ``σ_i`` the leaf's
within-leaf spread plus the measurement noise (what makes its locations disagree). The model is
fitted by empirical Bayes with conjugate-style pseudo-observations from a :class:`Prior` (the
digital twin's spread, or a previous plant):

- pooled ``σ²`` = (ν·σ₀² + Σ_i SS_i) / (ν + Σ_i (n_i - 1)), with SS_i the sum of squares of
  leaf i's locations around their mean;
- per-leaf ``σ_i²`` = (ν·σ² + SS_i) / (ν + n_i - 1): a leaf whose locations disagree gets a
  larger one than the pool, a leaf whose locations agree a smaller one;
- ``μ`` and ``τ²`` by a few fixed-point steps of the precision-weighted mean and a moment
  estimate of τ² (each leaf's excess (ȳ_i - μ)² - σ_i²/n_i) with κ pseudo-leaves at τ₀²;
- every leaf's posterior θ_i ~ N(m_i, v_i) (normal-normal conjugate); an unmeasured leaf has
  m_i = μ and v_i = τ² + Var(μ).

Everything is arrays in, arrays out; the units are those of the indicator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import InputDataError

__all__ = ["Prior", "Posterior", "fit_posterior"]


@dataclass(frozen=True)
class Prior:
    """Prior of the hierarchical model, in units of the indicator.

    Parameters
    ----------
    mean : float
        Expected plant mean μ₀.
    between_sd : float
        Expected between-leaf standard deviation τ₀ (> 0).
    within_sd : float
        Expected within-leaf standard deviation σ₀ (location-to-location, with the measurement
        noise; > 0).
    weight : float
        Pseudo-observations behind each prior spread (ν for σ₀, κ for τ₀); small = the data
        take over fast.
    """

    mean: float
    between_sd: float
    within_sd: float
    weight: float = 2.0

    def __post_init__(self) -> None:
        for name in ("mean", "between_sd", "within_sd", "weight"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise InputDataError(f"prior {name} must be a finite number, got {v}")
        if self.between_sd <= 0 or self.within_sd <= 0 or self.weight <= 0:
            raise InputDataError(
                f"prior between_sd, within_sd and weight must be > 0, got {self.between_sd}, "
                f"{self.within_sd}, {self.weight}")

    @classmethod
    def from_leaf_values(cls, leaves: list[ArrayLike], weight: float = 2.0) -> Prior:
        """A prior from measured (or simulated) leaves: each item the values of one leaf.

        ``mean`` and ``between_sd`` are the mean and sd of the leaf means, ``within_sd`` the
        pooled within-leaf sd (leaves with one value add nothing to it).

        Raises
        ------
        InputDataError
            Fewer than two leaves, or no leaf with two values.
        """
        vals = [np.asarray(v, dtype=float).ravel() for v in leaves]
        vals = [v[np.isfinite(v)] for v in vals]
        vals = [v for v in vals if v.size]
        if len(vals) < 2:
            raise InputDataError("a prior needs at least two leaves with a finite value")
        means = np.array([v.mean() for v in vals])
        ss = sum(float(((v - v.mean()) ** 2).sum()) for v in vals)
        dof = sum(v.size - 1 for v in vals)
        if dof == 0:
            raise InputDataError("a prior needs at least one leaf measured at two locations")
        return cls(float(means.mean()), float(means.std(ddof=1)), float(np.sqrt(ss / dof)), weight)


@dataclass(frozen=True)
class Posterior:
    """Fitted model (see the module docstring); arrays are per leaf, shape (L,).

    Parameters
    ----------
    mu, mu_var : float
        Plant mean μ and its posterior variance.
    tau2 : float
        Between-leaf variance τ².
    sigma2 : float
        Pooled within-leaf variance σ².
    n : (L,) int ndarray
        Measurements per leaf.
    leaf_sigma2 : (L,) ndarray
        Per-leaf within variance σ_i² (the pooled one for unmeasured leaves).
    mean, var : (L,) ndarray
        Posterior mean m_i and variance v_i of each leaf's indicator θ_i.
    """

    mu: float
    mu_var: float
    tau2: float
    sigma2: float
    n: NDArray[np.int64]
    leaf_sigma2: NDArray[np.float64]
    mean: NDArray[np.float64]
    var: NDArray[np.float64]


def fit_posterior(leaf_index: ArrayLike, values: ArrayLike, n_leaves: int, prior: Prior) -> Posterior:
    """Fit the hierarchical model to the measurements so far.

    Parameters
    ----------
    leaf_index : (M,) int array_like
        Leaf (0 .. n_leaves - 1) of each measurement.
    values : (M,) float array_like
        The indicator of each measurement (non-finite values are ignored: failed traces).
    n_leaves : int
        Number of leaves of the plant (measured or not).
    prior : Prior

    Returns
    -------
    Posterior

    Raises
    ------
    InputDataError
        Mismatched lengths, a leaf index outside 0 .. n_leaves - 1, or n_leaves < 1.
    """
    idx = np.asarray(leaf_index, dtype=np.int64).ravel()
    y = np.asarray(values, dtype=float).ravel()
    if idx.shape != y.shape:
        raise InputDataError(f"leaf_index ({idx.size}) and values ({y.size}) must have the same length")
    if n_leaves < 1:
        raise InputDataError(f"n_leaves must be >= 1, got {n_leaves}")
    if idx.size and (idx.min() < 0 or idx.max() >= n_leaves):
        raise InputDataError(f"leaf_index must lie in 0 .. {n_leaves - 1}, got {idx.min()} .. {idx.max()}")
    ok = np.isfinite(y)
    idx, y = idx[ok], y[ok]
    n = np.bincount(idx, minlength=n_leaves)
    s = np.bincount(idx, weights=y, minlength=n_leaves)
    ybar = np.divide(s, n, out=np.zeros(n_leaves), where=n > 0)
    ss = np.bincount(idx, weights=(y - ybar[idx]) ** 2, minlength=n_leaves)
    nu = prior.weight
    sigma2 = (nu * prior.within_sd**2 + ss.sum()) / (nu + np.maximum(n - 1, 0).sum())
    leaf_sigma2 = (nu * sigma2 + ss) / (nu + np.maximum(n - 1, 0))
    measured = n > 0
    kappa = prior.weight
    tau2 = prior.between_sd**2
    mu = prior.mean
    mu_var = tau2 / kappa
    se2 = np.divide(leaf_sigma2, n, out=np.full(n_leaves, np.inf), where=measured)
    for _ in range(20):
        w = 1.0 / (tau2 + se2[measured])
        prec = kappa / tau2 + w.sum()
        mu_new = (kappa / tau2 * prior.mean + (w * ybar[measured]).sum()) / prec
        excess = np.maximum((ybar[measured] - mu_new) ** 2 - se2[measured], 0.0)
        tau2_new = (kappa * prior.between_sd**2 + excess.sum()) / (kappa + measured.sum())
        done = abs(mu_new - mu) < 1e-12 and abs(tau2_new - tau2) < 1e-15
        mu, tau2, mu_var = float(mu_new), float(tau2_new), float(1.0 / prec)
        if done:
            break
    prec_i = 1.0 / tau2 + np.divide(n, leaf_sigma2)
    mean = np.where(measured, (mu / tau2 + np.divide(n * ybar, leaf_sigma2)) / prec_i, mu)
    var = np.where(measured, 1.0 / prec_i, tau2 + mu_var)
    return Posterior(mu=mu, mu_var=mu_var, tau2=tau2, sigma2=float(sigma2), n=n.astype(np.int64),
                     leaf_sigma2=leaf_sigma2, mean=mean, var=var)
