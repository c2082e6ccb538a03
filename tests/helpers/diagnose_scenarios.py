"""Measured trajectories with a concealed effect, for the diagnosis tests and benchmark.

Each effect is implemented here independently of :mod:`dropfilm.effects` (its
own coefficient term, initial state, camera clock or aircraft motion), on top
of :func:`dropfilm.dynamics.simulate` with the seed's model (C_L Eq. 13, C_M
Eq. 12b), the full tank and three release attitudes pooled (1.8, 2.25, 2.75 deg),
40 frames at a nominal 64 frames/s, Gaussian noise 1 mm in x and z and 0.05 deg
in theta. The measured x and z are referred to the first frame as the
reduction does (Eq. 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropfilm.aero import SEED_TRUTH
from dropfilm.dynamics import InitialState, simulate
from dropfilm.identify import Drop
from tests.helpers.full_tank import CONFIG as FULL_TANK

CONFIG = FULL_TANK
THETAS_DEG = (1.8, 2.25, 2.75)
N_FRAMES = 40
SIGMA_POS_M = 1e-3
SIGMA_THETA_DEG = 0.05

# The concealed effects and their true parameters (the key one first).
SCENARIOS = {
    "clean": {},
    "drag": {"CD0": 0.3},
    "interference": {"dCL0": 0.3, "dCM0": 0.0, "decay_length_m": 0.8},
    "ejection": {"w0_m_s": 1.0, "q0_deg_s": 2.0},
    "frame-rate": {"frame_rate_hz": 62.0, "drift_hz_per_s": 0.0},
    "aircraft-motion": {"az_m_s2": -2.0, "pitch_rate_deg_s": 0.0},
    # released in a steady pull-up / push-over at 2 deg/s, the aircraft's c.g. 0.55 m ahead of and
    # 0.95 m above the store's (synth's aircraft)
    "pull-up": {"manoeuvre_deg_s": -2.0, "pivot_x_m": 0.55, "pivot_z_m": -0.95},
    "push-over": {"manoeuvre_deg_s": 2.0, "pivot_x_m": 0.55, "pivot_z_m": -0.95},
}
# Release attitudes per scenario: the store is statically unstable, so the
# attitudes that keep |alpha| < 30 deg (the polynomials' range) over 40 frames
# depend on the release state (an ejector's w0 = 1 m/s adds 0.5 deg of alpha).
SCENARIO_THETAS = {"ejection": (2.0, 2.5, 3.0)}
KEY = {"drag": "CD0", "interference": "dCL0", "ejection": "w0_m_s", "frame-rate": "frame_rate_hz",
       "aircraft-motion": "az_m_s2", "pull-up": "manoeuvre_deg_s", "push-over": "manoeuvre_deg_s"}
# the effect id that explains a scenario (its name, but for the manoeuvres)
EFFECT_OF = {"pull-up": "aircraft-motion", "push-over": "aircraft-motion"}


@dataclass(frozen=True)
class Scenario:
    name: str
    drops: list
    truth: dict
    visited: tuple         # (alpha_deg, alpha_dot) of the true trajectories, all drops


def _true_times(t_nom: np.ndarray, rate_hz: float, drift: float) -> np.ndarray:
    """Frame n taken when the camera, running at N(t) = rate + drift (t - t_c), has counted n frames.

    t_c = the middle of the film in true time; solved by fixed-point iteration
    (independent of the closed form in dropfilm.effects).
    """
    n = t_nom * CONFIG.film.frame_rate_hz
    t_c = 0.5 * n[-1] / rate_hz
    t = n / rate_hz
    for _ in range(50):
        t = n / (rate_hz + drift * (0.5 * t - t_c))    # n = t * mean rate over [0, t]
    return t


def make_scenario(name: str, seed: int, params: dict | None = None, n_frames: int = N_FRAMES,
                  thetas_deg=None, sigma_pos_m: float = SIGMA_POS_M,
                  sigma_theta_deg: float = SIGMA_THETA_DEG) -> Scenario:
    """Noisy measured drops with the effect ``name`` concealed (``params`` override the truth;
    ``sigma_pos_m``, ``sigma_theta_deg`` the white noise added, default 1 mm and 0.05 deg)."""
    truth = dict(SCENARIOS[name])
    if thetas_deg is None:
        thetas_deg = SCENARIO_THETAS.get(name, THETAS_DEG)
    truth.update(params or {})
    rng = np.random.default_rng(seed)
    U = CONFIG.flight.airspeed_m_s
    drops, alphas, adots = [], [], []
    for k, th0 in enumerate(thetas_deg):
        fr = np.arange(1, n_frames + 1)
        t_nom = (fr - 1) / CONFIG.film.frame_rate_hz
        terms = [SEED_TRUTH]
        init = InitialState(theta_deg=th0)
        t_sim = t_nom
        if name == "drag":
            cd0 = truth["CD0"]
            terms.append(lambda s, cd0=cd0: (0.0, cd0, 0.0))
        elif name == "interference":
            a, b, L = truth["dCL0"], truth["dCM0"], truth["decay_length_m"]

            def field_(s, a=a, b=b, L=L):
                f = np.exp(-np.sqrt((s.x - U * s.t) ** 2 + s.z**2) / L)    # released at (0, 0)
                return a * f, 0.0, b * f
            terms.append(field_)
        elif name == "ejection":
            init = InitialState(theta_deg=th0, w_m_s=truth["w0_m_s"], q_rad_s=np.radians(truth["q0_deg_s"]))
        elif name == "frame-rate":
            t_sim = _true_times(t_nom, truth["frame_rate_hz"], truth["drift_hz_per_s"])
        elif name in ("pull-up", "push-over"):
            # the store leaves as a point of the aircraft turning at om about its c.g. (at P from the store):
            # velocity i om (S - C) = i om (-P) in complex x + i z, and the aircraft's pitch rate
            om = np.radians(truth["manoeuvre_deg_s"])
            P = complex(truth["pivot_x_m"], truth["pivot_z_m"])
            v = complex(U, 0.0) + 1j * om * (-P)
            init = InitialState(theta_deg=th0, u_m_s=v.real, w_m_s=v.imag, q_rad_s=om)
        sim = simulate(CONFIG.store, CONFIG.flight, terms, init, t_sim)
        x, z, th = sim.x_m, sim.z_m, sim.theta_deg
        if name == "frame-rate":
            x = x - U * t_sim + U * t_nom                     # reduce.py: U t_nominal + film x
        if name == "aircraft-motion":
            # the aircraft, a rigid body, pitches by phi about its c.g. (the pivot, at
            # (px, pz) from the store's release c.g.) while that c.g. sinks by az t^2/2;
            # the film shows the store in the aircraft's axes, relative to the release point
            phi = np.radians(truth["pitch_rate_deg_s"]) * t_sim
            px, pz = truth.get("pivot_x_m", 0.0), truth.get("pivot_z_m", 0.0)
            dx, dz = x - U * t_sim - px, z - 0.5 * truth["az_m_s2"] * t_sim**2 - pz
            x = U * t_sim + px + dx * np.cos(phi) + dz * np.sin(phi)
            z = pz - dx * np.sin(phi) + dz * np.cos(phi)
            th = th - np.degrees(phi)
        if name in ("pull-up", "push-over"):
            # the aircraft's c.g. flies a circle at U, C = P + U (exp(i om t) - 1) / (i om), turned by om t;
            # the film shows the store in its axes, relative to the store's release point
            S = x + 1j * z
            C = P + U * (np.exp(1j * om * t_sim) - 1.0) / (1j * om)
            b = np.exp(-1j * om * t_sim) * (S - C) + P
            x, z = U * t_sim + b.real, b.imag
            th = th - np.degrees(om * t_sim)
        xm = x + rng.normal(0, sigma_pos_m, n_frames)
        zm = z + rng.normal(0, sigma_pos_m, n_frames)
        tm = th + rng.normal(0, sigma_theta_deg, n_frames)
        x_off = xm[0] - U * t_nom[0]
        drops.append(Drop(name=f"drop{k + 1}", cfg=CONFIG, frame=fr, t_s=t_nom, x_m=xm - x_off, z_m=zm - zm[0],
                          theta_deg=tm))
        alphas.append(sim.alpha_deg)
        adots.append(sim.alpha_dot)
    return Scenario(name=name, drops=drops, truth=truth,
                    visited=(np.concatenate(alphas), np.concatenate(adots)))


def coefficient_errors(coeffs: dict, scenario: Scenario) -> tuple[float, float]:
    """RMS error of C_L and of C_M over the visited (alpha, alpha-dot), against the seed's model."""
    from dropfilm.aero import PolynomialAero
    m = PolynomialAero.from_dict(coeffs)
    a, q = scenario.visited
    ok = np.isfinite(a) & np.isfinite(q)
    el = m.cl_of(a[ok], q[ok]) - SEED_TRUTH.cl_of(a[ok], q[ok])
    em = m.cm_of(a[ok], q[ok]) - SEED_TRUTH.cm_of(a[ok], q[ok])
    return float(np.sqrt(np.mean(el**2))), float(np.sqrt(np.mean(em**2)))


def key_estimate(diag, name: str) -> float:
    """The diagnosis's estimate of the scenario's key parameter (mean over drops when per drop)."""
    key = KEY[name]
    eid = EFFECT_OF.get(name, name)
    est = diag.effect_estimates.get(eid) or next((c.parameters for c in diag.candidates if c.id == eid), {})
    params = est["parameters"] if "parameters" in est else est
    vals = [v for k, v in params.items() if k.split("@")[0] == key]
    return float(np.mean(vals)) if vals else float("nan")


# ----------------------------------------------------------------- another minimiser of the product's model
@dataclass(frozen=True)
class _Resim:
    frame: np.ndarray
    t_s: np.ndarray
    measured: dict
    simulated: dict


@dataclass(frozen=True)
class QuickFit:
    """The attributes of an Identification that the diagnosis reads."""

    param_names: tuple
    estimate: np.ndarray
    covariance: np.ndarray
    free: np.ndarray
    resim: tuple

    @property
    def std(self):
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    @property
    def correlation(self):
        from dropfilm.identify.result import correlation_from_covariance
        return correlation_from_covariance(self.covariance)

    @property
    def coefficients(self):
        from dropfilm.aero import COEFF_NAMES
        return {k: float(v) for k, v in zip(COEFF_NAMES, self.estimate[:13])}

    @property
    def std_errors(self):
        from dropfilm.aero import COEFF_NAMES
        return {k: float(v) for k, v in zip(COEFF_NAMES, self.std[:13])}


def quick_fit(drops, *, effects=(), start=None):
    """Another minimiser of the product's model (a test stand-in for identify.output_error).

    The model is output_error's own (:class:`dropfilm.identify.PooledModel`: its parameter
    names, Eq. 5 through the effects' hooks with their time maps chained, its residuals); only
    the fit differs: weighted by the scenarios' known noise (1 mm, 0.05 deg) held fixed,
    trust-region reflective on parameters scaled by the seed's coefficients and the effects'
    bounds, a forward-difference Jacobian integrated one batch per drop, at most 40 evaluations.
    Started from ``start`` (a fit, or a dict name -> value) or the seed's model.
    """
    from scipy.optimize import least_squares

    from dropfilm.identify import PooledModel
    model = PooledModel(drops, list(effects), np.ones(len(SEED_TRUTH.vector())))
    sigma = np.array([SIGMA_POS_M, SIGMA_POS_M, SIGMA_THETA_DEG])[:, None]
    model.sigma = [sigma * np.ones((3, len(d))) for d in drops]
    names = list(model.names)
    n_coef = SEED_TRUTH.vector().size
    theta = np.zeros(len(names))
    theta[:n_coef] = SEED_TRUTH.vector()
    scale = np.ones(len(names))
    scale[:n_coef] = np.maximum(np.abs(SEED_TRUTH.vector()), 1e-3)
    lo = np.array([p.lower for p in model.params])
    hi = np.array([p.upper for p in model.params])
    for i, p in enumerate(model.params):
        if p.kind == "init" and p.name.startswith("theta0_deg@"):
            theta[i] = drops[p.drop].theta_deg[0]
        elif p.kind == "effect":
            theta[i] = model.effects[p.effect].guess[p.index]
            scale[i] = max(abs(p.upper - p.lower) / 20.0, 1e-3)
    if start is not None:
        pairs = start.items() if isinstance(start, dict) else zip(start.param_names, start.estimate)
        values = dict(pairs)
        theta = np.array([values.get(n, v) for n, v in zip(names, theta)], float)
    integrator = dict(rtol=1e-7, atol=1e-7, method="RK45", max_evaluations=3000, singular_margin=0.1)
    h = 1e-5

    def resid(TH):
        """Rows of parameter vectors -> their weighted residuals over all drops, one row each
        (each drop's rows integrated as one batch of the model's)."""
        out = []
        for d in range(len(drops)):
            sims = model.simulate([(d, th) for th in TH], integrator=integrator)
            out.append(np.array([model.residual(d, s) for s in sims]))
        return np.concatenate(out, axis=1)

    def fun(s):
        return resid((theta0 + s * scale)[None])[0]

    def jac(s):
        TH = np.repeat((theta0 + s * scale)[None], len(names) + 1, axis=0)
        TH[1:] += np.diag(h * scale)
        R = resid(TH)
        return ((R[1:] - R[0]) / h).T

    theta0 = theta.copy()
    sol = least_squares(fun, np.zeros(len(names)), jac=jac, method="trf",
                        bounds=((lo - theta0) / scale, (hi - theta0) / scale), x_scale=1.0, max_nfev=40,
                        ftol=1e-8, xtol=1e-8)
    est = theta0 + sol.x * scale
    J = jac(sol.x) / scale[None, :]
    r = sol.fun
    s2 = float(r @ r) / max(r.size - len(names), 1)
    cov = np.linalg.pinv(J.T @ J, rcond=1e-12, hermitian=True) * s2
    sims = [model.simulate([(k, est)], integrator=integrator)[0] for k in range(len(drops))]
    resim = tuple(_Resim(frame=d.frame, t_s=d.t_s, measured={"x_m": d.x_m, "z_m": d.z_m, "theta_deg": d.theta_deg},
                         simulated={c: m[c] for c in ("x_m", "z_m", "theta_deg")})
                  for d, m in zip(drops, sims))
    return QuickFit(param_names=tuple(names), estimate=est, covariance=cov,
                    free=np.ones(len(names), bool), resim=resim)
