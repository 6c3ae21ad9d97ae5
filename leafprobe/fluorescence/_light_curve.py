"""Light-response curves: the Platt (1980) model with photoinhibition and Eilers-Peeters (1988).

Models of a response P against light I (µmol m⁻² s⁻¹), reference fluorescence.md §3:

Platt, Gallegos & Harrison 1980
    P = Ps·(1 - exp(-α·I/Ps))·exp(-β·I/Ps);
    Pmax = Ps·(α/(α+β))·(β/(α+β))^(β/α);  Ik = Pmax/α;  Iopt = (Ps/α)·ln((α+β)/β)
    (β = 0: Webb, Pmax = Ps, Iopt = ∞).
Eilers & Peeters 1988
    P = I/(a·I² + b·I + c);
    α = 1/c;  Pmax = 1/(b + 2√(ac));  Ik = c/(b + 2√(ac));  Iopt = √(c/a).

Fits use ``scipy.optimize.least_squares`` (trust-region reflective, bounds keeping parameters
physical), with least squares (``loss="linear"``) or a robust loss (``"soft_l1"``, scale 5 % of
the largest response, as phyto_photo_utils does: one bad step does not drag the curve).
Standard errors come from the Jacobian at the optimum, cov = (JᵀJ)⁻¹·RSS/(n - p), propagated to
the derived quantities (Pmax, Ik, Iopt) by the delta method with a numerical gradient. A
parameter that ends on a bound (e.g. Platt β = 0) has no meaningful standard error: it is NaN
(``None`` in JSON), and so are the derived quantities that depend on it. Quality: RSS, RMSE, R²,
AIC = n·ln(RSS/n) + 2p (RSS of the plain residuals).

Two uses in the analysis:

- ``light-curve-etr`` (a saturating flash at the end of each light step): P = ETR = ΦPSII·PAR·
  absorptance·0.5, µmol e⁻ m⁻² s⁻¹, fitted with the robust loss: α in e⁻ per photon, Pmax =
  ETRmax;
- ``light-curve`` (the paper's protocol (a): 1-s pulses in the dark, no flash): P = F̄/Fo - 1, the
  relative variable fluorescence of each pulse. This is **not** an ETR curve: it measures how
  far a 1-s pulse closes PSII against the electron sinks (closure and sink activation), so α is
  per µmol m⁻² s⁻¹ and Pmax a multiple of Fo.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from leafprobe.errors import InputDataError

logger = logging.getLogger(__name__)

__all__ = ["LightCurveFit", "fit_light_curve", "platt", "eilers_peeters", "MODELS"]

MODELS = ("platt", "eilers-peeters")


def platt(i: ArrayLike, ps: float, alpha: float, beta: float) -> NDArray[np.float64]:
    """Platt et al. (1980) response with photoinhibition β (β = 0 gives Webb et al. 1974).

    Parameters
    ----------
    i : array_like
        Light, µmol m⁻² s⁻¹.
    ps : float
        Light-saturated response without photoinhibition (same unit as P).
    alpha : float
        Initial slope, P per µmol m⁻² s⁻¹.
    beta : float
        Photoinhibition slope, P per µmol m⁻² s⁻¹ (≥ 0).
    """
    i = np.asarray(i, dtype=np.float64)
    return ps * (1.0 - np.exp(-alpha * i / ps)) * np.exp(-beta * i / ps)


def eilers_peeters(i: ArrayLike, a: float, b: float, c: float) -> NDArray[np.float64]:
    """Eilers & Peeters (1988) response I/(a·I² + b·I + c)."""
    i = np.asarray(i, dtype=np.float64)
    return i / (a * i * i + b * i + c)


def _platt_derived(p: NDArray) -> NDArray:
    ps, alpha, beta = p
    if beta <= 1e-12 * max(alpha, 1e-300):
        pmax = ps
        iopt = math.inf
    else:
        s = alpha + beta
        pmax = ps * (alpha / s) * (beta / s) ** (beta / alpha)
        iopt = (ps / alpha) * math.log(s / beta)
    return np.array([alpha, pmax, pmax / alpha, iopt, beta])


def _ep_derived(p: NDArray) -> NDArray:
    a, b, c = p
    root = b + 2.0 * math.sqrt(max(a * c, 0.0))
    pmax = 1.0 / root
    return np.array([1.0 / c, pmax, c / root, math.sqrt(c / a) if a > 0 else math.inf, a])


@dataclass(frozen=True)
class LightCurveFit:
    """A fitted light-response model.

    Parameters
    ----------
    model : str
        ``"platt"`` or ``"eilers-peeters"``.
    params : dict of str to float
        Fitted model parameters (``ps, alpha, beta`` or ``a, b, c``).
    alpha, pmax, ik, iopt, beta : float
        Initial slope (per µmol m⁻² s⁻¹), maximum response, saturation light Ik = Pmax/α and
        optimal light (µmol m⁻² s⁻¹; ∞ without photoinhibition), photoinhibition (Platt β; for
        Eilers-Peeters the coefficient a).
    se : dict of str to float
        Standard errors of params and of ``alpha``, ``pmax``, ``ik``, ``iopt``, ``beta``; NaN for
        a parameter at a bound and for what depends on it.
    rss, rmse, r2, aic : float
        Fit quality.
    n : int
        Number of points.
    converged : bool
    """

    model: str
    params: dict[str, float]
    alpha: float
    pmax: float
    ik: float
    iopt: float
    beta: float
    se: dict[str, float]
    rss: float
    rmse: float
    r2: float
    aic: float
    n: int
    converged: bool

    def predict(self, i: ArrayLike) -> NDArray[np.float64]:
        """Model response at light ``i`` (µmol m⁻² s⁻¹)."""
        f = platt if self.model == "platt" else eilers_peeters
        return f(i, *self.params.values())

    def to_dict(self) -> dict:
        def clean(v: float) -> float | None:
            return None if v is None or not math.isfinite(v) else float(v)

        return {
            "model": self.model,
            "params": {k: clean(v) for k, v in self.params.items()},
            "alpha": clean(self.alpha),
            "pmax": clean(self.pmax),
            "ik": clean(self.ik),
            "iopt": clean(self.iopt),
            "beta": clean(self.beta),
            "se": {k: clean(v) for k, v in self.se.items()},
            "rss": clean(self.rss),
            "rmse": clean(self.rmse),
            "r2": clean(self.r2),
            "aic": clean(self.aic),
            "n": self.n,
            "converged": self.converged,
        }


def fit_light_curve(intensity: ArrayLike, response: ArrayLike, *, model: str = "platt",
                    loss: str = "linear") -> LightCurveFit:
    """Fit a light-response model.

    Parameters
    ----------
    intensity : (n,) array_like
        Light of each point, µmol m⁻² s⁻¹ (> 0).
    response : (n,) array_like
        Response of each point (rETR, or relative variable fluorescence F̄/Fo - 1).
    model : {"platt", "eilers-peeters"}
    loss : {"linear", "soft_l1"}
        Least squares or the robust soft-L1 loss (scale 5 % of the largest response).

    Returns
    -------
    LightCurveFit

    Raises
    ------
    InputDataError
        Fewer than 4 points, non-finite values, non-positive intensities, or no positive response.

    References
    ----------
    Platt T, Gallegos CL, Harrison WG (1980) J Mar Res 38:687-701.
    Eilers PHC, Peeters JCH (1988) Ecol Model 42:199-215.
    """
    x = np.asarray(intensity, dtype=np.float64)
    y = np.asarray(response, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise InputDataError(f"intensity and response must be 1-D of equal length, got {x.shape} and {y.shape}")
    if x.size < 4:
        raise InputDataError(f"a light curve needs at least 4 points to fit 3 parameters, got {x.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputDataError("light-curve points must be finite numbers")
    if np.any(x <= 0):
        raise InputDataError("light-curve intensities must be > 0 µmol m-2 s-1")
    if not np.any(y > 0):
        raise InputDataError("light-curve response is nowhere positive; nothing to fit")
    if model not in MODELS:
        raise InputDataError(f"unknown light-curve model {model!r}; use one of {list(MODELS)}")
    if loss not in ("linear", "soft_l1"):
        raise InputDataError(f"unknown fit loss {loss!r}; use 'linear' or 'soft_l1'")
    order = np.argsort(x)
    x, y = x[order], y[order]
    ymax = float(y.max())
    low = x <= np.quantile(x, 0.35)
    slope0 = float(np.sum(x[low] * y[low]) / np.sum(x[low] ** 2)) if np.any(low) else ymax / x.max()
    slope0 = max(slope0, 1e-9)
    if model == "platt":
        fn = platt
        names = ["ps", "alpha", "beta"]
        derive = _platt_derived
        starts = [np.array([ymax * 1.1, slope0, b * slope0]) for b in (1e-4, 1e-2, 0.1)]
        lb, ub = [1e-12, 1e-12, 0.0], [np.inf, np.inf, np.inf]
    else:
        fn = eilers_peeters
        names = ["a", "b", "c"]
        derive = _ep_derived
        # Linearised start: I/P = a I² + b I + c on the positive points.
        pos = y > 0
        try:
            coef = np.polyfit(x[pos], x[pos] / y[pos], 2)
            a0, b0, c0 = float(coef[0]), float(coef[1]), float(coef[2])
        except (np.linalg.LinAlgError, ValueError):
            a0, b0, c0 = 0.0, 1.0 / ymax, 1.0 / slope0
        if not (a0 > 0 and c0 > 0):
            a0, b0, c0 = 1e-3 / (ymax * x.max()), 1.0 / ymax, 1.0 / slope0
        starts = [np.array([a0, b0, c0]), np.array([1e-2 / (ymax * x.max()), 0.5 / ymax, 1.0 / slope0])]
        lb, ub = [0.0, -np.inf, 1e-12], [np.inf, np.inf, np.inf]

    def resid(p: NDArray) -> NDArray:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r = fn(x, *p) - y
        return np.where(np.isfinite(r), r, 1e6)

    best = None
    for p0 in starts:
        p0 = np.clip(p0, np.array(lb) + 1e-15, np.array(ub))
        try:
            res = least_squares(resid, p0, bounds=(lb, ub), method="trf", x_scale="jac", max_nfev=2000,
                                loss=loss, f_scale=0.05 * max(ymax, 1e-12))
        except ValueError:
            continue
        if best is None or res.cost < best.cost:
            best = res
    if best is None:
        raise InputDataError("light-curve fit failed from every start value")
    p = best.x
    r = resid(p)
    n, k = x.size, p.size
    rss = float(np.sum(r**2))
    dof = max(n - k, 1)
    s2 = rss / dof
    # the plain Jacobian at the optimum (a robust loss scales best.jac)
    jac = np.empty((n, k))
    for j in range(k):
        h = 1e-6 * max(abs(p[j]), 1e-12)
        pp = p.copy()
        pp[j] += h
        jac[:, j] = (resid(pp) - r) / h
    at_bound = [bool(abs(v - lo) <= 1e-9 * max(abs(v), 1.0) + 1e-12 or abs(v - hi) <= 1e-9 * max(abs(v), 1.0))
                for v, lo, hi in zip(p, lb, ub)]
    free = ~np.array(at_bound)
    cov = np.zeros((k, k))
    try:  # the covariance of the free parameters (a parameter at its bound is held fixed)
        cov[np.ix_(free, free)] = np.linalg.inv(jac[:, free].T @ jac[:, free]) * s2
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.nan)
    se = {nm: float(math.sqrt(v)) if v >= 0 and not b else math.nan
          for nm, v, b in zip(names, np.diag(cov), at_bound)}
    derived = derive(p)
    grad = np.empty((derived.size, k))
    for j in range(k):
        h = 1e-6 * max(abs(p[j]), 1e-12)
        pp, pm = p.copy(), p.copy()
        pp[j] += h
        pm[j] = max(pm[j] - h, lb[j]) if np.isfinite(lb[j]) else pm[j] - h
        with np.errstate(invalid="ignore"):
            grad[:, j] = (derive(pp) - derive(pm)) / (pp[j] - pm[j])
    with np.errstate(invalid="ignore"):
        dcov = np.where(np.isfinite(grad), grad, 0.0) @ cov @ np.where(np.isfinite(grad), grad, 0.0).T
    bound_cols = np.array(at_bound)
    for row, (nm, v, val) in enumerate(zip(("alpha", "pmax", "ik", "iopt", "beta"), np.diag(dcov), derived)):
        depends_on_bound = bool(np.any((np.abs(np.where(np.isfinite(grad[row]), grad[row], 1.0)) > 0) & bound_cols))
        ok = np.isfinite(val) and np.isfinite(v) and v >= 0 and not depends_on_bound
        se[nm] = float(math.sqrt(v)) if ok else math.nan
    tss = float(np.sum((y - y.mean()) ** 2))
    return LightCurveFit(
        model=model,
        params={nm: float(v) for nm, v in zip(names, p)},
        alpha=float(derived[0]),
        pmax=float(derived[1]),
        ik=float(derived[2]),
        iopt=float(derived[3]),
        beta=float(derived[4]),
        se=se,
        rss=rss,
        rmse=math.sqrt(rss / n),
        r2=1.0 - rss / tss if tss > 0 else math.nan,
        aic=n * math.log(max(rss, 1e-300) / n) + 2 * k,
        n=n,
        converged=bool(best.success),
    )
