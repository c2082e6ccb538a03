"""Output-error identification: integrate Eq. 5 and fit the measured x, z, theta directly.

    output_error(drops, *, effects=(), start=None, fix=None, quiet=False,
                 noise=None, refine_noise=True, correlated=False) -> Identification

The parameters, the model of each drop and its batched simulation are :mod:`dropfilm.identify.model`
(:class:`_Model`); this module fits it.

Cost: sum over drops, frames and channels of (model - measured)^2 / sigma^2.
sigma is the per-frame value from the frame reader when trajectory.csv has
sigma_x_m, sigma_z_m, sigma_theta_deg (used as relative weights), times one
factor per drop and channel estimated from the residuals (so a reader that is
optimistic about its precision does not make the bounds optimistic); without
per-frame values, one sigma per drop and channel is estimated from the
residuals (started from the smoothing residuals of :mod:`dropfilm.smooth`).
The fit is refined until those noise estimates settle (each refinement is a
further minimisation, from the previous solution).

``noise``: the starting noise per drop and channel instead of the smoothing
residuals, as a mapping film name -> {"x_m": m, "z_m": m, "theta_deg": deg} (the
form of :attr:`Identification.noise`) or an :class:`Identification` (its
``noise``); drops it does not name start from their smoothing residuals. With
per-frame sigmas it is the mean sigma (the relative weights still apply). A
caller refitting a model it has fitted before (the diagnosis: each candidate
effect from the same baseline) passes that fit's noise, and the refinement
usually stops after one minimisation instead of two to four; it converges to
the same self-consistent noise either way (to the 20 % of MAX_NOISE_PASSES).
``refine_noise=False`` holds the noise at its starting values (one
minimisation; the standard errors are then those of that noise): for a caller
that knows the noise, e.g. from the frames themselves.

``correlated``: where the trajectories carry the reader's per-frame error
correlations (trajectory.csv's corr_x_z, corr_x_theta, corr_z_theta: a drop's
``corr``), each frame's three residuals are whitened by them, so that the cost is
the likelihood of correlated errors and the bound their Cramer-Rao bound. The frame
reader's c.g. and axis angle share the store axis's error (its z and theta errors
correlate by about +0.5 on rendered film, :func:`dropfilm.reduce.cg_covariance`).
Off by default: on 65 rendered campaigns it lowered C_M's error by 8 % (95 %:
1-14 %) and raised C_L's by 10 % (-3..+24 %, not significant): docs/decisions/measurement-log.md.

Minimiser: :func:`scipy.optimize.least_squares` on scaled parameters, trust-region
reflective where an effect's parameter is bounded (so the bounds are honoured), else
Levenberg-Marquardt. The Jacobian is by forward
differences, all perturbed models of a drop (and all drops sharing a store and
flight condition) integrated in one batched call of :func:`simulate`, so that the
integrator takes the same steps for every member and its error cancels in the
differences.

Standard errors: the Cramer-Rao bound (J^T W J)^-1 at the solution
(``covariance``); ``covariance_alt`` ("std_errors_coloured" in the JSON) is the
same corrected for coloured residuals (Morelli's method, per drop and channel, the
residuals' autocovariance with the fit's own share put back: on white errors it then
equals the white bound), which is the honest figure when the model misses physics.

``start``: None (the equation-error estimate, and the smoothed release state;
if that model leaves the model's range the linear part alone, or zero, whichever
fits better), an :class:`Identification` (every parameter it has with the same
name) or a dict name -> value. ``fix``: dict name -> value of parameters held
fixed (e.g. ``{"CL0": 0.044}``, the seed's constraint of Eq. 13).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from dropfilm.aero import COEFF_NAMES, cl_regressors, cm_regressors
from dropfilm.effects import Effect
from dropfilm.errors import InputError
from dropfilm.identify.drops import Drop, check_drops
from dropfilm.identify.equation import coloured_middle, equation_error, smooth_drop
from dropfilm.identify.model import FD_STEP, _Model, _start_vector
# (the model's names, importable from here too)
from dropfilm.identify.model import (FIT_INTEGRATOR, INIT_NAMES, NONFINITE_RESIDUAL,  # noqa: F401
                                     _correlation_factor, _overrides, _Param)
from dropfilm.identify.result import CHANNELS, Identification, collinearity, fitted, resim_check

log = logging.getLogger(__name__)

# Stopping: the cost is chi^2/2 ~ N/2 (N ~ 350 residuals); ftol 1e-6 stops when a step
# gains < ~2e-4 in chi^2/2, i.e. within ~0.02 standard deviations of the optimum along
# any direction. Along the long curved valleys of poorly determined directions (the
# seed's tolerance) Levenberg-Marquardt crawls; MAX_EVALUATIONS caps one minimisation.
# A minimisation stopped by that cap has not found the minimum: it is continued from where
# it stopped (a fresh trust region, which is what lets LM leave a valley it has been
# crawling along), up to MAX_CONTINUATIONS times. A fit still at the cap after them is
# reported as not converged (info["success"] False and a warning that says so).
FTOL = 1e-6
XTOL = 1e-6
MAX_EVALUATIONS = 60
MAX_CONTINUATIONS = 4
RESTART_CHI2 = 5.0      # a first fit beyond this chi^2 per degree of freedom is repeated from the other starts
RESTART_PROBE_EVALUATIONS = 25   # ... each probed this long first, and fitted on only if it is then below the first
MAX_NOISE_PASSES = 4   # refits while the per-channel noise estimates change by more than 20 %


class _Problem:
    """least_squares callbacks on scaled free parameters s: theta = theta0 + scale * s.

    Every evaluation integrates the base models *and* their forward-difference
    perturbations in one batch (a batch of 50 costs little more than one of 3,
    the integrator's overhead dominates), so the Jacobian at an accepted point is
    already there when the minimiser asks for it.

    ``alone``: the residuals are those of the base models integrated alone (the Jacobian still
    from the batch), so that a point is accepted only where the model reaches the frames as it
    is reported (:func:`_identification` integrates it alone): see :func:`_refit_alone`.
    """

    def __init__(self, model: _Model, theta0: np.ndarray, free: np.ndarray, alone: bool = False):
        self.m = model
        self.theta0 = theta0.copy()
        self.free = np.flatnonzero(free)
        self.scale = np.array([model.params[i].scale for i in self.free])
        self._cache: dict = {}
        self.n_sim = 0
        self.alone = alone
        self.others: list[np.ndarray] = []     # other starts to retry from (_safe_start, _restart_if_misfit)

    def theta(self, s: np.ndarray) -> np.ndarray:
        th = self.theta0.copy()
        th[self.free] += self.scale * s
        return th

    def bounds(self):
        lo = np.array([self.m.params[i].lower for i in self.free]) - self.theta0[self.free]
        hi = np.array([self.m.params[i].upper for i in self.free]) - self.theta0[self.free]
        return lo / self.scale, hi / self.scale

    def _evaluate(self, s: np.ndarray):
        key = s.tobytes()
        if key in self._cache:
            return self._cache[key]
        th = self.theta(s)
        members, where = [], []
        for d in range(len(self.m.drops)):
            members.append((d, th))
            where.append((d, None))
            for c, i in enumerate(self.free):
                if self.m.affects(i, d):
                    tp = th.copy()
                    tp[i] += self.scale[c] * FD_STEP
                    members.append((d, tp))
                    where.append((d, c))
        sims = self.m.simulate(members)
        self.n_sim += 1
        base_at = [k for k, (d, c) in enumerate(where) if c is None]
        if not np.any(s) and not all(np.all(np.isfinite(sims[k]["z_m"])) for k in base_at):
            # the start's base models unreached in the batch: a perturbation that tumbled ends the shared
            # integration for all, and a start whose models fly (_safe_start integrated them alone) would
            # look unreached with a zero Jacobian, a fit "converged" at its start (chi^2 1e8). The base
            # models alone tell; if they fly, the start's batch is integrated split. (Only the start: at a
            # trial step an unreached batch is a large residual the minimiser steps back from, and
            # splitting every such batch tripled the effects fits' time.)
            alone = self.m.simulate([members[k] for k in base_at])
            if all(np.all(np.isfinite(a["z_m"])) for a in alone):
                sims = self.m.simulate(members, split=True)
        base = {where[k][0]: self.m.residual(where[k][0], sims[k]) for k in base_at}
        base_sims = [sims[k] for k in base_at]
        rows = np.cumsum([0] + [3 * len(dr) for dr in self.m.drops])
        J = np.zeros((rows[-1], self.free.size))
        for k, (d, c) in enumerate(where):
            if c is not None:
                J[rows[d]:rows[d + 1], c] = (self.m.residual(d, sims[k]) - base[d]) / FD_STEP
        if self.alone:
            base_sims = self.m.simulate([members[k] for k in base_at])
            base = {where[k][0]: self.m.residual(where[k][0], sim) for k, sim in zip(base_at, base_sims)}
        r = np.concatenate([base[d] for d in range(len(self.m.drops))])
        if len(self._cache) > 4:
            self._cache.clear()
        self._cache[key] = (r, J, base_sims)
        return self._cache[key]

    def fun(self, s: np.ndarray) -> np.ndarray:
        return self._evaluate(s)[0]

    def jac(self, s: np.ndarray) -> np.ndarray:
        return self._evaluate(s)[1]

    def sims(self, s: np.ndarray) -> list:
        return self._evaluate(s)[2]


def _noise_from_residuals(model: _Model, sims, rel: list[np.ndarray], n_free: int) -> list[np.ndarray]:
    """One sigma per drop and channel from the residuals (dof-corrected), times the relative weights."""
    N = sum(3 * len(d) for d in model.drops)
    dof = max(1.0 - n_free / N, 0.1)
    out = []
    for d, sim in enumerate(sims):
        r = model.raw_residual(d, sim) / rel[d]
        ok = np.isfinite(r)
        count = ok.sum(axis=1)
        # a channel the model never reached (all NaN: a trial that tumbles) falls back to 1
        level = np.sqrt(np.where(ok, r, 0.0) ** 2 @ np.ones(r.shape[1]) / np.maximum(count, 1) / dof)
        level = np.where(count > 0, level, np.nan)
        level = np.where(np.isfinite(level) & (level > 0), level, 1.0)
        out.append(level[:, None] * rel[d])
    return out


def _given_noise(noise, drops, default: list[np.ndarray], rel: list[np.ndarray]) -> list[np.ndarray]:
    """Starting sigma (3, n) per drop from a caller's noise per film and channel (see module doc)."""
    table = noise.noise if isinstance(noise, Identification) else noise
    unknown = [n for n in table if n not in {d.name for d in drops}]
    if unknown:
        raise ValueError(f"output_error: noise names unknown films {unknown}")
    out = []
    for d, drop in enumerate(drops):
        if drop.name not in table:
            out.append(default[d])
            continue
        level = np.array([float(table[drop.name][c]) for c in CHANNELS])
        if not np.all(np.isfinite(level) & (level > 0)):
            raise ValueError(f"output_error: the noise of {drop.name} must be positive and finite, got {level}")
        out.append(level[:, None] * rel[d])
    return out


def _relative_weights(drop: Drop) -> np.ndarray:
    rel = np.ones((3, len(drop)))
    for c, s in enumerate((drop.sigma_x_m, drop.sigma_z_m, drop.sigma_theta_deg)):
        if s is not None:
            rel[c] = s / np.mean(s)
    return rel


def _coloured_covariance(J: np.ndarray, r: np.ndarray, rows: np.ndarray, M_inv: np.ndarray) -> np.ndarray:
    """Morelli's correction: M^-1 [sum_blocks J_b^T R_b J_b] M^-1, blocks = drop x channel, each
    block's term from its residuals with the fit's own share put back
    (:func:`dropfilm.identify.equation.coloured_middle`: on white errors the result equals the white
    covariance)."""
    middle = np.zeros((J.shape[1], J.shape[1]))
    for d in range(len(rows) - 1):
        n = (rows[d + 1] - rows[d]) // 3
        for c in range(3):
            sl = slice(rows[d] + c * n, rows[d] + (c + 1) * n)
            middle += coloured_middle(J[sl], r[sl], M_inv)
    return M_inv @ middle @ M_inv


def output_error(drops: Sequence[Drop], *, effects: Sequence[Effect] = (), start=None,
                 fix: Mapping[str, float] | None = None, quiet: bool = False,
                 noise: "Mapping[str, Mapping[str, float]] | Identification | None" = None,
                 refine_noise: bool = True, correlated: bool = False) -> Identification:
    """Output-error identification pooled over drops (see the module docstring).

    ``noise`` (starting noise per drop and channel) and ``refine_noise`` are
    described there; the defaults (None, True) are the smoothing residuals, refined.

    Returns
    -------
    Identification with method "output-error": the coefficients, each drop's
    release state and the effects' parameters, their Cramer-Rao covariance and
    correlations, the noise per drop and channel, and the re-simulation of each drop.
    """
    check_drops(drops)
    effects = tuple(effects)
    fix = dict(fix or {})
    model, theta, free, rel = _prepared_model(drops, effects, start, fix, noise, correlated)
    prob = _safe_start(model, theta, free, fix)
    fit = _fit_refining_noise(model, prob, free, rel, cold=start is None, refine_noise=refine_noise, quiet=quiet)
    return _identification(model, fit, free, effects, fix, quiet)


def _prepared_model(drops, effects: tuple, start, fix: dict, noise, correlated: bool):
    """The model (scaled by the visited alpha, alpha-dot of the start), the start vector, which
    parameters are free, and each drop's relative weights; the model's noise at its starting values."""
    ee = None
    if start is None or not isinstance(start, Identification):
        ee = equation_error(drops, resimulate=False, quiet=True)   # a start only: its notes are not news
    # visited (alpha, alpha-dot): the equation-error estimate of them (the start's scale)
    visited = (ee if ee is not None else start).per_frame
    a = np.concatenate([pf["alpha_deg"] for pf in visited])
    q = np.concatenate([pf["alpha_dot"] for pf in visited])
    ok = np.isfinite(a) & np.isfinite(q)
    X = np.concatenate([cl_regressors(a[ok], q[ok]), cm_regressors(a[ok], q[ok])], axis=1)
    model = _Model(drops, effects, np.sqrt(np.mean(X**2, axis=0)), correlated=correlated)
    unknown = [n for n in fix if n not in model.names]
    if unknown:
        raise ValueError(f"output_error: fix names unknown parameters {unknown}; known: {model.names}")
    sm = [smooth_drop(d) for d in drops]
    theta = _start_vector(model, drops, start, ee, sm)
    free = np.ones(len(theta), bool)
    for n, v in fix.items():
        theta[model.names.index(n)] = float(v)
        free[model.names.index(n)] = False
    rel = [_relative_weights(d) for d in drops]
    # starting noise: the smoothing residuals per drop and channel (x, z in m, theta in deg)
    l_of = [d.cfg.store.length_m for d in drops]
    model.sigma = [np.array([[s["xi"].sigma * l], [s["zeta"].sigma * l], [np.degrees(s["theta"].sigma)]])
                   * r for s, l, r in zip(sm, l_of, rel)]
    if noise is not None:
        model.sigma = _given_noise(noise, drops, model.sigma, rel)
    return model, theta, free, rel


@dataclass
class _Fit:
    """Where the minimisations ended: the solution, its parameter vector, the weighted Jacobian and
    residuals there (by the final noise), the problem and the counts for ``info``."""

    sol: object
    theta: np.ndarray
    J: np.ndarray
    r: np.ndarray
    prob: _Problem
    passes: int
    n_sim: int
    continued: int


def _fit_refining_noise(model: _Model, prob: _Problem, free: np.ndarray, rel: list, *, cold: bool,
                        refine_noise: bool, quiet: bool) -> _Fit:
    """Minimise, re-estimate the noise from the residuals, and again, until it settles (by 20 %) or
    MAX_NOISE_PASSES; a cold start's first fit that ends far from the data is retried from the other
    starts (:func:`_restart_if_misfit`). Where the fit ends in a model that reaches every frame only
    in the batch that fitted it, it is repeated with each trial integrated alone (:func:`_refit_alone`)."""
    sigma0 = [s.copy() for s in model.sigma]
    fit = _noise_passes(model, prob, free, rel, cold=cold, refine_noise=refine_noise, quiet=quiet)
    if np.isfinite(_start_cost(model, fit.theta)) or not np.isfinite(_start_cost(model, prob.theta0)):
        return fit
    return _refit_alone(model, fit, prob.theta0, sigma0, free, rel, refine_noise=refine_noise, quiet=quiet)


def _noise_passes(model: _Model, prob: _Problem, free: np.ndarray, rel: list, *, cold: bool,
                  refine_noise: bool, quiet: bool) -> _Fit:
    """The minimisations and noise re-estimates of :func:`_fit_refining_noise`."""
    drops = model.drops
    n_sim = 0
    continued = 0      # minimisations continued after stopping at the evaluation cap (_minimise)
    kept = None
    rows = np.cumsum([0] + [3 * len(dr) for dr in drops])     # each drop's rows in r and J
    for passes in range(1, MAX_NOISE_PASSES + 1):
        sol = _minimise(prob)
        n_sim += prob.n_sim
        continued += sol.continuations
        if passes == 1 and cold:
            # (a cold start only: a start given is a fit already made, e.g. the diagnosis's refits of
            # its working model with an effect added, whose misfit is the effect's and whose other
            # starts it tries itself)
            sol, prob, n_sim = _restart_if_misfit(sol, prob, model, free, n_sim, quiet)
        theta = prob.theta(sol.x)
        if kept is not None and not np.isfinite(_start_cost(model, theta)):
            # this pass's model reaches every frame only in the batch that fitted it (the pitch has stiffened:
            # a noise estimate that made one channel's weight run away): the previous pass's is kept
            log.log(logging.DEBUG if quiet else logging.WARNING,
                    "output-error: noise pass %d ended in a model that does not reach every frame; "
                    "pass %d's fit is kept", passes, passes - 1)
            sol, theta, J, r, model.sigma, prob = kept
            passes -= 1
            break
        r_old, J, sims = prob._evaluate(sol.x)
        new_sigma = _noise_from_residuals(model, sims, rel, int(free.sum())) if refine_noise else model.sigma
        ratio = np.concatenate([(ns[:, 0] / os[:, 0]) for ns, os in zip(new_sigma, model.sigma)])
        J = _reweighted_jacobian(model, J, new_sigma, rows)
        model.sigma = new_sigma
        r = np.concatenate([model.residual(d, s) for d, s in enumerate(sims)])
        if np.all(np.abs(np.log(ratio)) < np.log(1.2)) or passes == MAX_NOISE_PASSES:
            break
        kept = (sol, theta, J, r, model.sigma, prob)
        prob = _Problem(model, theta, free, alone=prob.alone)
    return _Fit(sol=sol, theta=theta, J=J, r=r, prob=prob, passes=passes, n_sim=n_sim, continued=continued)


def _reweighted_jacobian(model: _Model, J: np.ndarray, new_sigma: list, rows: np.ndarray) -> np.ndarray:
    """The Jacobian at the solution, weighted by ``new_sigma`` instead of the model's current noise."""
    w = np.concatenate([(os / ns).ravel() for os, ns in zip(model.sigma, new_sigma)])
    Jw = J * w[:, None]
    for d, (W, L) in enumerate(zip(model.white, model.white_inv)):
        if W is not None:      # whitened rows: undo the whitening, rescale, whiten again (per frame)
            sl, n = slice(rows[d], rows[d + 1]), len(model.drops[d])
            A = np.einsum("icd,di,ide->ice", W, model.sigma[d] / new_sigma[d], L)
            Jw[sl] = np.einsum("ice,eip->cip", A, J[sl].reshape(3, n, -1)).reshape(3 * n, -1)
    return Jw


def _covariances(model: _Model, fit: _Fit, free: np.ndarray, quiet: bool):
    """The Cramer-Rao covariance (J^T W J)^-1 of the parameters, its coloured-residual correction
    (:func:`_coloured_covariance`) and the information matrix's rank (warned about when short)."""
    J, r = fit.J, fit.r
    rows = np.cumsum([0] + [3 * len(dr) for dr in model.drops])
    M = J.T @ J
    M_inv = np.linalg.pinv(M, rcond=1e-12, hermitian=True)
    rank = np.linalg.matrix_rank(M, hermitian=True)
    if rank < M.shape[0]:
        log.log(logging.DEBUG if quiet else logging.WARNING,
                "output-error: the information matrix has rank %d of %d; some parameters are "
                "not identifiable from these drops (their bounds are meaningless)", rank, M.shape[0])
    D = np.diag(fit.prob.scale)
    fi = np.flatnonzero(free)
    n = len(fit.theta)
    cov = np.zeros((n, n))
    cov[np.ix_(fi, fi)] = D @ M_inv @ D
    cov_c = np.zeros_like(cov)
    cov_c[np.ix_(fi, fi)] = D @ _coloured_covariance(J, r, rows, M_inv) @ D
    return cov, cov_c, rank


def _identification(model: _Model, fit: _Fit, free: np.ndarray, effects: tuple, fix: dict,
                    quiet: bool) -> Identification:
    """The Identification of the fit: covariances, the re-simulation of each drop and ``info``."""
    drops, theta, sol, r = model.drops, fit.theta, fit.sol, fit.r
    cov, cov_c, rank = _covariances(model, fit, free, quiet)
    final = model.simulate([(d, theta) for d in range(len(drops))], full=True)
    for dr, sim in zip(drops, final):
        if not np.all(np.isfinite(sim["z_m"])):
            log.warning("output-error: %s: the identified model does not reach every frame "
                        "(it tumbles or stiffens); the fit is not trustworthy", dr.name)
    resim = tuple(resim_check(dr, s["x_m"], s["z_m"], s["theta_deg"], s["alpha_deg"], s["alpha_dot"],
                              s["CL"], s["CD"], s["CM"]) for dr, s in zip(drops, final))
    per_frame = tuple({"frame": dr.frame, "t_s": dr.t_s, "alpha_deg": s["alpha_deg"], "alpha_dot": s["alpha_dot"],
                       "CL": s["CL"], "CD": s["CD"], "CM": s["CM"]} for dr, s in zip(drops, final))
    a = np.concatenate([s["alpha_deg"] for s in final])
    q = np.concatenate([s["alpha_dot"] for s in final])
    coll = collinearity(a, q, warn=False)      # (said once below, as what it means for the coefficients)
    noise = {dr.name: {c: float(np.mean(s[k])) for k, c in enumerate(CHANNELS)}
             for dr, s in zip(drops, model.sigma)}
    info = {"success": bool(sol.success), "message": str(sol.message), "integrations": int(fit.n_sim),
            "minimiser": sol.method_used, "evaluations": int(sol.nfev), "continued": int(fit.continued),
            "noise_passes": fit.passes, "cost": float(sol.cost),
            "chi2_per_dof": float(r @ r / max(r.size - free.sum(), 1)),
            "n_residuals": int(r.size), "n_free": int(free.sum()), "rank": int(rank),
            "effects": [e.id for e in effects], "fixed": fix,
            "per_frame_sigmas": [d.name for d in drops if d.sigma_x_m is not None]}
    if not sol.success:
        _warn_not_converged(sol, effects)
    return fitted(drops, log, quiet, method="output-error", param_names=model.names, estimate=theta,
                  covariance=cov, free=free, resim=resim, per_frame=per_frame, noise=noise, collinearity=coll,
                  info=info, covariance_alt=cov_c, alt_label="std_errors_coloured")


def _warn_not_converged(sol, effects: tuple) -> None:
    what = f" (with {', '.join(e.id for e in effects)})" if effects else ""
    capped = sol.status == 0
    log.warning("output-error%s: the fit did not converge: %s; its coefficients and standard errors "
                "are not a minimum of the misfit and should not be used", what,
                f"it was still improving after {sol.nfev} evaluations"
                + (f" ({sol.continuations} restarts from where it stopped)" if sol.continuations else "")
                if capped else str(sol.message))


def _refit_alone(model: _Model, fit: _Fit, theta0: np.ndarray, sigma0: list, free: np.ndarray, rel: list, *,
                 refine_noise: bool, quiet: bool) -> _Fit:
    """The fit again from its start ``theta0`` and starting noise ``sigma0``, each trial point's residuals
    from its models integrated alone, where ``fit`` ended in a model that reaches every frame only in the
    batch that fitted it.

    The members of a batch share the integrator's steps and its error norm (the RMS over all their
    states): near FIT_INTEGRATOR's evaluation cap a batch can reach every frame where its base model
    alone (as :func:`_identification` reports it and the diagnosis reads it) gives up at the first. On
    the drag film's seed 1 (fixtures/diagnose-drag-s1) the working model after drag has a stiff pitch
    (C_M0 7.9, b4 -2811), and the aircraft-motion refits of it ended so: reported with no frames, they
    counted as ending worse than the model they nest. Refitted, a step is accepted only where the model
    alone reaches the frames. The refit is kept if its model reaches them alone; else ``fit`` is."""
    sigma_end = model.sigma
    model.sigma = [s.copy() for s in sigma0]
    again = _noise_passes(model, _Problem(model, theta0, free, alone=True), free, rel, cold=False,
                          refine_noise=refine_noise, quiet=quiet)
    reaches = np.isfinite(_start_cost(model, again.theta))
    log.log(logging.DEBUG if quiet else logging.INFO,
            "output-error: the fit ended in a model that reaches every frame only in the batch that fitted it; "
            "refitted with each trial integrated alone, it %s", "does" if reaches else "does not either")
    if not reaches:
        model.sigma = sigma_end
        fit.n_sim += again.n_sim
        return fit
    again.n_sim += fit.n_sim
    again.continued += fit.continued
    return again


def _restart_if_misfit(sol, prob: _Problem, model: _Model, free: np.ndarray, n_sim: int, quiet: bool):
    """The first fit from the other starts too, where it ended far from the data.

    The first pass weights the channels by the smoothing residuals, which are the data's noise
    within a factor of about 1.5: a fit whose chi^2 per degree of freedom then exceeds RESTART_CHI2
    has stopped in a local minimum (or the model misses something large), and the noise refinement
    that follows would take its residuals for noise and keep it (fixtures/identify-restart: from the
    best start the first fit ends at chi^2 89 per degree of freedom, C_L 0.4 off everywhere; from the
    next it ends at 1.2; tests/identify/test_identify_restart.py). The lowest cost over the starts
    of :func:`_safe_start` is kept. Only for a cold start (``output_error(start=None)``): the
    diagnosis refits its working model from its own fit, and there every refit of a candidate
    that does not explain the misfit would probe every start (a 40-frame film's diagnosis, in one
    process on a 2-core machine: 151 s with the restart in every refit, 83 s with it for the
    baseline only)."""
    dof = max(sol.fun.size - int(free.sum()), 1)
    if 2.0 * sol.cost / dof <= RESTART_CHI2 or not prob.others:
        return sol, prob, n_sim
    best = (sol, prob)
    for start in prob.others:
        # a short probe first: where the model misses physics every start ends at the same misfit,
        # and a full fit from each would only cost time (the diagnosis's baseline fits)
        p2 = _Problem(model, start, free)
        probe = _minimise(p2, max_nfev=RESTART_PROBE_EVALUATIONS, continue_capped=False)
        n_sim += p2.n_sim
        if not probe.cost < best[0].cost:
            continue
        p3 = _Problem(model, p2.theta(probe.x), free)
        s3 = _minimise(p3)
        n_sim += p3.n_sim
        if s3.cost < best[0].cost:
            best = (s3, p3)
    if best[1] is not prob:
        log.log(logging.DEBUG if quiet else logging.INFO,
                "output-error: the first fit ended at chi^2 %.3g per degree of freedom; another start "
                "reached %.3g", 2.0 * sol.cost / dof, 2.0 * best[0].cost / dof)
    return best[0], best[1], n_sim


def _minimise(prob: _Problem, max_nfev: int | None = None, continue_capped: bool = True):
    """Levenberg-Marquardt (MINPACK) when nothing is bounded, else trust-region reflective.

    A minimisation that stops at ``max_nfev`` (status 0) is continued from where it stopped, up to
    :data:`MAX_CONTINUATIONS` times (``continue_capped``; the restart probes are short on purpose
    and are not continued). ``sol.nfev`` is then the total and ``sol.continuations`` the count.
    ``max_nfev`` None: :data:`MAX_EVALUATIONS` (read at the call)."""
    max_nfev = MAX_EVALUATIONS if max_nfev is None else max_nfev
    lo, hi = prob.bounds()
    x0 = np.zeros(prob.free.size)
    bounded = bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))
    nfev, continuations = 0, 0
    while True:
        if bounded:
            sol = least_squares(prob.fun, x0, jac=prob.jac, bounds=(lo, hi), method="trf", x_scale=1.0,
                                ftol=FTOL, xtol=XTOL, gtol=1e-10, max_nfev=max_nfev)
        else:
            sol = least_squares(prob.fun, x0, jac=prob.jac, method="lm", x_scale=1.0,
                                ftol=FTOL, xtol=XTOL, gtol=1e-10, max_nfev=max_nfev)
        nfev += int(sol.nfev)
        if sol.status != 0 or not continue_capped or continuations >= MAX_CONTINUATIONS:
            break
        continuations += 1
        x0 = sol.x
    sol.nfev = nfev
    sol.continuations = continuations
    sol.method_used = "trf" if bounded else "lm"
    return sol


def _start_cost(model: _Model, theta: np.ndarray) -> float:
    """chi^2 of the base models alone (no perturbations); inf if a drop is not reached."""
    sims = model.simulate([(d, theta) for d in range(len(model.drops))])
    if not all(np.all(np.isfinite(sim["z_m"])) for sim in sims):
        return np.inf
    r = np.concatenate([model.residual(d, sim) for d, sim in enumerate(sims)])
    return float(r @ r)


def _safe_start(model: _Model, theta: np.ndarray, free: np.ndarray, fix) -> _Problem:
    """A problem at the best of three starts: the given one, its linear part alone, zero.

    The equation-error estimate of the cubic terms can be wild (it differentiates noisy
    data twice) and put the start beyond a cliff where the model tumbles; the linear
    part of it or no aerodynamics at all can be far better places to start.
    """
    candidates = [theta]
    tame = theta.copy()
    for j, n in enumerate(COEFF_NAMES):
        if n in ("a3", "a4", "a5", "b3", "b4", "b5", "b6") and n not in fix:
            tame[j] = 0.0
    candidates.append(tame)
    zero = tame.copy()
    for j, n in enumerate(COEFF_NAMES):
        if n not in fix:
            zero[j] = 0.0
    candidates.append(zero)
    costs = [_start_cost(model, c) for c in candidates]
    k = int(np.argmin(costs))
    if not np.isfinite(costs[k]):
        raise InputError("output-error: no starting model keeps the store within the model's range "
                         "(|alpha| < 90 deg) over these frames")
    if k:
        log.info("output-error: starting from %s (chi^2 %.3g instead of %.3g)",
                 ("", "the linear part of the start", "zero aerodynamic coefficients")[k], costs[k], costs[0])
    prob = _Problem(model, candidates[k], free)
    # the other starts that keep the store in range, best first: where the fit from the best start
    # ends far from the data, it is repeated from these (output_error, RESTART_CHI2)
    prob.others = [candidates[i] for i in np.argsort(costs) if i != k and np.isfinite(costs[i])]
    return prob
