"""The global stage of a candidate's refit: its starts, and the local fits from them (:func:`_fit_from_starts`)."""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings
from typing import Callable, Sequence

import numpy as np

from dropfilm.aero import COEFF_NAMES
from dropfilm.diagnose.noise import CHANNELS
from dropfilm.diagnose.selection import NESTED_TOLERANCE, _reaches, nested_excess, weighted_ssr
from dropfilm.effects import Effect, ordered
from dropfilm.errors import InputError

log = logging.getLogger(__name__)


# ----------------------------------------------------------------- fitting adapter
FitFunction = Callable[..., object]


def _default_fit(drops, *, effects=(), start=None, **options):
    from dropfilm.identify import output_error
    # The refits' collinearity and rank notes are in each result; the identification
    # has already warned once about the same regressors. ``options``: output_error's noise options.
    return output_error(drops, effects=tuple(effects), start=start, quiet=True, **options)


def _start_with(current_fit, effect: Effect, guess: Sequence[float], drops: Sequence):
    """current_fit's effect parameters (by name) plus ``effect``'s set to ``guess`` (every drop when
    per drop); the coefficients and release states are left out, so that the fitter starts them
    afresh (equation-error) instead of from the fit that has absorbed part of the effect."""
    keep = [i for i, n in enumerate(current_fit.param_names) if "." in n.split("@")[0]]
    names = [current_fit.param_names[i] for i in keep]
    values = [float(current_fit.estimate[i]) for i in keep]
    for n, g in zip(effect.param_names, guess):
        keys = [f"{effect.id}.{n}"] if effect.shared else [f"{effect.id}.{n}@{d.name}" for d in drops]
        for k in keys:
            if k in names:
                values[names.index(k)] = float(g)
            else:
                names.append(k)
                values.append(float(g))
    return dict(zip(names, values))


def _ejection_start(effect: Effect, drops: Sequence) -> list[float] | None:
    """Each drop's release rates read off the film: w0 = dz/dt and q0 = dtheta/dt at release.

    The baseline model starts every drop with w = q = 0, and its coefficients bend to
    mimic an ejector's impulse; from that fit, and from a fixed guess, the refit can
    stay in the basin of "no impulse". The smoothing polynomials of the measured
    z and theta (the seed's smoothing step) give the rates at release directly: a
    start in the right basin whatever the impulse, per drop, clipped to the bounds.
    """
    from dropfilm.identify.equation import smooth_drop
    out = []
    for d in drops:
        try:
            sm = smooth_drop(d)
        except (ValueError, np.linalg.LinAlgError):
            return None
        U, l = d.cfg.flight.airspeed_m_s, d.cfg.store.length_m
        tau0 = float(np.min(d.tau))
        w0 = float(sm["zeta"](tau0, 1)) * U                     # dzeta/dtau * U = dz/dt
        q0 = math.degrees(float(sm["theta"](tau0, 1)) * U / l)  # dtheta/dtau * U / l, deg/s
        for v, lo, hi in zip((w0, q0), effect.lower, effect.upper):
            out.append(float(np.clip(v, lo, hi)) if math.isfinite(v) else 0.0)
    return out


# Per-drop starting guesses read from the data, by effect id: a list of every drop's
# parameter values in drop order (the effect's parameters for drop 0, then drop 1, ...).
DATA_STARTS = {"ejection": _ejection_start}


def _start_with_per_drop(current_fit, effect: Effect, values: Sequence[float], drops: Sequence):
    """As :func:`_start_with`, with each drop's own guess (``values`` in drop order)."""
    start = _start_with(current_fit, effect, effect.guess, drops)
    k = len(effect.param_names)
    for i, d in enumerate(drops):
        for j, n in enumerate(effect.param_names):
            start[f"{effect.id}.{n}@{d.name}"] = float(values[i * k + j])
    return start


def _coefficients_at_rate(drops: Sequence, k: float) -> dict:
    """Equation-error coefficients of the drops re-timed t_true = k t_nominal (a camera speed start).

    A fresh start's coefficients come from the seed's smoothing method on the film's
    nominal times; if the camera really ran at N/k, every derivative is off by k or
    k^2 and the output-error fit can start beyond a cliff (the model tumbles). Started
    from the coefficients of the re-timed film, it starts where that camera speed
    puts them. Empty if the equation-error fit fails.
    """
    from dropfilm.identify.equation import equation_error
    timed = []
    for d in drops:
        U = d.cfg.flight.airspeed_m_s
        t = np.asarray(d.t_s, float)
        timed.append(dataclasses.replace(d, t_s=k * t, x_m=np.asarray(d.x_m, float) - U * t + U * k * t))
    try:
        ee = equation_error(timed, resimulate=False, quiet=True)
    except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError):
        return {}
    return {n: float(v) for n, v in zip(COEFF_NAMES, ee.estimate[:13])}


def _projection_start(drops: Sequence, fit, current_effects: Sequence[Effect], effect: Effect,
                      noise: dict) -> tuple[dict, bool] | None:
    """A start from the located residual: the residual projected on the effect's sensitivities.

    At the model without ``effect`` (``fit``, the effect added at "absent", which
    reproduces that model exactly), the sensitivities of every drop's x, z and theta
    to each free parameter are taken by forward differences, and the residual
    (measured - simulated, in noise-floor units) is regressed on all of them at once:
    one Gauss-Newton step, in which the coefficients take up what they can and the
    effect's parameters the rest. Those are the values the effect's fit starts from
    (clipped to its bounds; a parameter the residual cannot feel at "absent", such as
    the interference's decay length while its increments are zero, keeps its guess),
    with the coefficients and release states of the same step. Unlike a fixed guess
    this start follows the film: a drop released in a pull-up starts with the pitch
    rate its theta residual shows. Returns (start, whether it fits better than the warm
    start, the working model with the effect at its guess), or None when ``fit`` carries
    no per-frame record (a stand-in fitter) or the step cannot be taken.
    """
    from dropfilm.identify.model import FD_STEP
    at_absent = _model_at_absent(drops, fit, current_effects, effect)
    if at_absent is None:
        return None
    model, theta, mine = at_absent
    steps = np.array([p.scale * FD_STEP for p in model.params])
    for i in mine:        # a step into the bounds (drag and the ejector's w0 start at their lower bound)
        p = model.params[i]
        if theta[i] + steps[i] > p.upper:
            steps[i] = -steps[i]
    sig = np.array([noise[c] for c in CHANNELS])[:, None]
    J, r = _sensitivities(model, drops, theta, steps, sig)
    if not np.all(np.isfinite(r)):
        return None
    new = _gauss_newton_step(model, effect, J, r, theta, mine)
    if new is None:
        return None
    # Is the step's start better than the warm one (the working model, the effect at its guess)? Each
    # simulated once, in noise-floor units; a start that does not reach every frame is the worse.
    warm = theta.copy()
    for i in mine:
        warm[i] = float(effect.guess[model.params[i].index])
    cost = [_start_cost(model, drops, th, sig) for th in (new, warm)]
    return dict(zip(model.names, (float(v) for v in new))), bool(cost[0] < cost[1])


def _model_at_absent(drops: Sequence, fit, current_effects: Sequence[Effect], effect: Effect):
    """The output-error model with ``effect`` added, at ``fit``'s values and the effect at "absent":
    (model, parameter vector, indices of the effect's parameters), or None (see :func:`_projection_start`)."""
    from dropfilm.aero import cl_regressors, cm_regressors
    from dropfilm.identify.model import _Model
    try:
        a = np.concatenate([np.asarray(pf["alpha_deg"], float) for pf in fit.per_frame])
        q = np.concatenate([np.asarray(pf["alpha_dot"], float) for pf in fit.per_frame])
    except (AttributeError, TypeError, KeyError, ValueError):
        return None
    ok = np.isfinite(a) & np.isfinite(q)
    if not np.any(ok):
        return None
    X = np.concatenate([cl_regressors(a[ok], q[ok]), cm_regressors(a[ok], q[ok])], axis=1)
    effects = ordered(list(current_effects) + [effect])
    model = _Model(drops, effects, np.sqrt(np.mean(X**2, axis=0)))
    values = dict(zip(fit.param_names, np.asarray(fit.estimate, float)))
    theta = np.array([values.get(n, math.nan) for n in model.names], float)
    mine = [i for i, p in enumerate(model.params) if p.kind == "effect" and effects[p.effect] is effect]
    for i in mine:
        theta[i] = effect.null_values[model.params[i].index]
    if not np.all(np.isfinite(theta)):
        return None
    return model, theta, mine


def _sensitivities(model, drops: Sequence, theta: np.ndarray, steps: np.ndarray, sig: np.ndarray):
    """The forward-difference sensitivities J of every drop's channels to each parameter and the
    residual r (measured - simulated), both in noise-floor units (``sig``), all drops stacked."""
    members, where = [], []
    for d in range(len(drops)):
        members.append((d, theta))
        where.append((d, -1))
        for i in range(len(theta)):
            if model.affects(i, d):
                tp = theta.copy()
                tp[i] += steps[i]
                members.append((d, tp))
                where.append((d, i))
    # (a perturbed member that tumbles or stiffens is integrated alone and gives no sensitivity; the
    # integrator's numerical warnings about it are not news)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sims = model.simulate(members, split=True)
    rows, r_all = [], []
    base = {}
    for k, (d, i) in enumerate(where):
        if i < 0:
            base[d] = np.stack([sims[k][c] for c in CHANNELS])
    for d, drop in enumerate(drops):
        meas = np.stack([np.asarray(getattr(drop, c), float) for c in CHANNELS])
        r_all.append(((meas - base[d]) / sig).ravel())
        rows.append(np.zeros((base[d].size, len(theta))))
    for k, (d, i) in enumerate(where):
        if i >= 0:
            rows[d][:, i] = ((np.stack([sims[k][c] for c in CHANNELS]) - base[d]) / sig / steps[i]).ravel()
    return np.concatenate(rows), np.concatenate(r_all)


def _gauss_newton_step(model, effect: Effect, J: np.ndarray, r: np.ndarray, theta: np.ndarray, mine: list):
    """theta plus the least-squares step of J onto r, the effect's parameters clipped to their bounds
    (a parameter the residual cannot feel keeps its guess), or None."""
    # a parameter whose perturbation does not reach every frame gives no sensitivity: left out of the step
    usable = np.all(np.isfinite(J), axis=0)
    J = np.where(usable[None, :], J, 0.0)
    norm = np.linalg.norm(J, axis=0)
    felt = usable & (norm > 1e-6 * max(float(norm.max()), 1e-300))
    for i in mine:      # a parameter that is not key (the pivot: nothing without a pitch rate) keeps its guess
        if effect.param_names[model.params[i].index] not in effect.key_params:
            felt[i] = False
    Js = J[:, felt] / norm[felt]
    try:
        sol, *_ = np.linalg.lstsq(Js, r, rcond=1e-8)
    except np.linalg.LinAlgError:
        return None
    delta = np.zeros(len(theta))
    delta[np.flatnonzero(felt)] = sol / norm[felt]
    new = theta + delta
    for i in mine:
        p = model.params[i]
        new[i] = float(np.clip(new[i], p.lower, p.upper)) if felt[i] else float(effect.guess[p.index])
    if not np.all(np.isfinite(new)):
        return None
    return new


def _start_cost(model, drops: Sequence, theta: np.ndarray, sig: np.ndarray) -> float:
    """The sum of squares in noise-floor units of the model at ``theta`` (inf where a frame is not reached)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sims = model.simulate([(d, theta) for d in range(len(drops))])
    total = 0.0
    for d, drop in enumerate(drops):
        meas = np.stack([np.asarray(getattr(drop, c), float) for c in CHANNELS])
        res = (meas - np.stack([sims[d][c] for c in CHANNELS])) / sig
        total += float(np.sum(res**2)) if np.all(np.isfinite(res)) else math.inf
    return total


def _absent(effect: Effect) -> tuple[float, ...]:
    """The effect's parameters at "absent": its key parameters at their null values, the others
    (an interference decay length, the aircraft's pivot: meaningless then) at their guesses."""
    return tuple(float(n) if name in effect.key_params else float(g)
                 for name, n, g in zip(effect.param_names, effect.null_values, effect.guess))



def _fit_from_starts(drops, fit_fn, effects, current_fit, effect: Effect, noise: dict, current_effects=()):
    """Refit with ``effect``: a global stage of starts, a local fit from each.

    Returns (best fit, reference, note, the best fit's -2 ln L excess over the reference).

    The first fits: from the working model with the effect at its guess (warm) and from
    the located residual projected on the effect's sensitivities
    (:func:`_projection_start`), both; from each of the effect's ``starts`` with the
    coefficients started afresh; and from a start read off the film
    (:data:`DATA_STARTS`). The lowest weighted sum of squares that reaches every frame
    is kept.

    The reference is the model without ``effect`` to compare it with: ``current_fit``,
    or, when the best fit came from a fresh start, the current model refitted from
    that fit's coefficients (without the effect) if that is better: a fresh start may
    find a better optimum of the coefficients alone, which is no evidence for the effect.

    A best fit that ends worse than its reference (beyond :data:`NESTED_TOLERANCE`) has
    failed, which a model containing the reference cannot do where its minimiser worked.
    It is then retried from the starts not yet fitted (the effect's ``grid`` with fresh
    coefficients) and last from the reference itself
    with the effect at "absent" (:func:`_absent`), the reference's noise held. If it still ends worse,
    ``note`` says so (else it is empty), and the caller reports the candidate as failed, not as
    evidence either way.
    """
    first, n_warm, grid = _candidate_starts(drops, current_fit, current_effects, effect, noise)
    run = _StartFits(drops, fit_fn, effects, current_fit, current_effects, effect, noise)
    run.fit_all(first, n_warm)
    if run.best is None:
        run.fit_all(grid, 0)
    if run.best is None:
        raise run.errors[-1] if run.errors else RuntimeError(f"no start of {effect.id}'s refit could be fitted")
    reference = run.reference_for(run.best, run.best_fresh)
    excess = run.excess_of(run.best, reference)
    if not excess <= NESTED_TOLERANCE and grid:
        # the retry: the global stage's other starts
        run.fit_all(grid, 0)
        reference = run.reference_for(run.best, run.best_fresh)
        excess = run.excess_of(run.best, reference)
    best = run.best
    if not excess <= NESTED_TOLERANCE:
        fit = run.from_nested(reference)
        e2 = run.excess_of(fit, reference)
        if e2 < excess:
            best, excess = fit, e2
    note = ""
    if not excess <= NESTED_TOLERANCE:
        note = (f"the refit ended worse than the model without {effect.id} from all {run.tried} starts "
                + (f"(-2 ln L {excess:+.1f})" if math.isfinite(excess) else "(no start reaches every frame)")
                + ": the fit failed, which is no evidence either way")
    return best, reference, note, excess


def _candidate_starts(drops, current_fit, current_effects, effect: Effect, noise: dict):
    """The global stage's starts (see :func:`_fit_from_starts`): (first, how many of them are warm-derived,
    grid). Warm-derived starts need no fresh-start reference."""
    data = DATA_STARTS[effect.id](effect, drops) if effect.id in DATA_STARTS and not effect.shared else None
    proj = _projection_start(drops, current_fit, current_effects, effect, noise)
    # Both the warm and the projected start are fitted, the one that starts better first. Which of
    # them ends better is not told by where they start: on the drag film's seed 1 as read at 9af086e
    # (fixtures/diagnose-drag-s1) the projected start begins at 1.6 times the warm one's weighted sum
    # of squares (6.4 times on seed 4: its one step moves every coefficient at once) and ends at C_D0
    # 0.299, -2 ln L 486 below the baseline, while the warm fit stops at C_D0 0.13, 3.9 below it:
    # within NESTED_TOLERANCE, so no retry ran and the diagnosis missed the drag.
    first: list = [current_fit]
    if proj is not None:
        first = [proj[0], current_fit] if proj[1] else [current_fit, proj[0]]
    n_warm = len(first)
    for g in effect.starts:
        st = _start_with(current_fit, effect, g, drops)
        if getattr(effect, "nominal_hz", None):
            st.update(_coefficients_at_rate(drops, float(effect.nominal_hz) / float(g[0])))
        first.append(st)
    if data is not None:
        first.append(_start_with_per_drop(current_fit, effect, data, drops))
    grid = [_start_with(current_fit, effect, g, drops) for g in effect.grid]
    return first, n_warm, grid


_FIT_ERRORS = (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError)


class _StartFits:
    """The local fits of one candidate from its starts: the best so far (lowest weighted sum of squares
    that reaches every frame), whether it came from a fresh start, and how many fits were tried."""

    def __init__(self, drops, fit_fn, effects, current_fit, current_effects, effect: Effect, noise: dict):
        self.drops, self.fit_fn, self.effects, self.noise = drops, fit_fn, effects, noise
        self.current_fit, self.current_effects, self.effect = current_fit, current_effects, effect
        self.best, self.best_cost, self.best_fresh = None, math.inf, False
        self.tried = 0
        self.errors: list = []

    def fit_all(self, starts: list, fresh_from: int) -> None:
        """A fit from each start; those from index ``fresh_from`` on start the coefficients afresh."""
        drops, noise = self.drops, self.noise
        for k, start in enumerate(starts):
            self.tried += 1
            try:
                fit = self.fit_fn(drops, effects=self.effects, start=start)
            except _FIT_ERRORS as exc:
                log.debug("diagnose: %s's refit from a start failed: %s", self.effect.id, exc)
                self.errors.append(exc)
                continue
            # (a model that does not reach every frame is no fit: its SSR skips them)
            cost = weighted_ssr(fit, drops, noise)[0] if _reaches(fit, drops, noise) else math.inf
            if cost < self.best_cost or self.best is None:
                self.best, self.best_cost, self.best_fresh = fit, cost, k >= fresh_from

    def reference_for(self, fit, fresh: bool):
        """The model without the effect to compare ``fit`` with (see :func:`_fit_from_starts`)."""
        drops, noise, eid = self.drops, self.noise, self.effect.id
        ref = self.current_fit
        if fresh:
            values = {n: float(v) for n, v in zip(fit.param_names, fit.estimate)
                      if not n.split("@")[0].startswith(eid + ".")}
            try:
                alt = self.fit_fn(drops, effects=list(self.current_effects), start=values)
            except _FIT_ERRORS as exc:
                log.debug("diagnose: refit of the current model from %s's start failed: %s", eid, exc)
                alt = None
            if alt is not None and _reaches(alt, drops, noise) and \
                    weighted_ssr(alt, drops, noise)[0] < weighted_ssr(self.current_fit, drops, noise)[0]:
                ref = alt
        return ref

    def excess_of(self, fit, ref) -> float:
        drops, noise = self.drops, self.noise
        return nested_excess(fit, ref, drops, noise) if fit is not None and _reaches(fit, drops, noise) else math.inf

    def from_nested(self, reference):
        """A fit from the nested model itself, the effect at "absent" (which reproduces the reference
        exactly, so that the minimiser can only go down from there); None where it fails."""
        effect = self.effect
        at_null = {n: float(v) for n, v in zip(reference.param_names, reference.estimate)}
        at_null.update({k: v for k, v in _start_with(reference, effect, _absent(effect), self.drops).items()
                        if k.split("@")[0].startswith(effect.id + ".")})
        self.tried += 1
        try:
            if self.fit_fn is _default_fit and getattr(reference, "noise", None):
                # with the reference's noise held (not re-estimated), the refit minimises the cost the
                # reference minimised, from the reference itself: it can only go down (the refinement
                # re-weights the channels by the new residuals, which can move the fit off the reference's
                # optimum in the diagnosis's own weights: apparent-mass on seed 0 of the drag film study,
                # +21 in -2 ln L refined, -0.01 held)
                return _default_fit(self.drops, effects=self.effects, start=at_null, noise=reference,
                                    refine_noise=False)
            return self.fit_fn(self.drops, effects=self.effects, start=at_null)
        except _FIT_ERRORS as exc:
            log.debug("diagnose: %s's refit from the nested model failed: %s", effect.id, exc)
            return None
