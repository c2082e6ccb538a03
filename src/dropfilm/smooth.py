"""Least-squares polynomial smoothing of a measured history (the seed's "Solution" step).

The seed smooths each of xi, zeta, theta against tau with one least-squares
polynomial over the whole drop and differentiates the polynomial, because finite
differences (and interpolating splines) amplify the scatter of the film
measurements. The seed does not say which degree it used; here the degree is
chosen from the data by a model-selection criterion:

* ``"aicc"`` (default): Akaike's criterion with the small-sample correction,
  n ln(RSS/n) + 2p + 2p(p + 1)/(n - p - 1), p = degree + 1;
* ``"gcv"``: generalised cross-validation, n RSS / (n - p)^2.

The polynomial is fitted in a Legendre basis on tau scaled to [-1, 1], so that
high degrees stay well conditioned. A smoother of this kind is a biased
estimator of the derivatives (the degree trades bias against noise); the
output-error method of :mod:`dropfilm.identify` avoids differentiation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Legendre

MAX_DEGREE = 12


@dataclass(frozen=True)
class PolynomialSmooth:
    """A smoothing polynomial y(tau) and how it was chosen.

    Attributes
    ----------
    series : the Legendre series (numpy), in the units of the data.
    degree : the chosen degree.
    sigma : residual standard deviation RSS/(n - degree - 1), units of y.
    n : number of samples fitted.
    criterion : "aicc", "gcv" or "fixed".
    scores : criterion value for each degree tried (index = degree; NaN if not tried).
    """

    series: Legendre
    degree: int
    sigma: float
    n: int
    criterion: str
    scores: tuple[float, ...]

    def __call__(self, tau, derivative: int = 0) -> np.ndarray:
        """The smoothed value (derivative=0) or its first/second derivative in tau."""
        s = self.series if derivative == 0 else self.series.deriv(derivative)
        return s(np.asarray(tau, float))


def _score(rss: float, n: int, p: int, criterion: str) -> float:
    rss = max(rss, 1e-300)
    if criterion == "aicc":
        if n - p - 1 <= 0:
            return np.inf
        return n * np.log(rss / n) + 2 * p + 2 * p * (p + 1) / (n - p - 1)
    if criterion == "gcv":
        if n - p <= 0:
            return np.inf
        return n * rss / (n - p) ** 2
    raise ValueError(f"unknown criterion {criterion!r} (aicc, gcv or backward)")


BACKWARD_TERM_CHI2 = 6.63   # "backward": a highest term is kept if it lowers chi^2 by this (99 % point, 1 dof)


def _backward_degree(degrees, chi2, n: int) -> int:
    """Backward elimination with the noise known (chi2 per degree, in ``degrees`` order): from the
    highest degree down, its term is dropped while it lowers chi^2 (scaled by the residuals' excess
    over their noise at the highest degree, at least 1) by less than BACKWARD_TERM_CHI2."""
    top = len(degrees) - 1
    s2 = max(1.0, chi2[top] / max(n - degrees[top] - 1, 1))
    i = top
    while i > 0 and (chi2[i - 1] - chi2[i]) / s2 < BACKWARD_TERM_CHI2:
        i -= 1
    return i


def fit_polynomial(tau, y, *, degree: int | None = None, max_degree: int = MAX_DEGREE,
                   min_degree: int = 2, criterion: str = "aicc", weights=None) -> PolynomialSmooth:
    """Fit y(tau) with a least-squares polynomial, the degree chosen from the data.

    Parameters
    ----------
    tau, y : arrays of shape (n,); tau increasing (any units).
    degree : a fixed degree (no selection) when given.
    max_degree, min_degree : the degrees tried, capped so that at least three
        residual degrees of freedom remain (min_degree 2: a trajectory under
        gravity is at least quadratic).
    criterion : "aicc" or "gcv" (module doc), or "backward": the lowest degree the data call
        for with the noise known (``weights`` are then 1/sigma_i, absolute; the scores are the
        chi^2 of each degree): from the highest degree down, the highest term is dropped while
        it lowers chi^2 by less than its 99 % point, BACKWARD_TERM_CHI2 (chi^2 scaled by the
        residuals' excess over the stated noise at the highest degree).
    weights : optional per-sample weights 1/sigma_i (relative; absolute for "backward").

    Returns
    -------
    PolynomialSmooth
    """
    tau = np.asarray(tau, float)
    y = np.asarray(y, float)
    n = tau.size
    w = None if weights is None else np.asarray(weights, float)
    wr = np.ones(n) if w is None else w
    if degree is not None:
        degrees = [int(degree)]
        crit = "fixed"
    else:
        top = min(max_degree, n - 4)
        degrees = list(range(min(min_degree, top), top + 1)) if top >= 1 else [max(0, n - 2)]
        crit = criterion
    scores = np.full(max(degrees) + 1, np.nan)
    fits = [Legendre.fit(tau, y, k, w=w) for k in degrees]
    rss_all = [float(np.sum((wr * (y - series(tau))) ** 2)) for series in fits]
    if crit == "backward":
        i = _backward_degree(degrees, rss_all, n)
        scores[degrees] = rss_all
    else:
        i = None
        for j, (k, rss) in enumerate(zip(degrees, rss_all)):
            scores[k] = _score(rss, n, k + 1, criterion) if crit != "fixed" else 0.0
            if i is None or scores[k] < scores[degrees[i]]:
                i = j
    k, series, rss = degrees[i], fits[i], rss_all[i]
    dof = max(n - k - 1, 1)
    sigma = float(np.sqrt(rss / dof))
    if w is not None:
        sigma /= float(np.sqrt(np.mean(w**2)))   # back to the units of y for an average sample
    return PolynomialSmooth(series=series, degree=k, sigma=sigma, n=n, criterion=crit,
                            scores=tuple(float(s) for s in scores))


def local_line(x, y, w, use, half: float, *, leave_out: bool = False, min_points: int = 1,
               min_line: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """At every x_i, the weighted least-squares line through the ``use`` points within +-``half``
    of it, evaluated at x_i, and the formal variance of that value (the weights w taken as
    1 / variance).

    ``leave_out`` leaves the point itself out (a prediction of it from its neighbours). With
    fewer than ``min_line`` points the line is a weighted mean; with fewer than ``min_points``
    the value is NaN. A local line is exact for a constant and for a linear change, so it keeps
    a slow drift (a store's zoom or yaw) and averages one point's error with its neighbours'.
    """
    x, y, w = (np.asarray(v, float) for v in (x, y, w))
    use = np.asarray(use, bool)
    pred, var = np.full(len(x), np.nan), np.full(len(x), np.nan)
    for i, x0 in enumerate(x):
        sel = use & (np.abs(x - x0) <= half)
        if leave_out:
            sel[i] = False
        k = int(np.count_nonzero(sel))
        if k < max(min_points, 1):
            continue
        X = np.ones((k, 1)) if k < min_line else np.stack([np.ones(k), (x[sel] - x0) / half], axis=1)
        Xw = X * w[sel, None]
        M = np.linalg.inv(Xw.T @ X)
        pred[i] = float((M @ (Xw.T @ y[sel]))[0])
        var[i] = float(M[0, 0])
    return pred, var

