"""The output-error model: the parameter vector and the batched simulation of the pooled drops.

Parameters fitted (names as in :class:`~dropfilm.identify.result.Identification`):

* the 13 coefficients of Eqs. 9 and 11, shared by all drops (one store);
* per drop its state at release ``x0_m@<film>``, ``z0_m@<film>``, ``theta0_deg@<film>``;
  the initial velocities are the aircraft's (u = U, w = 0, q = 0, a gravity
  jettison), so that an ejector's impulse shows as a mismatch the diagnosis can
  test (the ``ejection`` effect) instead of vanishing into free parameters;
* each effect's parameters (:class:`dropfilm.effects.Effect`): ``<id>.<name>``
  when ``effect.shared`` (one set for all drops), else ``<id>.<name>@<film>``;
  started at ``effect.guess`` and kept within ``effect.lower``/``effect.upper``.

The model of drop d is Eq. 5 (:func:`dropfilm.dynamics.simulate`) with the terms
[polynomial model] + every effect's ``terms(p)``, started from
``effect.initial(y0, p)`` (applied in order), sampled at ``effect.time_map(t, p)``
(true times of the nominal frame times) and observed through
``effect.measure(...)`` (what the film shows). All hooks receive a leading batch
axis P.


:func:`_start_vector` puts a start (the equation-error estimate, an Identification or a dict of
values) into the parameter vector; the fit itself is :mod:`dropfilm.identify.output`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropfilm.aero import COEFF_NAMES, PolynomialAero
from dropfilm.dynamics import simulate
from dropfilm.effects import Effect
from dropfilm.identify.drops import Drop
from dropfilm.identify.equation import release_state
from dropfilm.identify.result import Identification

log = logging.getLogger(__name__)

INIT_NAMES = ("x0_m", "z0_m", "theta0_deg")
# Integration inside the fit: RK45 at rtol 1e-6 errs by < 1e-6 m in z and < 3e-4 deg in
# theta over 40 frames of these drops (checked against rtol 1e-12), under 1 % of any
# film's noise (the re-simulation reported uses the same integration as the fit).
# A trial model that needs more evaluations than this (a normal one needs 80-300) makes
# the motion stiff or explode: it counts as not reaching the frames (a large residual).
# So does one whose implicit alpha-dot equation comes within 0.1 of singular (f' = 1 +
# k dC_L/d(alpha-dot), 0.97 for the seed's model; see dynamics.simulate): such trial
# steps of the minimiser (e.g. a4 ~ -350) would otherwise run into the evaluation cap, at ~1 s each.
FIT_INTEGRATOR = dict(rtol=1e-6, atol=1e-6, method="RK45", max_evaluations=3000, singular_margin=0.1)
NONFINITE_RESIDUAL = 1e4   # stands for a frame the model never reached (the store tumbled)
FD_STEP = 1e-3         # forward-difference step in scaled parameters (C_L ~1e-4, C_M ~1e-5)


@dataclass(frozen=True)
class _Param:
    name: str
    kind: str          # "coef", "init", "effect"
    drop: int | None   # None: affects every drop
    index: int         # coefficient index, init index, or parameter index within the effect
    effect: int = -1
    scale: float = 1.0
    lower: float = -np.inf
    upper: float = np.inf


def _overrides(effect: Effect, hook: str) -> bool:
    return getattr(type(effect), hook) is not getattr(Effect, hook)


class _Model:
    """The pooled model: parameters, batched simulation and weighted residuals."""

    def __init__(self, drops: Sequence[Drop], effects: Sequence[Effect], visited_rms: np.ndarray,
                 correlated: bool = False):
        self.drops = list(drops)
        self.effects = list(effects)
        params: list[_Param] = []
        for j, n in enumerate(COEFF_NAMES):
            # scale: a unit change of a scaled coefficient changes C_L by about 0.1 or C_M by
            # about 0.01 at the visited points (each moves the trajectory by centimetres or
            # about a degree over a drop), so that the minimiser's first steps stay physical
            unit = 0.1 if j < 6 else 0.01
            params.append(_Param(n, "coef", None, j, scale=unit / max(visited_rms[j], 1e-12)))
        for d, drop in enumerate(drops):
            for k, n in enumerate(INIT_NAMES):
                params.append(_Param(f"{n}@{drop.name}", "init", d, k, scale=(0.1, 0.1, 1.0)[k]))
        for e, eff in enumerate(effects):
            owners = [None] if eff.shared else list(range(len(drops)))
            for d in owners:
                for k, n in enumerate(eff.param_names):
                    lo, hi = float(eff.lower[k]), float(eff.upper[k])
                    span = hi - lo if np.isfinite(hi - lo) else np.inf
                    scale = span / 20.0 if np.isfinite(span) and span > 0 else max(abs(eff.guess[k]), 1.0) * 0.1
                    suffix = "" if d is None else f"@{drops[d].name}"
                    params.append(_Param(f"{eff.id}.{n}{suffix}", "effect", d, k, effect=e,
                                         scale=scale, lower=lo, upper=hi))
        self.params = params
        self.names = tuple(p.name for p in params)
        self.times_mapped = any(_overrides(e, "time_map") for e in effects)
        groups: dict = {}
        for d, drop in enumerate(drops):
            groups.setdefault((drop.cfg.store, drop.cfg.flight), []).append(d)
        self.groups = list(groups.values())
        self.sigma = [np.ones((3, len(d))) for d in drops]    # per drop (3, n): x m, z m, theta deg
        # per drop, the frames' whitening of the channels' correlated errors (n, 3, 3), or None
        self.white_inv = [_correlation_factor(d.corr) if correlated else None for d in drops]
        self.white = [None if L is None else np.linalg.inv(L) for L in self.white_inv]

    # ------------------------------------------------------------ simulation
    def _effect_p(self, theta: np.ndarray, d: int) -> list[np.ndarray]:
        out = [np.array(e.guess, float) for e in self.effects]
        for i, p in enumerate(self.params):
            if p.kind == "effect" and (p.drop is None or p.drop == d):
                out[p.effect][p.index] = theta[i]
        return out

    def _init_index(self, d: int) -> list[int]:
        return [i for i, p in enumerate(self.params) if p.kind == "init" and p.drop == d]

    def simulate(self, members: list[tuple[int, np.ndarray]], full: bool = False,
                 integrator: dict = FIT_INTEGRATOR, split: bool = False) -> list:
        """Each member (drop index, parameter vector) -> dict of arrays at its frames.

        The members of a drop group are integrated as one batch: they share the integrator's steps
        and its tumble event, so one member that blows up or tumbles ends the integration for all.
        ``split``: a batch that does not reach every frame is halved until the failure is isolated
        to its own members (each failing member costs about 2 log2(batch) integrations)."""
        out: list = [None] * len(members)
        for group in self.groups:
            idx = [i for i, (d, _) in enumerate(members) if d in group]
            if idx:
                self._simulate_group(members, idx, out, full, integrator, split)
        return out

    def _simulate_group(self, members, idx, out, full, integrator, split=False):
        drop0 = self.drops[members[idx[0]][0]]
        store, flight = drop0.cfg.store, drop0.cfg.flight
        U = flight.airspeed_m_s
        P = len(idx)
        coef = np.array([members[i][1][:13] for i in idx])
        y0 = np.zeros((P, 6))
        effp = [np.zeros((P, len(e.param_names))) for e in self.effects]
        for row, i in enumerate(idx):
            d, th = members[i]
            ii = self._init_index(d)
            y0[row] = [th[ii[0]], th[ii[1]], U, 0.0, np.radians(th[ii[2]]), 0.0]
            for e, p in enumerate(self._effect_p(th, d)):
                effp[e][row] = p
        for e, eff in enumerate(self.effects):
            y0 = np.asarray(eff.initial(y0, effp[e]), float)
        terms = [PolynomialAero(coef[:, :6], coef[:, 6:13])]
        for e, eff in enumerate(self.effects):
            terms.extend(eff.terms(effp[e]))
        t_true = []
        for row, i in enumerate(idx):
            t = self.drops[members[i][0]].t_s
            for e, eff in enumerate(self.effects):
                if _overrides(eff, "time_map"):
                    t = np.asarray(eff.time_map(t, effp[e][row:row + 1]), float)[0]
            t_true.append(np.asarray(t, float))
        t_all = np.unique(np.concatenate(t_true))
        if t_all[0] < 0:
            t_all = t_all.clip(0.0)   # a camera model that puts a frame before release: the state at release
        try:
            # a trial step far from the data can make the model blow up: that is a
            # frame the model never reached (a large residual), not an error
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                sim = simulate(store, flight, terms, y0, t_all, **integrator)
        except RuntimeError as exc:
            log.debug("output-error: integration failed at a trial point (%s)", exc)
            sim = None
        if split and P > 1 and (sim is None or not np.all(np.isfinite(sim.z_m))):
            log.debug("output-error: a batch of %d did not reach every frame; split", P)
            h = P // 2
            self._simulate_group(members, idx[:h], out, full, integrator, split)
            self._simulate_group(members, idx[h:], out, full, integrator, split)
            return
        for row, i in enumerate(idx):
            d = members[i][0]
            pos = np.searchsorted(t_all, np.clip(t_true[row], 0.0, None))
            if sim is None:
                nan = np.full(pos.size, np.nan)
                out[i] = {k: nan for k in ("x_m", "z_m", "theta_deg", "t_true", "alpha_deg", "alpha_dot",
                                           "CL", "CD", "CM")}
                continue
            x, z, th = sim.x_m[row, pos], sim.z_m[row, pos], sim.theta_deg[row, pos]
            t_nom = self.drops[d].t_s
            for e, eff in enumerate(self.effects):
                if _overrides(eff, "measure"):
                    x, z, th = (np.asarray(v, float)[0] for v in eff.measure(
                        t_nom, t_true[row][None], x[None], z[None], th[None], effp[e][row:row + 1], U))
            res = {"x_m": x, "z_m": z, "theta_deg": th}
            if full:
                res.update(t_true=t_true[row], alpha_deg=sim.alpha_deg[row, pos],
                           alpha_dot=sim.alpha_dot[row, pos], CL=sim.CL[row, pos], CD=sim.CD[row, pos],
                           CM=sim.CM[row, pos])
            out[i] = res

    # ------------------------------------------------------------ residuals
    def raw_residual(self, d: int, sim: dict) -> np.ndarray:
        """(3, n) model minus measurement, m, m, deg."""
        drop = self.drops[d]
        return np.stack([sim["x_m"] - drop.x_m, sim["z_m"] - drop.z_m, sim["theta_deg"] - drop.theta_deg])

    def residual(self, d: int, sim: dict) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            r = self.raw_residual(d, sim) / self.sigma[d]
            if self.white[d] is not None:
                r = np.einsum("icd,di->ci", self.white[d], r)
            r = r.ravel()
        return np.where(np.isfinite(r) & (np.abs(r) < NONFINITE_RESIDUAL), r, NONFINITE_RESIDUAL)

    def affects(self, i: int, d: int) -> bool:
        p = self.params[i]
        return p.drop is None or p.drop == d


def _correlation_factor(corr: np.ndarray | None) -> np.ndarray | None:
    """Per frame the Cholesky factor L (n, 3, 3) of the channels' error correlation matrix
    (x-z, x-theta, z-theta as a drop's ``corr``), or None when the reader gave none. The
    residuals are whitened by L^-1: the cost is then r^T P^-1 r per frame, the likelihood of
    correlated errors, and the bound (J^T W J)^-1 the Cramer-Rao bound for them. A frame reader's
    c.g. and axis angle share the store axis's error (reduce.cg_covariance), so that z and theta
    counted as independent would weigh the same error twice and the bound be optimistic."""
    if corr is None:
        return None
    P = np.empty((len(corr), 3, 3))
    P[:, 0, 0] = P[:, 1, 1] = P[:, 2, 2] = 1.0
    P[:, 0, 1] = P[:, 1, 0] = corr[:, 0]
    P[:, 0, 2] = P[:, 2, 0] = corr[:, 1]
    P[:, 1, 2] = P[:, 2, 1] = corr[:, 2]
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:      # not positive definite (rounded in the CSV): the channels apart
        return None


def _start_vector(model: _Model, drops, start, ee, smooths) -> np.ndarray:
    theta = np.zeros(len(model.params))
    for i, p in enumerate(model.params):
        if p.kind == "effect":
            theta[i] = model.effects[p.effect].guess[p.index]
    if ee is not None:
        theta[:13] = ee.estimate[:13]
    for d, drop in enumerate(drops):
        init = release_state(drop, smooths[d])
        ii = model._init_index(d)
        theta[ii] = [init.x_m, init.z_m, init.theta_deg]
    if start is not None:
        values = dict(zip(start.param_names, start.estimate)) if isinstance(start, Identification) else dict(start)
        for i, n in enumerate(model.names):
            if n in values:
                theta[i] = float(values[n])
    return theta


# The model under its public name (dropfilm.identify.PooledModel): for a caller that minimises it its own way.
PooledModel = _Model
