"""Equation-error identification: the seed's method (smooth, differentiate, Eqs. 6-8, regress).

Per drop, xi, zeta and theta are smoothed against tau by least-squares
polynomials whose degrees are chosen from the data (:mod:`dropfilm.smooth`),
differentiated twice, and turned into per-frame C_L, C_D, C_M, alpha and
alpha-dot by Eqs. 6-8. The frames of all drops are then pooled and the
polynomial models regressed on them: Eq. 9 for C_L (all six coefficients
floating, or CL0 held at a given value as in the seed's Eq. 13) and Eq. 11 for C_M.

Standard errors: the residuals of such a regression are strongly coloured (the
smoother makes neighbouring frames' errors alike), so the ordinary least-squares
covariance is too optimistic. The covariance reported is Morelli's correction
(Klein & Morelli, Aircraft System Identification, 2006, Sec. 6.5):

    Cov = (X^T X)^-1 [sum over drops X_d^T R_d X_d] (X^T X)^-1

with R_d the Toeplitz matrix of the biased residual autocorrelation estimate of
drop d (positive semi-definite by construction). The white-residual covariance
s^2 (X^T X)^-1 is reported beside it.
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
from scipy.linalg import toeplitz

from dropfilm.aero import (COEFF_NAMES, PolynomialAero, cl_regressors, cm_regressors, coefficients_from_derivatives,
                           g_delta2_over_l)
from dropfilm.dynamics import InitialState, simulate
from dropfilm.identify.drops import Drop, check_drops
from dropfilm.identify.result import CHANNELS, Identification, collinearity, fitted, resim_check
from dropfilm.smooth import PolynomialSmooth, fit_polynomial

log = logging.getLogger(__name__)


def smooth_drop(drop: Drop, *, criterion: str = "aicc") -> dict[str, PolynomialSmooth]:
    """Smoothing polynomials of xi, zeta and theta (rad) against tau for one drop."""
    l = drop.cfg.store.length_m
    w = {}
    for key, sig, scale in (("xi", drop.sigma_x_m, l), ("zeta", drop.sigma_z_m, l),
                            ("theta", drop.sigma_theta_deg, 1.0)):
        w[key] = None if sig is None else scale / sig
    return {"xi": fit_polynomial(drop.tau, drop.xi, criterion=criterion, weights=w["xi"]),
            "zeta": fit_polynomial(drop.tau, drop.zeta, criterion=criterion, weights=w["zeta"]),
            "theta": fit_polynomial(drop.tau, np.radians(drop.theta_deg), criterion=criterion,
                                    weights=w["theta"])}


def per_frame_coefficients(drop: Drop, smooths: dict[str, PolynomialSmooth], tau=None) -> dict:
    """Eqs. 6-8 from the smoothed derivatives at ``tau`` (default: the drop's frames).

    Returns a dict of arrays CL, CD, CM, alpha_deg, alpha_dot (rad/s), gamma (rad).
    """
    cfg = drop.cfg
    tau = drop.tau if tau is None else np.asarray(tau, float)
    xi, ze, th = smooths["xi"], smooths["zeta"], smooths["theta"]
    return coefficients_from_derivatives(
        th(tau), xi(tau, 1), ze(tau, 1), th(tau, 1), xi(tau, 2), ze(tau, 2), th(tau, 2),
        mu=cfg.mu(), k_yy=cfg.store.k_yy,
        g_delta2_over_l=g_delta2_over_l(cfg.store.length_m, cfg.flight.airspeed_m_s),
        delta_s=cfg.delta_s())


def coloured_middle(Jb: np.ndarray, r: np.ndarray, M_inv: np.ndarray) -> np.ndarray:
    """One block's term J_b^T R_b J_b of Morelli's coloured-residual covariance M^-1 [sum_b ...] M^-1:
    R_b the Toeplitz matrix of the block's error autocovariance, from its residuals ``r`` (biased
    estimate: PSD) with the fit's own share put back.

    The residuals of a least-squares fit are r = (I - H) e (H = J M^-1 J^T, the hat matrix), not the
    errors e: they lack the part the fit absorbed, largest at the lags over which the sensitivities
    vary. Under white errors of unit variance E[r_t r_(t+k)] = delta_k - H_(t,t+k), so the mean of
    the block's H over each diagonal (its Toeplitz matrix is PSD too) is added back, scaled by the
    block's error variance (the lag-0 autocovariance over 1 - the mean of H's diagonal): exact in
    expectation for white errors, to first order for coloured ones. Without it, on white errors,
    output-error's coloured bound was 0.74x the white one (the median over the 13 coefficients of
    known-truth drops), and the equation-error's 0.77-0.94x the empirical errors."""
    n = r.size
    acf = np.array([r[: n - k] @ r[k:] for k in range(n)]) / n
    Hb = Jb @ M_inv @ Jb.T
    h = np.array([np.trace(Hb, offset=k) for k in range(n)]) / n
    var = acf[0] / max(1.0 - h[0], 1e-3)
    return Jb.T @ toeplitz(acf + var * h) @ Jb


def _regress(X_blocks: list[np.ndarray], y_blocks: list[np.ndarray]):
    """OLS on pooled blocks; returns (beta, cov_coloured, cov_white, residual blocks)."""
    X = np.concatenate(X_blocks)
    y = np.concatenate(y_blocks)
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    XtX_inv = np.linalg.pinv(X.T @ X)
    n, p = X.shape
    res = [yb - Xb @ beta for Xb, yb in zip(X_blocks, y_blocks)]
    s2 = float(sum(np.sum(r**2) for r in res) / max(n - p, 1))
    middle = np.zeros((p, p))
    for Xb, r in zip(X_blocks, res):
        middle += coloured_middle(Xb, r, XtX_inv)
    cov_c = XtX_inv @ middle @ XtX_inv
    return beta, cov_c, s2 * XtX_inv, res


def equation_error(drops: Sequence[Drop], *, cl0: float | None = None, criterion: str = "aicc",
                   resimulate: bool = True, quiet: bool = False) -> Identification:
    """The seed's identification, pooled over drops.

    Parameters
    ----------
    drops : the drops (:func:`dropfilm.identify.load_drops`).
    cl0 : hold CL0 at this value (the seed's constrained variant, Eq. 13:
        ``cl0=0.044``); None lets all six C_L coefficients float (Eq. 12a).
    criterion : smoothing-degree criterion, "aicc" or "gcv".
    resimulate : re-simulate each drop with the identified model (Eq. 5) from the
        smoothed position and attitude at release, u = U, w = 0, q = 0.

    Returns
    -------
    Identification with method "equation-error"; ``covariance`` is the
    coloured-residual (Morelli) covariance of the 13 coefficients (C_L and C_M
    blocks; no cross terms), ``covariance_alt`` the white one.
    """
    check_drops(drops)
    smooths = [smooth_drop(d, criterion=criterion) for d in drops]
    frames = [per_frame_coefficients(d, s) for d, s in zip(drops, smooths)]
    Xl = [cl_regressors(f["alpha_deg"], f["alpha_dot"]) for f in frames]
    Xm = [cm_regressors(f["alpha_deg"], f["alpha_dot"]) for f in frames]
    yl = [f["CL"] for f in frames]
    ym = [f["CM"] for f in frames]
    cov_c = np.zeros((13, 13))
    cov_w = np.zeros((13, 13))
    if cl0 is None:
        bl, cl_c, cl_w, _ = _regress(Xl, yl)
        cov_c[:6, :6], cov_w[:6, :6] = cl_c, cl_w
    else:
        b5, cl_c, cl_w, _ = _regress([x[:, 1:] for x in Xl], [y - cl0 for y in yl])
        bl = np.concatenate([[cl0], b5])
        cov_c[1:6, 1:6], cov_w[1:6, 1:6] = cl_c, cl_w
    bm, cm_c, cm_w, _ = _regress(Xm, ym)
    cov_c[6:, 6:], cov_w[6:, 6:] = cm_c, cm_w
    estimate = np.concatenate([bl, bm])
    alpha = np.concatenate([f["alpha_deg"] for f in frames])
    alpha_dot = np.concatenate([f["alpha_dot"] for f in frames])
    coll = collinearity(alpha, alpha_dot, warn=False)     # (said once below, as what it means)
    model = PolynomialAero.from_vector(estimate)
    resim = tuple(_resimulate(d, s, model) for d, s in zip(drops, smooths)) if resimulate else ()
    per_frame = tuple({"frame": d.frame, "t_s": d.t_s, "alpha_deg": f["alpha_deg"],
                       "alpha_dot": f["alpha_dot"], "CL": f["CL"], "CD": f["CD"], "CM": f["CM"]}
                      for d, f in zip(drops, frames))
    l_of = [d.cfg.store.length_m for d in drops]
    noise = {d.name: {"x_m": s["xi"].sigma * l, "z_m": s["zeta"].sigma * l,
                      "theta_deg": float(np.degrees(s["theta"].sigma))}
             for d, s, l in zip(drops, smooths, l_of)}
    free = np.ones(13, bool)
    if cl0 is not None:
        free[0] = False
    info = {"variant": "CL0 fixed" if cl0 is not None else "all coefficients floating",
            "cl0_fixed": cl0, "smoothing_criterion": criterion,
            "smoothing_degrees": {d.name: {k: s[k].degree for k in ("xi", "zeta", "theta")}
                                  for d, s in zip(drops, smooths)}}
    return fitted(drops, log, quiet, method="equation-error", param_names=COEFF_NAMES, estimate=estimate,
                  covariance=cov_c, free=free, resim=resim, per_frame=per_frame, noise=noise, collinearity=coll,
                  info=info, covariance_alt=cov_w, alt_label="std_errors_white")


def release_state(drop: Drop, smooths: dict[str, PolynomialSmooth]) -> InitialState:
    """Position and attitude at release (t = 0) from the smoothing polynomials; u = U, w = q = 0."""
    l = drop.cfg.store.length_m
    return InitialState(x_m=float(smooths["xi"](0.0)) * l, z_m=float(smooths["zeta"](0.0)) * l,
                        theta_deg=float(np.degrees(smooths["theta"](0.0))))


# The re-simulation's work limit (right-hand side evaluations): a drop takes about 200 (the three
# fixtures' drops: 176-260); a model regressed from a film.toml that is not the film's (the airspeed
# ten times the film's) can make the motion so stiff that the integrator would crawl for hours. Past
# the limit the re-simulation is abandoned (NaN, said in a warning), as a tumble's frames are.
RESIM_MAX_EVALUATIONS = 10_000


def _resimulate(drop: Drop, smooths, model: PolynomialAero):
    init = release_state(drop, smooths)
    try:
        sim = simulate(drop.cfg.store, drop.cfg.flight, [model], init, drop.t_s, rtol=1e-8, atol=1e-8,
                       max_evaluations=RESIM_MAX_EVALUATIONS)
    except RuntimeError as exc:
        log.warning("%s: the equation-error model's re-simulation was abandoned (%s): is film.toml's "
                    "flight condition the film's?", drop.name, exc)
        nan = np.full(len(drop), np.nan)
        return resim_check(drop, nan, nan, nan, nan, nan, nan, nan, nan)
    if not np.all(np.isfinite(sim.z_m)):
        log.warning("%s: the equation-error model's re-simulation leaves the model's range "
                    "(|alpha| > 90 deg) after %d of %d frames", drop.name,
                    int(np.sum(np.isfinite(sim.z_m))), len(drop))
    return resim_check(drop, sim.x_m, sim.z_m, sim.theta_deg, sim.alpha_deg, sim.alpha_dot,
                       sim.CL, sim.CD, sim.CM)


__all__ = ["equation_error", "smooth_drop", "per_frame_coefficients", "release_state", "CHANNELS"]
