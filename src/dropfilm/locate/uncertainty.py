"""Honest standard errors for fits whose residuals are correlated from point to point.

A scanned film's grain is spatially correlated (synth's is white at half resolution,
enlarged bilinearly: about 2 px), and the edge points of neighbouring columns, or the
crossings of neighbouring cap lines 1 px apart, see the same grains. A least-squares
fit's formal covariance assumes independent residuals and is then optimistic by about
the square root of the integrated autocorrelation (the effective-sample-size factor).
The autocorrelation is estimated from the fit's own residuals, ordered along their
sampling axis (columns along an edge, offsets across the axis along a cap), and the
variance is recomputed with it (a sandwich estimator with a stationary correlation).
"""

from __future__ import annotations

import numpy as np


def residual_acf(sequences, max_lag: int) -> np.ndarray:
    """Autocorrelation rho[0..max_lag] of normalised residuals on a regular grid, pooled.

    ``sequences``: iterable of (index, residual) pairs of 1-D arrays: integer grid
    positions (sorted or not; gaps allowed) and normalised residuals (residual / its
    formal sigma) of the points used by the fit. Every pair of points k apart on the
    grid within a sequence contributes to lag k; rho[0] = 1. Lags with no pairs are 0.
    """
    num = np.zeros(max_lag + 1)
    cnt = np.zeros(max_lag + 1)
    for idx, r in sequences:
        idx = np.asarray(idx, int)
        r = np.asarray(r, float)
        if len(idx) < 2:
            continue
        lo = int(idx.min())
        grid = np.zeros(int(idx.max()) - lo + 1)
        have = np.zeros_like(grid)
        grid[idx - lo] = r
        have[idx - lo] = 1.0
        for k in range(min(max_lag, len(grid) - 1) + 1):
            num[k] += float(np.dot(grid[: len(grid) - k], grid[k:]))
            cnt[k] += float(np.dot(have[: len(grid) - k], have[k:]))
    if cnt[0] <= 0 or num[0] <= 0:
        out = np.zeros(max_lag + 1)
        out[0] = 1.0
        return out
    c0 = num[0] / cnt[0]
    rho = np.where(cnt > 0, num / np.maximum(cnt, 1.0), 0.0) / c0
    rho[0] = 1.0
    return rho


def truncate_acf(rho: np.ndarray) -> np.ndarray:
    """The initial positive part of an estimated autocorrelation (Geyer's rule): lags from
    the first non-positive estimate on are set to 0, which keeps the estimate's noise at
    long lags (where the true correlation has died out) from adding up."""
    rho = np.asarray(rho, float).copy()
    bad = np.flatnonzero(rho[1:] <= 0.0)
    if len(bad):
        rho[1 + bad[0]:] = 0.0
    return rho


def integrated_time(rho: np.ndarray) -> float:
    """1 + 2 sum_k rho_k over the initial positive sequence: a mean's variance inflation."""
    r = truncate_acf(rho)
    return float(max(1.0 + 2.0 * np.sum(r[1:]), 1.0))


def sandwich_variance(X: np.ndarray, w: np.ndarray, sig: np.ndarray, idx: np.ndarray, rho: np.ndarray,
                      scale2: float = 1.0) -> np.ndarray:
    """Covariance of the weighted least-squares estimate (X^T W X)^-1 X^T W y when the errors
    of y have standard deviations ``sig`` x sqrt(scale2) and correlation rho(|idx_i - idx_j|)
    (grid lags beyond rho's length uncorrelated): (X^T W X)^-1 X^T W C W X (X^T W X)^-1."""
    X = np.asarray(X, float)
    if X.ndim == 1:
        X = X[:, None]
    w = np.asarray(w, float)
    use = w > 0
    X, w, sig, idx = X[use], w[use], np.asarray(sig, float)[use], np.asarray(idx, int)[use]
    r = truncate_acf(rho)
    lag = np.abs(idx[:, None] - idx[None, :])
    R = np.where(lag < len(r), r[np.minimum(lag, len(r) - 1)], 0.0)
    C = scale2 * sig[:, None] * sig[None, :] * R
    Xw = X * w[:, None]
    M = np.linalg.inv(Xw.T @ X)
    return M @ (Xw.T @ C @ Xw) @ M
