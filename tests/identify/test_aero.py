"""The polynomial models (Eqs. 9, 11), the paper's C_Lmax numbers and Eqs. 6-8 against Eq. 5."""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm import G
from dropfilm.aero import (EQ12B, EQ13, SEED_TRUTH, PolynomialAero, cl_max, cl_regressors, cm_regressors,
                           coefficients_from_derivatives, g_delta2_over_l)
from dropfilm.config import Film, FilmConfig
from dropfilm.dynamics import InitialState, simulate
from tests.helpers.full_tank import FLIGHT as FULL_FLIGHT, STORE as FULL_STORE

STORE, FLIGHT = FULL_STORE, FULL_FLIGHT


@pytest.mark.parametrize("alpha_dot,alpha_deg,clmax", [(0.0, 25.8, 4.68), (-4.6, 18.1, 7.57)])
def test_eq13_clmax_to_the_printed_digits(alpha_dot, alpha_deg, clmax):
    # the seed's Fig. 9 numbers follow from Eq. 13 (seed-notes); printed to 0.1 deg and 0.01
    a, c = cl_max(PolynomialAero.from_dict({**EQ13, **EQ12B}), alpha_dot)
    assert round(a, 1) == alpha_deg
    assert round(c, 2) == clmax


def test_polynomials_match_the_regressors():
    rng = np.random.default_rng(3)
    a = rng.uniform(-30, 30, 50)
    q = rng.uniform(-6, 6, 50)
    m = SEED_TRUTH
    np.testing.assert_allclose(m.cl_of(a, q), cl_regressors(a, q) @ m.cl, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m.cm_of(a, q), cm_regressors(a, q) @ m.cm, rtol=1e-12, atol=1e-12)
    # a batch of P models evaluates each model at its own point
    batch = PolynomialAero.from_vector(np.stack([m.vector(), 2 * m.vector()]))
    np.testing.assert_allclose(batch.cl_of(a[:2], q[:2]), [m.cl_of(a[0], q[0]), 2 * m.cl_of(a[1], q[1])])


def test_eqs_6_to_8_invert_eq_5():
    """Eqs. 6-8 applied to exact derivatives of a simulated drop return its C_L, C_D, C_M, alpha, alpha-dot."""
    cfg = FilmConfig(STORE, FLIGHT, Film(64.0, 1))
    t = np.arange(36) / 64.0
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=1.8), t)
    U, l, m, I = FLIGHT.airspeed_m_s, STORE.length_m, STORE.mass_kg, STORE.pitch_inertia_kg_m2
    V2 = sim.u_m_s**2 + sim.w_m_s**2
    qS = 0.5 * FLIGHT.air_density_kg_m3 * V2 * STORE.reference_area_m2
    sg, cg = sim.w_m_s / np.sqrt(V2), sim.u_m_s / np.sqrt(V2)
    du = qS * (sim.CL * sg - sim.CD * cg) / m
    dw = G - qS * (sim.CL * cg + sim.CD * sg) / m
    dq = -qS * l * sim.CM / I
    d = l / U                                  # d/dtau = delta d/dt, delta = l/U
    out = coefficients_from_derivatives(np.radians(sim.theta_deg), sim.u_m_s * d / l, sim.w_m_s * d / l,
                                        sim.q_rad_s * d, du * d**2 / l, dw * d**2 / l, dq * d**2,
                                        mu=cfg.mu(), k_yy=STORE.k_yy,
                                        g_delta2_over_l=g_delta2_over_l(l, U), delta_s=cfg.delta_s())
    for key, ref in (("CL", sim.CL), ("CD", sim.CD), ("CM", sim.CM), ("alpha_deg", sim.alpha_deg),
                     ("alpha_dot", sim.alpha_dot)):
        np.testing.assert_allclose(out[key], ref, rtol=1e-9, atol=1e-9, err_msg=key)
