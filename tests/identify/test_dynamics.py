"""The Eq. 5 simulator against closed-form motions, and the implicit alpha-dot."""

from __future__ import annotations

import numpy as np

from dropfilm import G
from dropfilm.aero import SEED_TRUTH, PolynomialAero
from dropfilm.dynamics import InitialState, simulate
from tests.helpers.full_tank import FLIGHT as FULL_FLIGHT, STORE as FULL_STORE

STORE, FLIGHT = FULL_STORE, FULL_FLIGHT
TIGHT = dict(rtol=1e-11, atol=1e-11)
# With rtol = atol = 1e-11 over ~1 s the integration error is ~1e-9 in each state;
# the tolerances below leave a factor of ~10-100 on that.


def _zero(s):
    return 0.0, 0.0, 0.0


def test_free_fall_with_zero_coefficients():
    t = np.linspace(0, 1.0, 41)
    init = InitialState(x_m=0.3, z_m=-0.2, theta_deg=2.0, q_rad_s=0.4, w_m_s=1.5)
    sim = simulate(STORE, FLIGHT, [_zero], init, t, **TIGHT)
    np.testing.assert_allclose(sim.x_m, 0.3 + 110.0 * t, atol=1e-8)
    np.testing.assert_allclose(sim.z_m, -0.2 + 1.5 * t + 0.5 * G * t**2, atol=1e-8)
    np.testing.assert_allclose(sim.theta_deg, 2.0 + np.degrees(0.4 * t), atol=1e-8)
    np.testing.assert_allclose(sim.w_m_s, 1.5 + G * t, atol=1e-8)
    # alpha = gamma - theta (Eq. 7b) with gamma = atan(w/u)
    np.testing.assert_allclose(sim.alpha_deg, np.degrees(np.arctan2(sim.w_m_s, 110.0)) - sim.theta_deg, atol=1e-9)


def test_constant_force_and_moment_through_a_custom_term():
    """A term that turns a fixed inertial force and moment into C_L, C_D, C_M: uniform acceleration."""
    ax, az, M = 0.7, -3.0, 40.0          # aerodynamic accelerations m/s^2 (z down) and moment N m

    def force(s):
        k = 0.5 * FLIGHT.air_density_kg_m3 * s.V**2 * STORE.reference_area_m2 / STORE.mass_kg
        sg, cg = np.sin(s.gamma), np.cos(s.gamma)
        cl = (ax * sg - az * cg) / k                  # Eq. 5a/5b solved for C_L, C_D
        cd = -(ax * cg + az * sg) / k
        cm = M / (k * STORE.mass_kg * STORE.length_m)  # I theta'' = -qbar S l C_M = -M
        return cl, cd, cm

    t = np.linspace(0, 0.8, 33)
    sim = simulate(STORE, FLIGHT, [force], InitialState(theta_deg=1.0, q_rad_s=0.2), t, **TIGHT)
    np.testing.assert_allclose(sim.x_m, 110.0 * t + 0.5 * ax * t**2, atol=1e-7)
    np.testing.assert_allclose(sim.z_m, 0.5 * (G + az) * t**2, atol=1e-7)
    th = np.radians(1.0) + 0.2 * t - 0.5 * M / STORE.pitch_inertia_kg_m2 * t**2
    np.testing.assert_allclose(np.radians(sim.theta_deg), th, atol=1e-8)


def test_pitch_oscillation_without_gravity():
    """g = 0, no lift: the path stays level, alpha = -theta, and C_M = b1 alpha + b2 alpha-dot
    gives theta'' = k (b1 (180/pi) theta + b2 theta'): a damped linear oscillator."""
    b1, b2 = -0.02, -0.002                              # per deg, per rad/s: statically stable, damped
    model = PolynomialAero(np.zeros(6), np.array([0.0, b1, b2, 0, 0, 0, 0]))
    k = 0.5 * FLIGHT.air_density_kg_m3 * 110.0**2 * STORE.reference_area_m2 * STORE.length_m / STORE.pitch_inertia_kg_m2
    w2 = -k * b1 * 180.0 / np.pi
    c = -k * b2                                         # theta'' + c theta' + w2 theta = 0
    wd = np.sqrt(w2 - c**2 / 4)
    th0 = np.radians(3.0)
    t = np.linspace(0, 2.0, 81)
    exact = th0 * np.exp(-c * t / 2) * (np.cos(wd * t) + c / (2 * wd) * np.sin(wd * t))
    sim = simulate(STORE, FLIGHT, [model], InitialState(theta_deg=3.0), t, gravity_m_s2=0.0, **TIGHT)
    np.testing.assert_allclose(np.radians(sim.theta_deg), exact, atol=1e-8)
    np.testing.assert_allclose(sim.z_m, 0.0, atol=1e-12)
    assert 2 * np.pi / wd < 2.0                          # at least one full period was checked


def test_alpha_dot_is_the_derivative_of_alpha():
    """The implicitly solved alpha-dot equals d(alpha)/dt of the trajectory (central differences)."""
    t = np.linspace(0.05, 0.55, 11)
    h = 1e-4
    tt = np.sort(np.concatenate([t - h, t, t + h]))
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=1.8), tt, **TIGHT)
    a = np.radians(sim.alpha_deg).reshape(-1, 3)
    fd = (a[:, 2] - a[:, 0]) / (2 * h)                  # error ~ h^2 alpha''' / 6 ~ 1e-7 rad/s
    np.testing.assert_allclose(sim.alpha_dot.reshape(-1, 3)[:, 1], fd, atol=1e-5)
    assert np.max(np.abs(fd)) > 1.0                     # a drop that really pitches


def test_batch_equals_single_runs():
    t = np.arange(40) / 64.0
    thetas = (1.8, 2.25, 2.75)
    models = np.stack([SEED_TRUTH.vector() * f for f in (1.0, 0.9, 1.1)])
    y0 = np.stack([InitialState(theta_deg=th).vector(FLIGHT) for th in thetas])
    batch = simulate(STORE, FLIGHT, [PolynomialAero.from_vector(models)], y0, t, **TIGHT)
    for i, th in enumerate(thetas):
        one = simulate(STORE, FLIGHT, [PolynomialAero.from_vector(models[i])], InitialState(theta_deg=th), t, **TIGHT)
        for f in ("x_m", "z_m", "theta_deg", "alpha_deg", "alpha_dot", "CL", "CM"):
            np.testing.assert_allclose(getattr(batch, f)[i], getattr(one, f), rtol=1e-7, atol=1e-7, err_msg=f)
