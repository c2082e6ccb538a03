"""The store's planar equations of motion (seed Eq. 5), integrated in SI units.

State vector (per trajectory): x, z (m, inertial, x forward including U t, z down),
u, w (m/s), theta (rad, positive nose-down), q = d(theta)/dt (rad/s).

    m du/dt = qbar S (C_L sin(gamma) - C_D cos(gamma))           (Eq. 5a)
    m dw/dt = m g - qbar S (C_L cos(gamma) + C_D sin(gamma))     (Eq. 5b)
    I dq/dt = -qbar S l C_M                                      (Eq. 5c)

with gamma = atan2(w, u), alpha = gamma - theta and qbar = rho V^2 / 2. These are
Eq. 5 multiplied out of the seed's nondimensional form (dots in tau = t U / l).

The coefficients come from a sequence of *coefficient terms*: callables taking an
:class:`AeroInput` and returning (C_L, C_D, C_M) increments, which are summed.
The polynomial model (:class:`dropfilm.aero.PolynomialAero`) is one term; drag,
the aircraft's flow field or any other physics are further terms, so the core
here never changes when an effect is added.

alpha-dot enters C_L, and gamma-dot depends on the accelerations, so alpha-dot
is solved implicitly at every evaluation: since the drag acts along the flight
path it does not turn it, and

    gamma-dot = g u / V^2 - (qbar S / (m V)) C_L(alpha, alpha-dot)
    alpha-dot = gamma-dot - q

is one scalar equation in alpha-dot, solved by Newton's method.

A leading batch axis P integrates P trajectories in one call (terms may carry
parameters of shape (P,)): that is how finite-difference Jacobians are made cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from dropfilm import G
from dropfilm.config import Flight, Store


@dataclass(frozen=True)
class AeroInput:
    """What a coefficient term sees at one instant; every field has shape (P,)."""

    t: np.ndarray            # time since release, s
    x: np.ndarray            # inertial x, m
    z: np.ndarray            # inertial z, m (down)
    u: np.ndarray            # dx/dt, m/s
    w: np.ndarray            # dz/dt, m/s
    theta: np.ndarray        # rad, nose-down positive
    q: np.ndarray            # d(theta)/dt, rad/s
    V: np.ndarray            # speed, m/s
    gamma: np.ndarray        # flight-path angle, rad, positive descending
    alpha_deg: np.ndarray    # angle of attack, deg (Eq. 7b)
    alpha_dot: np.ndarray    # d(alpha)/dt, rad/s
    x_rel: np.ndarray        # x - U t: position relative to the (unaccelerated) aircraft, m
    separation_m: np.ndarray  # distance of the c.g. from its position at release, m


CoefficientTerm = Callable[[AeroInput], tuple]


@dataclass(frozen=True)
class InitialState:
    """State at release (t = 0). ``u_m_s=None`` means the aircraft's speed U."""

    x_m: float = 0.0
    z_m: float = 0.0
    u_m_s: float | None = None
    w_m_s: float = 0.0
    theta_deg: float = 0.0
    q_rad_s: float = 0.0

    def vector(self, flight: Flight) -> np.ndarray:
        u = flight.airspeed_m_s if self.u_m_s is None else self.u_m_s
        return np.array([self.x_m, self.z_m, u, self.w_m_s, np.radians(self.theta_deg), self.q_rad_s])


@dataclass(frozen=True)
class SimResult:
    """A simulated trajectory at the requested times; arrays (T,) or (P, T)."""

    t_s: np.ndarray
    x_m: np.ndarray
    z_m: np.ndarray
    u_m_s: np.ndarray
    w_m_s: np.ndarray
    theta_deg: np.ndarray
    q_rad_s: np.ndarray
    alpha_deg: np.ndarray
    alpha_dot: np.ndarray
    CL: np.ndarray
    CD: np.ndarray
    CM: np.ndarray


TUMBLE_LIMIT_RAD = np.radians(90.0)


class _Rhs:
    def __init__(self, store: Store, flight: Flight, terms: Sequence[CoefficientTerm],
                 x0: np.ndarray, z0: np.ndarray, gravity: float):
        self.m = store.mass_kg
        self.I = store.pitch_inertia_kg_m2
        self.S = store.reference_area_m2
        self.l = store.length_m
        self.rho = flight.air_density_kg_m3
        self.U = flight.airspeed_m_s
        self.terms = tuple(terms)
        self.x0, self.z0 = x0, z0
        self.g = gravity

    def coefficients(self, t, x, z, u, w, theta, q, alpha_dot):
        V = np.hypot(u, w)
        gamma = np.arctan2(w, u)
        x_rel = x - self.U * t
        s = AeroInput(t=t, x=x, z=z, u=u, w=w, theta=theta, q=q, V=V, gamma=gamma,
                      alpha_deg=np.degrees(gamma - theta), alpha_dot=alpha_dot, x_rel=x_rel,
                      separation_m=np.hypot(x_rel - (self.x0 - 0.0), z - self.z0))
        cl = cd = cm = 0.0
        for term in self.terms:
            dcl, dcd, dcm = term(s)
            cl = cl + dcl
            cd = cd + dcd
            cm = cm + dcm
        shape = np.shape(t)
        return (np.broadcast_to(cl, shape), np.broadcast_to(cd, shape), np.broadcast_to(cm, shape))

    def solve_alpha_dot(self, t, x, z, u, w, theta, q):
        """Newton on f(ad) = ad - gamma_dot(C_L(ad)) + q = 0 (see module doc)."""
        V2 = u * u + w * w
        V = np.sqrt(V2)
        k = 0.5 * self.rho * V * self.S / self.m    # qbar S / (m V)
        base = self.g * u / V2 - q

        def f(ad):
            cl = self.coefficients(t, x, z, u, w, theta, q, ad)[0]
            return ad - base + k * cl

        # Newton's first step with a difference slope, then secant steps (one
        # evaluation of the terms each); f is nearly linear, so 3-4 evaluations do.
        ad = base.copy()
        h = 1e-6
        f0 = f(ad)
        slope = (f(ad + h) - f0) / h
        for _ in range(8):
            slope = np.where(np.abs(slope) < 1e-3, 1.0, slope)
            step = f0 / slope
            ad_new = ad - step
            if np.all(np.abs(step) < 1e-11):      # rad/s: C_L changes by ~1e-11
                return ad_new
            f_new = f(ad_new)
            with np.errstate(invalid="ignore", divide="ignore"):
                secant = (f_new - f0) / (ad_new - ad)
            slope = np.where(np.isfinite(secant) & (ad_new != ad), secant, slope)
            ad, f0 = ad_new, f_new
        return ad

    def derived(self, t, y):
        """Accelerations and coefficients for states y of shape (6, P)."""
        x, z, u, w, theta, q = y
        ad = self.solve_alpha_dot(t, x, z, u, w, theta, q)
        cl, cd, cm = self.coefficients(t, x, z, u, w, theta, q, ad)
        V2 = u * u + w * w
        V = np.sqrt(V2)
        qS = 0.5 * self.rho * V2 * self.S
        sg, cg = w / V, u / V
        du = qS * (cl * sg - cd * cg) / self.m                      # Eq. 5a
        dw = self.g - qS * (cl * cg + cd * sg) / self.m            # Eq. 5b
        dq = -qS * self.l * cm / self.I                            # Eq. 5c
        return du, dw, dq, ad, cl, cd, cm

    def __call__(self, t, yflat):
        self.evaluations += 1
        if self.max_evaluations is not None and self.evaluations > self.max_evaluations:
            raise RuntimeError(f"integration needed more than {self.max_evaluations} evaluations "
                               "(a stiff or exploding model)")
        y = yflat.reshape(6, -1)
        tt = np.full(y.shape[1], t)
        du, dw, dq, *_ = self.derived(tt, y)
        return np.concatenate([y[2], y[3], du, dw, y[5], dq])


def simulate(store: Store, flight: Flight, terms: Sequence[CoefficientTerm], initial,
             t_eval, *, gravity_m_s2: float = G, rtol: float = 1e-9, atol: float = 1e-9,
             method: str = "DOP853", max_evaluations: int | None = None) -> SimResult:
    """Integrate Eq. 5 from release (t = 0) and sample it at ``t_eval`` (s, >= 0).

    Parameters
    ----------
    terms : sequence of coefficient terms (see module doc); their sum gives
        C_L, C_D, C_M.
    initial : :class:`InitialState`, or an array of shape (6,) or (P, 6) of
        [x, z, u, w, theta_rad, q].
    t_eval : times at which to report the state, nondecreasing, >= 0.
    max_evaluations : raise RuntimeError when the integration needs more right-hand
        side evaluations than this (None: no limit). A fit uses it to give up quickly
        on a trial model that makes the motion stiff.

    Returns
    -------
    SimResult with arrays of shape (T,) for one trajectory or (P, T) for a batch.
    """
    t_eval = np.asarray(t_eval, float)
    if t_eval.ndim != 1 or t_eval.size == 0 or t_eval[0] < 0 or np.any(np.diff(t_eval) < 0):
        raise ValueError("t_eval must be a non-empty nondecreasing sequence of times >= 0")
    if isinstance(initial, InitialState):
        y0 = initial.vector(flight)
    else:
        y0 = np.asarray(initial, float)
    single = y0.ndim == 1
    Y0 = np.atleast_2d(y0).T.copy()                     # (6, P)
    rhs = _Rhs(store, flight, terms, x0=Y0[0], z0=Y0[1], gravity=gravity_m_s2)
    rhs.evaluations, rhs.max_evaluations = 0, max_evaluations
    t_end = float(t_eval[-1])
    if t_end > 0:
        def tumble(t, yflat):
            # A store pitching through 90 deg relative to its path has left every
            # model here: stop, and report the rest of the trajectory as NaN.
            y = yflat.reshape(6, -1)
            return TUMBLE_LIMIT_RAD - np.max(np.abs(np.arctan2(y[3], y[2]) - y[4]))
        tumble.terminal = True
        # A trial model in a fit may blow up (cubic terms at large alpha): overflow is
        # expected there and shows as a tumble or a non-finite sample, not as a warning.
        with np.errstate(over="ignore", invalid="ignore"):
            sol = solve_ivp(rhs, (0.0, t_end), Y0.ravel(), method=method, t_eval=t_eval,
                            rtol=rtol, atol=atol, events=tumble)
        if sol.status < 0:
            raise RuntimeError(f"integration failed: {sol.message}")
        Y = np.full((6, Y0.shape[1], t_eval.size), np.nan)
        Y[:, :, :sol.y.shape[1]] = sol.y.reshape(6, Y0.shape[1], -1)   # (6, P, T)
    else:
        Y = np.repeat(Y0[:, :, None], t_eval.size, axis=2)
    P, T = Y.shape[1], Y.shape[2]
    # Evaluate the derived quantities with arrays of shape (T, P): every batch
    # parameter of shape (P,) (coefficients, x0, effect parameters) broadcasts
    # along the last axis exactly as it does inside the integration.
    tt = np.broadcast_to(t_eval[:, None], (T, P))
    YT = np.transpose(Y, (0, 2, 1))                                  # (6, T, P)
    with np.errstate(over="ignore", invalid="ignore"):
        _, _, _, ad, cl, cd, cm = rhs.derived(tt, YT)
    gamma = np.arctan2(YT[3], YT[2])
    alpha = np.degrees(gamma - YT[4])
    out = dict(x_m=YT[0], z_m=YT[1], u_m_s=YT[2], w_m_s=YT[3],
               theta_deg=np.degrees(YT[4]), q_rad_s=YT[5], alpha_deg=alpha,
               alpha_dot=ad, CL=cl, CD=cd, CM=cm)
    shape = (T,) if single else (P, T)
    out = {k: np.asarray(np.broadcast_to(v, (T, P)), float).T.reshape(shape).copy() for k, v in out.items()}
    return SimResult(t_s=t_eval.copy(), **out)
