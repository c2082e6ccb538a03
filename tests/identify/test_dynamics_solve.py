"""The implicit alpha-dot solve: the polynomial closed form, black-box terms, the singular guard."""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.aero import SEED_TRUTH, PolynomialAero
from dropfilm.dynamics import InitialState, SingularAlphaDot, simulate
from tests.helpers.full_tank import FLIGHT as FULL_FLIGHT, STORE as FULL_STORE

STORE, FLIGHT = FULL_STORE, FULL_FLIGHT
TIGHT = dict(rtol=1e-11, atol=1e-11)
FIELDS = ("x_m", "z_m", "theta_deg", "alpha_deg", "alpha_dot", "CL", "CD", "CM")


def _black_box(model: PolynomialAero):
    """The same polynomial as an opaque term: the simulator must iterate on it (secant path)."""
    def term(s):
        return model.cl_of(s.alpha_deg, s.alpha_dot), 0.0, model.cm_of(s.alpha_deg, s.alpha_dot)
    return term


def _residual(sim, model_cl):
    """f(ad) = ad - (g u / V^2 - q) + k C_L of the implicit equation at the reported samples."""
    V2 = sim.u_m_s**2 + sim.w_m_s**2
    k = 0.5 * FLIGHT.air_density_kg_m3 * np.sqrt(V2) * STORE.reference_area_m2 / STORE.mass_kg
    return sim.alpha_dot - (9.80665 * sim.u_m_s / V2 - sim.q_rad_s) + k * model_cl


def test_closed_form_polynomial_equals_the_black_box_path():
    """A PolynomialAero (closed-form Newton) and the same model as an opaque term (secant
    iterations on the terms) give the same motion: both solve f(ad) = 0 to 1e-11 rad/s, so
    they agree to the integration error (~1e-9 at rtol 1e-11) and not only by construction."""
    t = np.arange(40) / 64.0
    models = np.stack([SEED_TRUTH.vector() * f for f in (1.0, 0.8, 1.2)])
    y0 = np.stack([InitialState(theta_deg=th).vector(FLIGHT) for th in (1.8, 2.25, 2.75)])
    poly = PolynomialAero.from_vector(models)
    fast = simulate(STORE, FLIGHT, [poly], y0, t, **TIGHT)
    slow = simulate(STORE, FLIGHT, [_black_box(poly)], y0, t, **TIGHT)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(fast, f), getattr(slow, f), rtol=1e-8, atol=1e-8, err_msg=f)
    assert np.ptp(fast.alpha_dot) > 1.0                  # alpha-dot really varies


def test_alpha_dot_dependent_extra_term_is_solved():
    """An extra term whose C_L depends on alpha-dot (as apparent mass does) is iterated on:
    the reported alpha-dot satisfies the implicit equation with the total C_L."""
    t = np.arange(40) / 64.0
    extra_slope = -0.6      # dC_L/d(alpha-dot) of the extra term, per rad/s

    def extra(s):
        return 0.05 + extra_slope * s.alpha_dot + 0.02 * s.alpha_dot**2, 0.01, 0.0

    sim = simulate(STORE, FLIGHT, [SEED_TRUTH, extra], InitialState(theta_deg=2.0), t, **TIGHT)
    ad = sim.alpha_dot
    total_cl = SEED_TRUTH.cl_of(sim.alpha_deg, ad) + 0.05 + extra_slope * ad + 0.02 * ad**2
    np.testing.assert_allclose(sim.CL, total_cl, atol=1e-12)
    np.testing.assert_allclose(_residual(sim, total_cl), 0.0, atol=1e-10)
    np.testing.assert_allclose(sim.CD, 0.01, atol=0)
    # the term matters: without it alpha-dot differs by far more than the tolerance
    plain = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=2.0), t, **TIGHT)
    assert np.max(np.abs(plain.alpha_dot - ad)) > 1e-3


def test_alpha_dot_free_extra_term_keeps_its_exact_root():
    """An extra term that does not depend on alpha-dot (a constant lift) is evaluated at the root."""
    t = np.arange(40) / 64.0
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH, lambda s: (0.1 + 0.0 * s.V, 0.0, 0.0)],
                   InitialState(theta_deg=2.0), t, **TIGHT)
    total_cl = SEED_TRUTH.cl_of(sim.alpha_deg, sim.alpha_dot) + 0.1
    np.testing.assert_allclose(sim.CL, total_cl, atol=1e-12)
    np.testing.assert_allclose(_residual(sim, total_cl), 0.0, atol=1e-10)


def test_singular_margin_gives_up_on_a_folding_model():
    """dC_L/d(alpha-dot) = a2 = -60 per rad/s makes f' = 1 + k a2 = 1 - 0.0217 * 60 < 0 at
    release: the guard raises at once; the seed's model (f' ~ 0.97) passes it, unchanged."""
    t = np.arange(40) / 64.0
    bad = SEED_TRUTH.vector().copy()
    bad[2] = -60.0
    k = 0.5 * FLIGHT.air_density_kg_m3 * 110.0 * STORE.reference_area_m2 / STORE.mass_kg
    assert 1 + k * bad[2] < 0.1
    with pytest.raises(SingularAlphaDot):
        simulate(STORE, FLIGHT, [PolynomialAero.from_vector(bad)], InitialState(theta_deg=2.0), t,
                 rtol=1e-6, atol=1e-6, method="RK45", singular_margin=0.1)
    a = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=2.0), t, singular_margin=0.1)
    b = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=2.0), t)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_a_term_declared_alpha_dot_free_is_evaluated_once_with_the_same_motion():
    """A term that declares ``alpha_dot_free`` is not re-evaluated at the root (drag, the flow
    field: a fit calls the right-hand side ~10^5 times); the motion is the undeclared term's to
    the bit, and the catalog's declared terms do not depend on alpha-dot."""
    from dropfilm.config import Film, FilmConfig
    from dropfilm.dynamics import AeroInput
    from dropfilm.effects import catalog

    t = np.arange(40) / 64.0
    calls = {"n": 0}

    def lift(s):
        calls["n"] += 1
        return 0.02 * np.exp(-s.separation_m / 0.5), 0.01, -0.002

    def declared(s):
        return lift(s)
    declared.alpha_dot_free = True
    a = simulate(STORE, FLIGHT, [SEED_TRUTH, lift], InitialState(theta_deg=2.0), t, rtol=1e-6, atol=1e-6,
                 method="RK45")
    n_plain, calls["n"] = calls["n"], 0
    b = simulate(STORE, FLIGHT, [SEED_TRUTH, declared], InitialState(theta_deg=2.0), t, rtol=1e-6, atol=1e-6,
                 method="RK45")
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert calls["n"] < 0.6 * n_plain, (calls["n"], n_plain)
    # the catalog's declarations hold: the same state at two alpha-dots gives the same coefficients
    cfg = FilmConfig(store=STORE, flight=FLIGHT, film=Film(frame_rate_hz=64.0, release_frame=1,
                                                           flight_direction="right", roundel_diameter_m=0.6))
    P = 3
    st = {k: np.linspace(0.1, 0.3, P) for k in AeroInput.__dataclass_fields__}
    declared_terms = 0
    for eff in catalog(cfg).values():
        p = np.tile(np.array(eff.guess, float), (P, 1)) + 0.1
        for term in eff.terms(p):
            if getattr(term, "alpha_dot_free", False):
                declared_terms += 1
                lo = term(AeroInput(**{**st, "alpha_dot": np.full(P, -2.0)}))
                hi = term(AeroInput(**{**st, "alpha_dot": np.full(P, 3.0)}))
                for x, y in zip(lo, hi):
                    np.testing.assert_array_equal(np.broadcast_to(x, (P,)), np.broadcast_to(y, (P,)))
    assert declared_terms >= 2
