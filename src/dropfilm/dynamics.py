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
from dropfilm.aero import PolynomialAero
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
# the reductions of the solve's checks, without ndarray.min/max's Python-level wrapper (each check costs
# about as much as the wrapper: the solve runs ~10^6 of them in a diagnosis)
_MIN, _MAX = np.minimum.reduce, np.maximum.reduce


class SingularAlphaDot(RuntimeError):
    """The implicit alpha-dot equation has (nearly) lost its root: see ``simulate(singular_margin=)``."""


def _is_plain_polynomial(term) -> bool:
    """A :class:`PolynomialAero` whose evaluation is the stock one (so its closed form applies)."""
    return (isinstance(term, PolynomialAero) and type(term).__call__ is PolynomialAero.__call__
            and type(term).cl_of is PolynomialAero.cl_of and type(term).cm_of is PolynomialAero.cm_of)


class _Rhs:
    """Right-hand side of Eq. 5 for a batch of P trajectories.

    A fit evaluates it ~10^5 times on arrays of ~20 members, where numpy's per-call
    overhead, not arithmetic, is the price. So the quantities that depend on the
    state alone (V, gamma, alpha, x_rel, separation) are computed once per call and
    only alpha-dot varies inside the implicit solve; and polynomial terms
    (:class:`~dropfilm.aero.PolynomialAero`, summed into one coefficient set) are
    evaluated in closed form: their C_L is a known cubic in alpha-dot, so the solve
    iterates on it with its exact derivative and calls the other terms only as
    often as their own dependence on alpha-dot requires (see :meth:`solve`).
    """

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
        poly = [t for t in self.terms if _is_plain_polynomial(t)]
        self.others = tuple(t for t in self.terms if not _is_plain_polynomial(t))
        # the polynomials' coefficients, index first: (6,) / (7,) or (6, P) / (7, P)
        self.pcl = sum(np.asarray(t.cl, float).T for t in poly) if poly else None
        self.pcm = sum(np.asarray(t.cm, float).T for t in poly) if poly else None
        # (their rows, taken once: indexing them anew at every evaluation is a cost of its own)
        self._cl = tuple(self.pcl) if poly else None
        self._cm = tuple(self.pcm) if poly else None
        # terms that declare C_L independent of alpha-dot (``alpha_dot_free``: drag, the flow field) are
        # evaluated once per solve; for any other the solve checks, by evaluating them at the root
        self._others_ad_free = all(getattr(t, "alpha_dot_free", False) for t in self.others)
        self.margin = None              # set by simulate (singular_margin) for the integration only

    # ------------------------------------------------------------ coefficients
    def _input(self, t, x, z, u, w, theta, q, V, gamma, alpha_deg) -> dict:
        """The fields of :class:`AeroInput` except alpha-dot."""
        x_rel = x - self.U * t
        return dict(t=t, x=x, z=z, u=u, w=w, theta=theta, q=q, V=V, gamma=gamma, alpha_deg=alpha_deg,
                    x_rel=x_rel, separation_m=np.hypot(x_rel - self.x0, z - self.z0))

    def _others(self, st: dict | None, alpha_dot):
        """Sum of the non-polynomial terms' (C_L, C_D, C_M); 0.0 each when there are none."""
        cl = cd = cm = 0.0
        if self.others:
            s = AeroInput(alpha_dot=alpha_dot, **st)
            for term in self.others:
                dcl, dcd, dcm = term(s)
                cl = cl + dcl
                cd = cd + dcd
                cm = cm + dcm
        return cl, cd, cm

    def _poly_cl(self, a, ad):
        """Polynomial C_L (Eq. 9) at alpha a (deg) and alpha-dot ad (as PolynomialAero.cl_of)."""
        c = self._cl
        a2, ad2 = a * a, ad * ad
        return c[0] + a * (c[1] + c[3] * a2) + ad * (c[2] + c[4] * ad2 + c[5] * a2)

    def _poly_cm(self, a, ad):
        """Polynomial C_M (Eq. 11) (as PolynomialAero.cm_of)."""
        c = self._cm
        a2, ad2 = a * a, ad * ad
        return c[0] + a * (c[1] + c[3] * a2 + c[6] * ad2) + ad * (c[2] + c[4] * ad2 + c[5] * a2)

    def coefficients(self, t, x, z, u, w, theta, q, alpha_dot):
        """(C_L, C_D, C_M) summed over all terms at a given alpha-dot, each of the shape of t."""
        gamma = np.arctan2(w, u)
        a = np.degrees(gamma - theta)
        st = self._input(t, x, z, u, w, theta, q, np.hypot(u, w), gamma, a) if self.others else None
        cl, cd, cm = self._others(st, alpha_dot)
        if self.pcl is not None:
            cl = cl + self._poly_cl(a, alpha_dot)
            cm = cm + self._poly_cm(a, alpha_dot)
        shape = np.shape(t)
        return (np.broadcast_to(cl, shape), np.broadcast_to(cd, shape), np.broadcast_to(cm, shape))

    def solve(self, base, k, a, st):
        """alpha-dot, and (C_L, C_D, C_M) there: the root of f(ad) = ad - base + k C_L(ad).

        base = g u / V^2 - q and k = qbar S / (m V) (module doc); a = alpha (deg);
        st the other terms' input (None without other terms). C_L = P(ad) + O(ad):
        P the polynomial part, a cubic c + A1 ad + A3 ad^3 (A1 = a2 + a5 alpha^2,
        A3 = a4) solved by Newton's method (up to 30 steps) with its exact
        derivative; O the other terms (black boxes), first held at their value at
        ad_0 = base. Then O is evaluated at that root: when its C_L has not changed
        (drag and the flow field do not depend on alpha-dot) the root is exact and
        the same evaluation gives C_D and C_M. Otherwise Newton continues with a
        secant slope for O, one evaluation of O a step.

        f is nearly linear (f' = 1 + k dC_L/d(ad) with k dC_L/d(ad) ~ -0.03 here),
        so Newton from the linear root converges in two or three steps. Stopping:
        |step| < 1e-11 rad/s (C_L then moves by ~1e-11, far below anything the
        integrator resolves).
        """
        poly = self.pcl is not None
        ad0 = base
        others = st is not None
        ocl0, ocd, ocm = self._others(st, ad0) if others else (0.0, 0.0, 0.0)
        # (the arithmetic is written out so that each step is one array operation: this runs some 10^5
        # times a fit on ~20-member arrays, where each operation's call overhead is the cost; the
        # results are those of the plain expressions, operation for operation)
        if poly:
            c = self._cl
            a2 = a * a
            # f(ad) = B + K1 ad + K3 ad^3
            lin = c[0] + a * (c[1] + c[3] * a2)
            B = k * (lin + ocl0 if others else lin) - base
            K1 = K1_raw = 1.0 + k * (c[2] + c[5] * a2)
            K3 = k * c[4]
            K3x3 = 3.0 * K3
            if not _MIN(np.abs(K1), None) >= 1e-3:          # (NaN too: as np.any(|K1| < 1e-3) then does nothing)
                K1 = np.where(np.abs(K1) < 1e-3, 1.0, K1)
            ad = -B / K1
            for _ in range(30):
                ad2 = ad * ad
                slope = K1 + K3x3 * ad2
                if not _MIN(np.abs(slope), None) >= 1e-3:
                    slope = np.where(np.abs(slope) < 1e-3, 1.0, slope)
                step = (B + ad * (K1 + K3 * ad2)) / slope
                ad = ad - step
                if _MAX(np.abs(step), None) < 1e-11:
                    break
        else:
            ad = base - k * ocl0          # f is linear
        o_slope = 0.0
        if others and not self._others_ad_free:
            ocl, ocd, ocm = self._others(st, ad)
            shape = np.shape(ad)
            if not np.array_equal(np.broadcast_to(ocl, shape), np.broadcast_to(ocl0, shape), equal_nan=True):
                # O depends on alpha-dot: Newton steps on P + O with a secant slope for O
                ad_prev, ocl_prev, o_slope = ad0, ocl0, 0.0
                for _ in range(8):
                    with np.errstate(invalid="ignore", divide="ignore"):
                        sec = (ocl - ocl_prev) / (ad - ad_prev)
                    o_slope = np.where(np.isfinite(sec) & (ad != ad_prev), sec, o_slope)
                    if poly:
                        c = self._cl
                        pcl = self._poly_cl(a, ad)
                        pd = c[2] + 3.0 * c[4] * ad * ad + c[5] * a * a
                    else:
                        pcl, pd = 0.0, 0.0
                    slope = 1.0 + k * (pd + o_slope)
                    slope = np.where(np.abs(slope) < 1e-3, 1.0, slope)
                    step = (ad - base + k * (pcl + ocl)) / slope
                    ad_prev, ocl_prev = ad, ocl
                    ad = ad - step
                    if (np.abs(step) < 1e-11).all():
                        break
                    ocl, ocd, ocm = self._others(st, ad)
            ocl0 = ocl
        cl, cd, cm = ocl0, ocd, ocm
        if poly:
            cl = cl + self._poly_cl(a, ad) if others else self._poly_cl(a, ad)
            cm = cm + self._poly_cm(a, ad) if others else self._poly_cm(a, ad)
        if self.margin is not None:
            # f'(ad) at the root (the other terms' part from their secant slope)
            fp = (K1_raw + K3x3 * ad * ad if poly else 1.0)
            if others:
                fp = fp + k * o_slope
            if not np.all(fp > self.margin):
                raise SingularAlphaDot(
                    f"the implicit alpha-dot equation became singular (f' = 1 + k dC_L/d(alpha-dot) = "
                    f"{np.nanmin(fp):.3g} <= {self.margin:g}): a model outside any store's range")
        return ad, cl, cd, cm

    def derived(self, t, y):
        """Accelerations, alpha-dot and coefficients for states y of shape (6, ...)."""
        x, z, u, w, theta, q = y
        V2 = u * u + w * w
        V = np.sqrt(V2)
        gamma = np.arctan2(w, u)
        a = np.degrees(gamma - theta)
        st = self._input(t, x, z, u, w, theta, q, V, gamma, a) if self.others else None
        k = (0.5 * self.rho * self.S / self.m) * V         # qbar S / (m V)
        base = self.g * u / V2 - q
        ad, cl, cd, cm = self.solve(base, k, a, st)
        shape = np.shape(t)
        cl, cd, cm = (c if np.shape(c) == shape else np.broadcast_to(c, shape) for c in (cl, cd, cm))
        kV = k * V                                       # qbar S / m
        sg, cg = w / V, u / V
        du = kV * (cl * sg - cd * cg)                               # Eq. 5a
        dw = self.g - kV * (cl * cg + cd * sg)                      # Eq. 5b
        dq = (-0.5 * self.rho * self.S * self.l / self.I) * V2 * cm  # Eq. 5c
        return du, dw, dq, ad, cl, cd, cm

    def _accelerations(self, t: float, y):
        """du, dw, dq for states y (6, P) at the time t (a float): :meth:`derived`'s, the integrator's
        share of it (the coefficients not broadcast; a C_D of none left out of the sums). Its first
        lines repeat derived's on purpose: a helper shared by the two would add back a call per
        evaluation, the kind of overhead this method exists to save."""
        x, z, u, w, theta, q = y
        V2 = u * u + w * w
        V = np.sqrt(V2)
        gamma = np.arctan2(w, u)
        a = np.degrees(gamma - theta)
        st = self._input(np.full(u.shape, t), x, z, u, w, theta, q, V, gamma, a) if self.others else None
        k = (0.5 * self.rho * self.S / self.m) * V
        base = self.g * u / V2 - q
        _, cl, cd, cm = self.solve(base, k, a, st)
        kV = k * V
        sg, cg = w / V, u / V
        if type(cd) is float and cd == 0.0:
            du = kV * (cl * sg)
            dw = self.g - kV * (cl * cg)
        else:
            du = kV * (cl * sg - cd * cg)
            dw = self.g - kV * (cl * cg + cd * sg)
        dq = (-0.5 * self.rho * self.S * self.l / self.I) * V2 * cm
        return du, dw, dq

    def solve_alpha_dot(self, t, x, z, u, w, theta, q):
        """The implicit alpha-dot (see :meth:`solve`)."""
        return self.derived(t, np.array([x, z, u, w, theta, q]))[3]

    def __call__(self, t, yflat):
        self.evaluations += 1
        if self.max_evaluations is not None and self.evaluations > self.max_evaluations:
            raise RuntimeError(f"integration needed more than {self.max_evaluations} evaluations "
                               "(a stiff or exploding model)")
        y = yflat.reshape(6, -1)
        du, dw, dq = self._accelerations(t, y)
        return np.concatenate([y[2], y[3], du, dw, y[5], dq])


def simulate(store: Store, flight: Flight, terms: Sequence[CoefficientTerm], initial,
             t_eval, *, gravity_m_s2: float = G, rtol: float = 1e-9, atol: float = 1e-9,
             method: str = "DOP853", max_evaluations: int | None = None,
             singular_margin: float | None = None) -> SimResult:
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
    singular_margin : raise :class:`SingularAlphaDot` (a RuntimeError) when, during the
        integration, f'(alpha-dot) = 1 + (qbar S / m V) dC_L/d(alpha-dot) of the implicit
        equation (module doc) is not above this value for some member (None: no check).
        At f' = 0 the equation's root folds away and alpha-dot is undefined; near it
        the motion is stiff and the integrator crawls. For the seed's model f' is
        about 0.97; a fit uses 0.1 to give up at once on a trial model far outside
        any store's range (dC_L/d(alpha-dot) < -40 per rad/s here).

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
    rhs.margin = singular_margin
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
    rhs.margin = None            # frames after a tumble are NaN here: no check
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
