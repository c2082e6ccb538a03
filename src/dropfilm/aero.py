"""The store's aerodynamics: the polynomial models (Eqs. 9, 11) and Eqs. 6-8.

In the polynomial models alpha is in degrees and alpha-dot in rad/s
(dimensional), as in the seed's Eqs. 12-13.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropfilm import G

CL_NAMES = ("CL0", "a1", "a2", "a3", "a4", "a5")
CM_NAMES = ("CM0", "b1", "b2", "b3", "b4", "b5", "b6")
COEFF_NAMES = CL_NAMES + CM_NAMES


def cl_regressors(alpha_deg, alpha_dot):
    """Columns of Eq. 9: 1, alpha, alpha-dot, alpha^3, alpha-dot^3, alpha^2 alpha-dot.

    Returns an array of shape ``broadcast(alpha, alpha_dot).shape + (6,)``.
    """
    a, q = np.broadcast_arrays(np.asarray(alpha_deg, float), np.asarray(alpha_dot, float))
    return np.stack([np.ones_like(a), a, q, a**3, q**3, a**2 * q], axis=-1)


def cm_regressors(alpha_deg, alpha_dot):
    """Columns of Eq. 11: those of Eq. 9 plus alpha alpha-dot^2. Shape ``(..., 7)``."""
    a, q = np.broadcast_arrays(np.asarray(alpha_deg, float), np.asarray(alpha_dot, float))
    return np.stack([np.ones_like(a), a, q, a**3, q**3, a**2 * q, a * q**2], axis=-1)


@dataclass(frozen=True)
class PolynomialAero:
    """C_L (Eq. 9) and C_M (Eq. 11) as polynomials in alpha (deg) and alpha-dot (rad/s).

    ``cl`` has shape (6,) or (P, 6) and ``cm`` (7,) or (P, 7); a leading batch
    axis P evaluates P models at once (used for finite-difference Jacobians).
    C_D is zero: the seed's model has no drag (an effect adds it).
    """

    cl: np.ndarray
    cm: np.ndarray

    @classmethod
    def from_dict(cls, coeffs: dict[str, float]) -> "PolynomialAero":
        return cls(np.array([coeffs[k] for k in CL_NAMES], float),
                   np.array([coeffs[k] for k in CM_NAMES], float))

    @classmethod
    def from_vector(cls, p) -> "PolynomialAero":
        p = np.asarray(p, float)
        return cls(p[..., :6], p[..., 6:13])

    def vector(self) -> np.ndarray:
        return np.concatenate([self.cl, self.cm], axis=-1)

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in zip(COEFF_NAMES, self.vector())}

    def cl_of(self, alpha_deg, alpha_dot):
        """C_L at (alpha, alpha-dot); broadcasts a batch axis of the coefficients."""
        a = np.asarray(alpha_deg, float)
        q = np.asarray(alpha_dot, float)
        c = np.asarray(self.cl).T          # (6,) or (6, P): the coefficient index first
        a2, q2 = a * a, q * q              # (products, not **: this runs inside the integrator)
        return c[0] + a * (c[1] + c[3] * a2) + q * (c[2] + c[4] * q2 + c[5] * a2)

    def cm_of(self, alpha_deg, alpha_dot):
        """C_M at (alpha, alpha-dot)."""
        a = np.asarray(alpha_deg, float)
        q = np.asarray(alpha_dot, float)
        c = np.asarray(self.cm).T
        a2, q2 = a * a, q * q
        return c[0] + a * (c[1] + c[3] * a2 + c[6] * q2) + q * (c[2] + c[4] * q2 + c[5] * a2)

    def __call__(self, s):
        """Coefficient term for :mod:`dropfilm.dynamics`: returns (C_L, C_D, C_M)."""
        return self.cl_of(s.alpha_deg, s.alpha_dot), 0.0, self.cm_of(s.alpha_deg, s.alpha_dot)


# The seed's published models.
EQ12A = dict(CL0=1.568, a1=0.3349, a2=-1.3978, a3=-0.0001469, a4=0.01333, a5=0.000902)
EQ13 = dict(CL0=0.044, a1=0.27, a2=-1.3956, a3=-0.0001355, a4=0.017965, a5=0.000816)
EQ12B = dict(CM0=0.0382, b1=0.02946, b2=0.0797, b3=0.0000212, b4=0.001835, b5=0.0001265, b6=0.000328)
SEED_TRUTH = PolynomialAero.from_dict({**EQ13, **EQ12B})  # C_L of Eq. 13, C_M of Eq. 12b


def cl_max(model: PolynomialAero, alpha_dot: float, alpha_range=(-40.0, 60.0)) -> tuple[float, float]:
    """Maximum of C_L over alpha at fixed alpha-dot: returns (alpha_deg, C_Lmax).

    dC_L/dalpha = a1 + 3 a3 alpha^2 + 2 a5 alpha alpha-dot = 0 (Fig. 9 of the seed);
    the root inside ``alpha_range`` with the larger C_L is returned.
    """
    c = model.cl
    roots = np.roots([3 * c[3], 2 * c[5] * alpha_dot, c[1]])
    real = [r.real for r in roots if abs(r.imag) < 1e-12 and alpha_range[0] <= r.real <= alpha_range[1]]
    if not real:
        raise ValueError("C_L has no stationary point in the alpha range")
    best = max(real, key=lambda a: float(model.cl_of(a, alpha_dot)))
    return float(best), float(model.cl_of(best, alpha_dot))


def coefficients_from_derivatives(theta, xi_d, zeta_d, theta_d, xi_dd, zeta_dd, theta_dd, *,
                                  mu: float, k_yy: float, g_delta2_over_l: float, delta_s: float):
    """Eqs. 6-8: per-sample C_L, C_D, C_M, alpha (deg) and alpha-dot (rad/s).

    Inputs are theta (rad) and the first and second derivatives of xi, zeta and
    theta with respect to tau = t U / l; ``delta_s`` = l/U converts the
    alpha-dot per unit tau to rad/s. Returns a dict of arrays.
    """
    v2 = xi_d**2 + zeta_d**2
    A = 2.0 * mu / v2                                     # Eq. 7a
    gamma = np.arctan2(zeta_d, xi_d)                      # Eq. 8a
    gamma_d = (xi_d * zeta_dd - zeta_d * xi_dd) / v2      # Eq. 8b
    sg, cg = np.sin(gamma), np.cos(gamma)
    cl = A * (xi_dd * sg + (g_delta2_over_l - zeta_dd) * cg)   # Eq. 6a
    cd = A * ((g_delta2_over_l - zeta_dd) * sg - xi_dd * cg)   # Eq. 6b
    cm = -A * k_yy**2 * theta_dd                               # Eq. 6b
    alpha = gamma - theta                                      # Eq. 7b
    alpha_d = gamma_d - theta_d                                # Eq. 7b
    return dict(CL=cl, CD=cd, CM=cm, alpha_deg=np.degrees(alpha),
                alpha_dot=alpha_d / delta_s, gamma=gamma)


def g_delta2_over_l(length_m: float, airspeed_m_s: float) -> float:
    """The nondimensional gravity g delta^2 / l of Eq. 5b."""
    delta = length_m / airspeed_m_s
    return G * delta**2 / length_m
