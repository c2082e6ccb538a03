"""Subpixel edges from 1-D profiles and robust fits of lines to edge points.

An edge profile across a blurred, pixel-integrated step is modelled as

    I(x) = a + c * Phi((x - x0) / s)                                   (erf step)

with Phi the standard normal CDF, ``s`` the effective blur (sigma_e^2 =
sigma_blur^2 + 1/12 for box pixels) and ``x0`` the edge (half contrast). The
parameters are fitted by batched Gauss-Newton over many profiles at once; the
standard error of x0 follows from the residual noise and the Jacobian, which for
white noise attains the Cramer-Rao bound of the edge position (about
1.88 sqrt(s) / SNR px with SNR = |c| / noise).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

try:                                    # the compiled Gauss-Newton core (setup.py; optional)
    from dropfilm.locate import _erfgn
except ImportError:                     # pragma: no cover - built without a C compiler
    _erfgn = None

# Fit with the compiled core where it is built (the NumPy code's fits: bit for bit on a cold start of
# ten-sample profiles, elsewhere to its 1e-3 px stopping rule, as NumPy's einsum sums some batches in
# another order); False (or DROPFILM_NO_COMPILED=1 in the environment): the NumPy code.
USE_COMPILED = _erfgn is not None and os.environ.get("DROPFILM_NO_COMPILED", "") in ("", "0")

_SQRT2 = np.sqrt(2.0)
_INV_SQRT2PI = 1.0 / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class EdgeFit:
    """Per-profile erf-step fits (arrays of shape (E,)).

    x0: edge position in the profile's coordinate (px); sigma_x0: its standard
    error; s: effective blur (px); contrast: c (signed, far side minus near side);
    noise: residual rms; ok: the fit converged inside its window.
    """

    x0: np.ndarray
    sigma_x0: np.ndarray
    s: np.ndarray
    contrast: np.ndarray
    noise: np.ndarray
    ok: np.ndarray
    ramp: np.ndarray | None = None
    curve: np.ndarray | None = None
    level: np.ndarray | None = None     # a, the near side's level


def median(a) -> float:
    """``np.median`` of an array's values (the same number, bit for bit; NaN if any is NaN).

    ``np.median`` costs some 20 us of Python overhead per call, which dominates for the
    few-hundred-element arrays of the robust fits (many calls per frame); this is a
    partition and the mean of the middle one or two values, as ``np.median`` computes it.
    """
    v = np.asarray(a)
    if v.ndim != 1:
        v = v.ravel()
    n = v.size
    if n == 0 or v.dtype.kind not in "fiu":
        return np.median(v)
    if v.dtype.kind != "f":
        v = v.astype(np.float64)
    h = n // 2
    part = np.partition(v, [h - 1, h, n - 1] if n % 2 == 0 else [h, n - 1])
    if part[-1] != part[-1]:          # NaN sorts last
        return part[-1]
    return part[h] if n % 2 else (part[h - 1] + part[h]) / 2


def _solve_lists(A, b) -> list:
    """Gaussian elimination of n x n systems given as nested lists of (E,) arrays.

    Vectorised over E (much faster than a batched LAPACK call for n = 4); a
    singular system gives non-finite entries, which the callers reject. ``A`` may
    also be an (n, n, E) array and ``b`` an (n, E) array (neither is modified).
    """
    M = np.array(A, float)             # (n, n, E), a copy
    x = np.array(b, float)             # (n, E), a copy
    n = len(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(n - 1):
            # eliminate column k below the pivot, all rows at once
            f = M[k + 1:, k] * (1.0 / M[k, k])                  # (n-k-1, E)
            M[k + 1:, k + 1:] -= f[:, None, :] * M[k, k + 1:][None, :, :]
            x[k + 1:] -= f * x[k]
        for k in range(n - 1, -1, -1):
            acc = x[k]
            for j in range(k + 1, n):
                acc = acc - M[k, j] * x[j]
            x[k] = acc / M[k, k]
    return list(x)


def fit_erf_edges(profiles: np.ndarray, x: np.ndarray, *, s0: float = 1.0, iterations: int = 4,
                  s_bounds: tuple[float, float] = (0.25, 6.0), ramp=False, fix_s: bool = False,
                  curve=None, start: EdgeFit | None = None) -> EdgeFit:
    """Fit an erf step to each row of ``profiles`` (E, J) sampled at ``x`` (J,) or (E, J).

    The initial edge is the centroid of the absolute finite-difference gradient,
    the initial levels the profile's two ends. A fit is ``ok`` when it converged
    with x0 inside the sampled span and the contrast at least 2.5x the batch's noise.

    ``ramp``: the far side (x > x0) is a linear ramp, not a flat level:
    I = a + c Phi(z) + d ((x - x0) Phi(z) + s phi(z)), the exact blur of a step onto a
    slope. A shaded body's limb darkens or brightens toward its silhouette; a flat
    model would pull the edge toward the shading. ``ramp`` may also be an array (E,)
    of known slopes d (e.g. the median along an edge), which keeps 4 free parameters.
    ``fix_s``: the blur is known (``s0``, scalar or (E,)), not fitted: at low contrast
    this removes the parameter most correlated with the levels.
    ``curve``: the far side is a parabola, not a line: + q ((x - x0)^2 / 2) (the same blurred,
    q/2 [((x - x0)^2 + s^2) Phi(z) + (x - x0) s phi(z)]). ``True``: q is fitted (needs
    ``ramp=True``); an array (E,): q known (with known slopes ``ramp``). A limb-shaded body
    of a few px radius curves within the window, and a straight ramp then biases the edge.
    ``start``: a fit of the same profiles (or of nearly the same: the sky's slope taken out,
    the far side's shape fixed) to start from instead of the centroid (its non-finite
    entries start cold); a refit then converges in a step or two.

    Each profile's Gauss-Newton steps stop once its edge moves by less than 1e-3 px (the
    others go on, up to ``iterations`` steps); the standard errors are evaluated at the
    final parameters of all.
    """
    fixed_d = not isinstance(ramp, bool)
    free_d = ramp is True
    free_q = curve is True
    use_q = curve is not None and curve is not False
    if USE_COMPILED and start is None and np.ndim(profiles) == 2 and np.shape(profiles)[1] > 1:
        # cold starts and fits in C, on the profiles as given (E, J)
        Pe = np.ascontiguousarray(profiles, float)
        E, J = Pe.shape
        xs = np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (E, J)) if np.ndim(x) == 2 else
                                  np.asarray(x, float))
        shared = xs.ndim == 1
        a, c, x0 = np.empty(E), np.empty(E), np.empty(E)
        if E > 0:
            _erfgn.start(Pe, xs, a, c, x0, J, E, int(shared))
        d, qc = _far_side(ramp, curve, E, fixed_d, use_q and not free_q)
        return _fit_compiled(Pe, xs, a, c, x0, np.asarray(s0, float) * np.ones(E), d, qc, iterations, s_bounds,
                             fix_s, free_d, free_q, use_q)
    # layout (J, E): the sums over a profile's samples run over contiguous rows (fast)
    P = np.ascontiguousarray(np.asarray(profiles, float).T)
    J, E = P.shape
    X = np.ascontiguousarray(np.broadcast_to(np.asarray(x, float).T if np.ndim(x) == 2 else
                                             np.asarray(x, float)[:, None], (J, E)))
    k = max(1, J // 6)
    a = P[:k].mean(axis=0)
    c = P[-k:].mean(axis=0) - a
    g = np.abs(np.diff(P, axis=0))
    xm = 0.5 * (X[1:] + X[:-1])
    x0 = np.sum(g * xm, axis=0) / np.maximum(np.sum(g, axis=0), 1e-12)
    s = np.asarray(s0, float) * np.ones(E)
    lo, hi = X[0], X[-1]
    d, qc = _far_side(ramp, curve, E, fixed_d, use_q and not free_q)
    if start is not None:
        warm = (np.asarray(start.ok, bool) & np.isfinite(start.x0) & np.isfinite(start.contrast) & np.isfinite(start.s)
                & (start.x0 > lo) & (start.x0 < hi))
        if free_d and start.ramp is not None:
            warm &= np.isfinite(start.ramp)
        if free_q and start.curve is not None:
            warm &= np.isfinite(start.curve)
        if np.any(warm):
            x0 = np.where(warm, start.x0, x0)
            c = np.where(warm, start.contrast, c)
            if not fix_s:
                s = np.where(warm, start.s, s)
            if free_d and start.ramp is not None:
                d = np.where(warm, start.ramp, d)
            if free_q and start.curve is not None:
                qc = np.where(warm, start.curve, qc)
            a = np.where(warm, start.level if start.level is not None else
                         _level(P, X, x0, s, c, d, qc, free_d or fixed_d, use_q), a)
    names = (["a", "c", "x0"] + ([] if fix_s else ["s"]) + (["d"] if free_d else [])
             + (["q"] if free_q else []))
    npar = len(names)
    col = {nm: i for i, nm in enumerate(names)}
    has_d = free_d or fixed_d
    if USE_COMPILED and E > 0:          # (a warm start)
        return _fit_compiled(np.ascontiguousarray(P.T), np.ascontiguousarray(X.T), a, c, x0, s, d, qc, iterations,
                             s_bounds, fix_s, free_d, free_q, use_q)
    # Gauss-Newton on the profiles still moving (``act``), then the normal equations of all at the end
    # (a subset is taken only once most have converged: indexing the others out costs a pass's copy)
    act = np.arange(E)
    for it in range(iterations):
        if 2 * len(act) > E:
            act = np.arange(E)
        sub = act if len(act) < E else slice(None)
        A, bb, _ = _normal_equations(P[:, sub], X[:, sub], a[sub], c[sub], x0[sub], s[sub], d[sub], qc[sub],
                                     fix_s, free_d, free_q, has_d, use_q, col)
        step = _solve_lists(A, bb)
        dx = np.minimum(np.maximum(step[2], -1.5), 1.5)          # np.clip, without its overhead
        a[sub] = a[sub] + step[0]
        c[sub] = c[sub] + step[1]
        x0[sub] = x0[sub] + dx
        moving = ~(np.abs(dx) < 1e-3)            # (a NaN step stops: the fit has failed)
        if not fix_s:
            ss = s[sub]
            s[sub] = np.minimum(np.maximum(ss + np.minimum(np.maximum(step[3], -0.5 * ss), 0.5 * ss), s_bounds[0]),
                                s_bounds[1])
            moving |= np.abs(s[sub] - ss) >= 1e-3
        if free_d:
            d[sub] = d[sub] + step[col["d"]]
        if free_q:
            qc[sub] = qc[sub] + step[col["q"]]
        moving &= np.isfinite(dx)
        act = act[moving]
        if len(act) == 0:
            break
    A, _, r = _normal_equations(P, X, a, c, x0, s, d, qc, fix_s, free_d, free_q, has_d, use_q, col)
    noise = np.sqrt(np.einsum("je,je->e", r, r) / max(J - npar, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.zeros((npar, E))
        unit[2] = 1.0
        cov_x0 = _solve_lists(A, unit)[2]
    return _edge_fit(x0, s, c, a, d, qc, cov_x0, noise, lo, hi, s_bounds, use_q)


def _far_side(ramp, curve, E: int, fixed_d: bool, fixed_q: bool):
    """The far side's starting slope and curvature (E,) each: the known ones, else zero."""
    d = np.asarray(ramp, float) * np.ones(E) if fixed_d else np.zeros(E)
    qc = np.asarray(curve, float) * np.ones(E) if fixed_q else np.zeros(E)
    return d, qc


def _fit_compiled(Pe, xs, a, c, x0, s, d, qc, iterations, s_bounds, fix_s, free_d, free_q, use_q) -> EdgeFit:
    """fit_erf_edges's Gauss-Newton steps in C (:mod:`dropfilm.locate._erfgn`), one profile at a time, with the
    NumPy code's steps, schedule and final normal equations; ``Pe`` (E, J) and ``xs`` (J,) or (E, J), contiguous."""
    E, J = Pe.shape
    # (the callers' own fresh arrays, overwritten with the fitted values)
    a, c, x0, s, d, qc = (np.ascontiguousarray(v, dtype=float) for v in (a, c, x0, s, d, qc))
    cov_x0, rss = np.empty(E), np.empty(E)
    if E > 0:
        _erfgn.fit(Pe, xs, a, c, x0, s, d, qc, cov_x0, rss, np.empty(E, np.uint8), J, E, int(xs.ndim == 1),
                   int(fix_s), int(free_d), int(free_q), int(iterations), float(s_bounds[0]), float(s_bounds[1]))
    npar = 3 + (not fix_s) + free_d + free_q
    lo, hi = (xs[0], xs[-1]) if xs.ndim == 1 else (xs[:, 0], xs[:, -1])
    return _edge_fit(x0, s, c, a, d, qc, cov_x0, np.sqrt(rss / max(J - npar, 1)), lo, hi, s_bounds, use_q)


def _edge_fit(x0, s, c, a, d, qc, cov_x0, noise, lo, hi, s_bounds, use_q) -> EdgeFit:
    """The fits' standard errors and acceptance, from the final parameters, (A^-1)[x0, x0] and the
    residual rms of each profile."""
    with np.errstate(invalid="ignore", divide="ignore"):
        # one noise level for the batch (the median residual rms): a per-profile estimate
        # from ~10 samples is itself so noisy that weighting by it would favour the lucky fits
        good = np.isfinite(noise) & (noise > 0)
        pooled = float(median(noise[good])) if np.any(good) else 0.0
        sig = np.sqrt(np.maximum(cov_x0, 0.0)) * np.maximum(pooled, 1e-12)
    ok = (np.isfinite(x0) & (x0 > lo + 0.5) & (x0 < hi - 0.5) & np.isfinite(sig)
          & (np.abs(c) > 2.5 * np.maximum(pooled, 1e-12)) & (s < s_bounds[1] * 0.999))
    return EdgeFit(x0=x0, sigma_x0=sig, s=s, contrast=c, noise=noise, ok=ok, ramp=d,
                   curve=qc if use_q else None, level=a)


# Phi(z) = 1 - erfc(|z| / sqrt 2) / 2 for z >= 0 (by symmetry below), with erfc(x) ~ t P(t) exp(-x^2),
# t = 1 / (1 + p x) (Abramowitz & Stegun 7.1.26: |error| <= 1.5e-7 in erf, 7.5e-8 in Phi, a millionth of
# the grain's level); exp(-x^2) = exp(-z^2 / 2) is the density's exponential, already computed, so the
# step costs a few multiplications instead of a special function (scipy's erf was a quarter of a fit)
_AS_P = 0.3275911 / np.sqrt(2.0)
_AS_A = (1.061405429, -1.453152027, 1.421413741, -0.284496736, 0.254829592)


def _phi_from_exp(z: np.ndarray, ez: np.ndarray) -> np.ndarray:
    """The standard normal CDF at z, given ez = exp(-z^2 / 2)."""
    t = np.abs(z)
    t *= _AS_P
    t += 1.0
    np.reciprocal(t, out=t)
    h = _AS_A[0] * t
    for coef in _AS_A[1:]:
        h += coef
        h *= t
    h *= ez
    h *= 0.5
    out = 1.0 - h
    np.copyto(out, h, where=z < 0)
    return out


def _shape_terms(X, x0, s, d, qc, has_d, use_q):
    """The erf step's Phi(z), its density phi(z)/s-free part, and the blurred ramp and parabola."""
    y = X - x0
    z = y / s
    dens = z * -0.5
    dens *= z
    np.exp(dens, out=dens)
    phi = _phi_from_exp(z, dens)
    dens *= _INV_SQRT2PI
    rampc = parab = None
    if use_q or has_d:
        rampc = y * phi
        rampc += s * dens
    if use_q:
        parab = 0.5 * ((y * y + s * s) * phi + y * s * dens)
    return y, z, phi, dens, rampc, parab


def _level(P, X, x0, s, c, d, qc, has_d, use_q):
    """The near-side level a of each profile given the other parameters (least squares: a mean)."""
    _, _, phi, _, rampc, parab = _shape_terms(X, x0, s, d, qc, has_d, use_q)
    rest = c * phi
    if has_d:
        rest = rest + d * rampc
    if use_q:
        rest = rest + qc * parab
    return np.mean(P - rest, axis=0)


def _normal_equations(P, X, a, c, x0, s, d, qc, fix_s, free_d, free_q, has_d, use_q, col):
    """A = J^T J, b = J^T r and the residuals r of the erf-step model, for every profile at once."""
    J, E = P.shape
    npar = len(col)
    y, z, phi, dens, rampc, parab = _shape_terms(X, x0, s, d, qc, has_d, use_q)
    # the Jacobian columns d model / d (a, c, x0[, s][, d][, q]) as one (npar, J, E) array, so
    # that the normal equations are one contraction (column "a" is all ones)
    Jm = np.empty((npar, J, E))
    Jm[0] = 1.0
    Jm[1] = phi
    dcs = dens * (-c / s)                     # d model / d x0 of the step
    if free_d:
        Jm[col["d"]] = rampc
    if free_q:
        Jm[col["q"]] = parab
    if use_q:
        r = P - (a + c * phi + d * rampc + qc * parab)
        # d/dx0 of the blurred parabola is minus the blurred ramp; d/ds of a blurred f is s (f'' blurred)
        np.subtract(dcs - d * phi, qc * rampc, out=Jm[2])
        if not fix_s:
            np.multiply(dcs, z, out=Jm[3])
            Jm[3] += d * dens
            Jm[3] += qc * s * phi
    elif has_d:
        r = P - (a + c * phi + d * rampc)
        np.subtract(dcs, d * phi, out=Jm[2])
        if not fix_s:
            np.multiply(dcs, z, out=Jm[3])
            Jm[3] += d * dens
    else:
        r = P - (a + c * phi)
        Jm[2] = dcs
        if not fix_s:
            np.multiply(dcs, z, out=Jm[3])
    A = np.einsum("pje,qje->pqe", Jm, Jm)
    bb = np.einsum("pje,je->pe", Jm, r)
    return A, bb, r


def column_profiles(img: np.ndarray, cols: np.ndarray, centre_rows: np.ndarray, half: int):
    """Integer-pixel vertical profiles: img[v0-half .. v0+half, col] for each column.

    Returns (profiles (E, 2*half+1), first_row (E,), inside (E,) bool: window fully in the image).
    No interpolation, so the samples are the pixels themselves (no interpolation bias).
    """
    H, W = img.shape
    v0 = np.rint(centre_rows).astype(int) - half
    inside = (v0 >= 0) & (v0 + 2 * half < H) & (cols >= 0) & (cols < W)
    v0c = np.clip(v0, 0, max(H - 2 * half - 1, 0))
    cc = np.clip(cols, 0, W - 1)
    rows = v0c[:, None] + np.arange(2 * half + 1)[None, :]
    return img[rows, cc[:, None]], v0c, inside


@dataclass(frozen=True)
class LineFit:
    """v = intercept + slope * u (fitted in the caller's coordinates), with covariance.

    ``cov`` is the 2x2 covariance of (intercept, slope) about ``u_ref`` (the weighted
    mean abscissa, where they are uncorrelated); ``inliers`` marks the points kept.
    """

    intercept: float
    slope: float
    u_ref: float
    cov: np.ndarray
    inliers: np.ndarray
    rms_norm: float

    def at(self, u):
        return self.intercept + self.slope * (np.asarray(u, float) - self.u_ref)


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The index pairs (i < j) of k points (cached: the robust fits take the same few sizes)."""
    got = _PAIRS.get(k)
    if got is None:
        got = _PAIRS[k] = np.triu_indices(k, 1)
    return got


def robust_line(u: np.ndarray, v: np.ndarray, sigma: np.ndarray, *, huber: float = 2.0,
                reject: float = 4.0, iterations: int = 6) -> LineFit | None:
    """Weighted line fit v(u) with Huber weights (M-estimator) and hard rejection of gross outliers.

    A RANSAC-like start (the median of pairwise slopes on a subsample, Theil-Sen)
    keeps the M-estimator away from a wrong basin when many points are outliers.
    Returns None with fewer than 5 points.
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    sig = np.asarray(sigma, float)
    good = np.isfinite(u) & np.isfinite(v) & np.isfinite(sig)
    u, v, sig = u[good], v[good], np.maximum(sig[good], 1e-4)
    n = len(u)
    if n < 5:
        return None
    idx = np.linspace(0, n - 1, min(n, 60)).astype(int)
    # (each pair once: the full matrix holds every slope twice, and a median of doubled values is the
    # same number, bit for bit)
    i, j = _pairs(len(idx))
    us, vs = u[idx], v[idx]
    du = us[i] - us[j]
    dv = vs[i] - vs[j]
    m = np.abs(du) > 1e-9
    slope = float(median(dv[m] / du[m])) if m.any() else 0.0
    inter = float(median(v - slope * u))
    # robust scale of the normalised residuals
    res = (v - inter - slope * u) / sig
    scale = max(1.4826 * float(median(np.abs(res - median(res)))), 1.0)
    keep = np.abs(res) < max(reject * scale, 6.0)
    inv2 = 1.0 / sig**2
    w = keep * inv2
    # (sums as dot products: the iterations run on a few hundred points, where each numpy call's
    # overhead is most of its cost)
    for _ in range(iterations):
        if np.count_nonzero(w) < 3:
            return None
        S0 = float(w.sum())
        uref = float(w @ u) / S0
        du = u - uref
        wdu = w * du
        S1, S2 = float(wdu.sum()), float(wdu @ du)
        if S2 <= 0:
            return None
        b_ = float(wdu @ v) / S2
        a_ = (float(w @ v) - b_ * S1) / S0
        ares = v - a_                      # |(v - a - b du) / sig|, in place
        ares -= b_ * du
        ares /= sig
        np.abs(ares, out=ares)
        hw = np.maximum(ares, 1e-12)
        np.divide(huber, hw, out=hw)
        np.minimum(hw, 1.0, out=hw)
        w_new = (ares < reject) * hw
        w_new *= inv2
        dw = np.subtract(w_new, w, out=w)
        converged = np.abs(dw, out=dw).max() <= 1e-6 * w_new.max()
        w = w_new
        if converged:
            break
    S0 = float(w.sum())
    uref = float(w @ u) / S0
    du = u - uref
    wdu = w * du
    S2 = float(wdu @ du)
    b_ = float(wdu @ v) / S2
    a_ = float(w @ v) / S0
    res = (v - a_ - b_ * du) / sig
    keep = np.abs(res) < reject
    chi2 = float(res[keep] @ res[keep]) / max(np.count_nonzero(keep) - 2, 1)
    infl = max(chi2, 1.0)  # the fit's own scatter when it exceeds the edge errors (shading, texture)
    cov = np.diag([infl / S0, infl / S2])
    inliers = np.zeros(len(good), bool)
    inliers[np.flatnonzero(good)] = keep          # indexed like the caller's points
    return LineFit(a_, b_, uref, cov, inliers, float(np.sqrt(chi2)))


def fit_edges_shared_shape(profiles: np.ndarray, x: np.ndarray, groups: np.ndarray, *, ramp0: np.ndarray,
                           usable: np.ndarray, rounds: int = 3) -> EdgeFit:
    """Erf steps onto a far side whose shape (slope d, curvature q) is shared within each group.

    Every profile has its own levels, edge and blur (a, c, x0, s); the far side's slope and
    curvature (see ``ramp`` and ``curve`` of :func:`fit_erf_edges`) are one pair per group
    (an edge of a body whose shading is the same all along it). The pair is estimated
    jointly from every usable profile of the group: each round refits the profiles with
    the pair fixed, then takes the Gauss-Newton step of the pair with the profiles' own
    parameters projected out (the Schur complement of the joint normal equations). A
    profile alone cannot tell a steep curved limb from a shifted edge; the group's many
    subpixel phases can. ``ramp0`` (E,): starting slopes; ``usable`` (E,): profiles that
    enter the shape estimate. Returns the last round's fits (``ramp``, ``curve`` set).
    """
    P = np.asarray(profiles, float)
    E, J = P.shape
    X = np.broadcast_to(np.asarray(x, float), (E, J)) if np.ndim(x) == 1 else np.asarray(x, float)
    d = np.asarray(ramp0, float).copy()
    q = np.zeros(E)
    fit = fit_erf_edges(P, x, ramp=d, curve=q)
    for _ in range(rounds):
        y = X - fit.x0[:, None]
        s = fit.s[:, None]
        z = y / s
        phi = 0.5 * (1.0 + erf(z / _SQRT2))
        dens = _INV_SQRT2PI * np.exp(-0.5 * z * z)
        rampc = y * phi + s * dens
        parab = 0.5 * ((y * y + s * s) * phi + y * s * dens)
        c = fit.contrast[:, None]
        qq, dd = q[:, None], d[:, None]
        # the profiles' levels a follow from the model: a = mean(P - the rest)
        rest = c * phi + dd * rampc + qq * parab
        a = np.mean(P - rest, axis=1, keepdims=True)
        r = P - a - rest
        Jp = np.stack([np.ones_like(phi), phi, dens * (-c / s) - dd * phi - qq * rampc,
                       dens * (-c / s) * z + dd * dens + qq * s * phi], axis=2)       # (E, J, 4)
        G = np.stack([rampc, parab], axis=2)                                          # (E, J, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            try:
                Ainv = np.linalg.pinv(np.einsum("eji,ejk->eik", Jp, Jp))
            except np.linalg.LinAlgError:
                break
            # M = I - Jp Ainv Jp^T applied to G and r
            JG = np.einsum("eji,ejk->eik", Jp, G)
            Jr = np.einsum("eji,ej->ei", Jp, r)
            GMG = np.einsum("eji,ejk->eik", G, G) - np.einsum("eij,eik,ekl->ejl", JG, Ainv, JG)
            GMr = np.einsum("eji,ej->ei", G, r) - np.einsum("eij,eik,ek->ej", JG, Ainv, Jr)
        moved = False
        for gk in np.unique(groups):
            m = (groups == gk) & usable & np.all(np.isfinite(GMG), axis=(1, 2)) & np.all(np.isfinite(GMr), axis=1)
            if np.count_nonzero(m) < 10:
                continue
            try:
                step = np.linalg.solve(GMG[m].sum(axis=0), GMr[m].sum(axis=0))
            except np.linalg.LinAlgError:
                continue
            sel = groups == gk
            d[sel] = d[sel][0] + step[0]
            q[sel] = q[sel][0] + step[1]
            moved |= bool(np.any(np.abs(step) > 1e-4))
        fit = fit_erf_edges(P, x, ramp=d, curve=q)
        if not moved:
            break
    return fit
