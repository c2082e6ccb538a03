"""The effect catalog: each hook against a closed form or an independent computation.

The store and flight are the seed's full tank (l = 3.0 m, m = 199.5 kg,
I = 55.6 kg m^2, S = 0.0707 m^2, U = 110 m/s, rho = 1.112 kg/m^3), 40 frames at
64 frames/s from a release attitude that stays within the model's range.
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.aero import SEED_TRUTH
from dropfilm.dynamics import simulate
from dropfilm.effects import EFFECT_IDS, catalog, ordered
from tests.helpers.full_tank import CONFIG as FULL_TANK

CFG = FULL_TANK
T = np.arange(40) / 64.0
U = CFG.flight.airspeed_m_s


def _y0(theta_deg=2.25):
    return np.array([[0.0, 0.0, U, 0.0, np.radians(theta_deg), 0.0]])


def _sim(terms=(), y0=None, t=T):
    return simulate(CFG.store, CFG.flight, [SEED_TRUTH, *terms], _y0() if y0 is None else y0, t)


@pytest.fixture(scope="module")
def cat():
    return catalog(CFG)


def test_catalog_has_the_contract_ids_with_units_bounds_and_text(cat):
    assert tuple(cat) == EFFECT_IDS
    contract = {"drag": ("CD0",), "interference": ("dCL0", "dCM0", "decay_length_m"),
                "ejection": ("w0_m_s", "q0_deg_s"), "frame-rate": ("frame_rate_hz", "drift_hz_per_s"),
                "aircraft-motion": ("az_m_s2", "pitch_rate_deg_s")}
    for eid, names in contract.items():
        assert cat[eid].param_names[:len(names)] == names       # the documented ones (docs/formats.md), first
    # the pivot of the aircraft's pitch is a nuisance parameter: fitted, not a key
    assert cat["aircraft-motion"].param_names[2:] == ("pivot_x_m", "pivot_z_m")
    assert cat["aircraft-motion"].key_params == ("az_m_s2", "pitch_rate_deg_s")
    for e in cat.values():
        assert len(e.explanation) > 60 and e.name
        k = len(e.param_names)
        assert len(e.units) == len(e.guess) == len(e.lower) == len(e.upper) == k
        for g, lo, hi in zip(e.guess, e.lower, e.upper):
            assert lo <= g <= hi
        for name, v, lo, hi in zip(e.param_names, e.null_values, e.lower, e.upper):
            if name in e.key_params:
                assert lo <= v <= hi            # "absent" is inside the bounds: the fit can find it
    assert not cat["out-of-plane"].modelled
    assert [e.shared for e in cat.values()][:6] == [True, True, False, False, False, True]
    assert cat["frame-rate"].null_values == (64.0, 0.0)
    assert ordered([cat["frame-rate"], cat["drag"], cat["aircraft-motion"]])[-1].id == "frame-rate"


def test_drag_slows_x_by_the_known_amount(cat):
    # Constant deceleration qbar S CD0 / m along a path within a few degrees of x:
    # dx = -(rho U^2 S CD0 / 4 m) t^2. Budget: the path angle (cos gamma > 0.995),
    # the speed loss (2 % of qbar at 0.6 s) and the lift's share of x -> 2 %.
    cd0 = 0.3
    base = _sim()
    d = _sim(cat["drag"].terms(np.array([[cd0]])))
    expected = -CFG.flight.air_density_kg_m3 * U**2 * CFG.store.reference_area_m2 * cd0 / (4 * CFG.store.mass_kg) * T**2
    np.testing.assert_allclose((d.x_m - base.x_m)[0, 1:], expected[1:], rtol=0.02)
    np.testing.assert_allclose(d.CD[0], cd0, rtol=1e-12)


def test_drag_batches_one_parameter_per_trajectory(cat):
    p = np.array([[0.0], [0.5]])
    d = simulate(CFG.store, CFG.flight, [SEED_TRUTH, *cat["drag"].terms(p)], np.repeat(_y0(), 2, 0), T)
    np.testing.assert_allclose(d.CD[:, -1], [0.0, 0.5])
    assert d.x_m[1, -1] < d.x_m[0, -1] - 0.1


def test_ejection_initial_state_shows_as_z_w0_t_and_theta_q0_t(cat):
    # Early on the differences are w0 t and q0 t plus terms in t^2 (the lift and
    # moment the changed alpha and alpha-dot cause): the linear coefficient of a
    # cubic fitted over the first 8 frames (0.11 s) is w0 and q0 within 1 %
    # (the quartic remainder over 0.11 s is well below that).
    w0, q0 = 1.0, 5.0
    y1 = cat["ejection"].initial(_y0(), np.array([[w0, q0]]))
    assert y1[0, 3] == pytest.approx(w0) and y1[0, 5] == pytest.approx(np.radians(q0))
    base, e = _sim(), _sim(y0=y1)
    early = slice(0, 8)
    X = np.stack([T[early], T[early] ** 2, T[early] ** 3], axis=1)
    slope_z = np.linalg.lstsq(X, (e.z_m - base.z_m)[0, early], rcond=None)[0][0]
    slope_th = np.linalg.lstsq(X, (e.theta_deg - base.theta_deg)[0, early], rcond=None)[0][0]
    assert slope_z == pytest.approx(w0, rel=0.01)
    assert slope_th == pytest.approx(q0, rel=0.01)


def test_frame_rate_time_map_constant_and_drifting(cat):
    fr = cat["frame-rate"]
    t_true = fr.time_map(T, np.array([[60.0, 0.0], [64.0, 0.0]]))
    np.testing.assert_allclose(t_true[0], T * 64.0 / 60.0, rtol=1e-12)       # exact for a constant speed
    np.testing.assert_allclose(t_true[1], T, atol=1e-15)
    # Drift: the instantaneous speed 1/dt rises by D per second and its mean over
    # the film (frames counted / time taken) is frame_rate_hz (second-order error
    # D^2 T^2 / N^2 ~ 1e-4 for D = 4 Hz/s).
    D = 4.0
    tt = fr.time_map(T, np.array([[62.0, D]]))[0]
    assert (len(T) - 1) / tt[-1] == pytest.approx(62.0, rel=1e-3)
    rate = 1.0 / np.diff(tt)
    mid = 0.5 * (tt[1:] + tt[:-1])
    slope = np.polyfit(mid, rate, 1)[0]
    assert slope == pytest.approx(D, rel=0.02)


def test_frame_rate_measure_keeps_the_reduction_x_convention(cat):
    # reduce.py writes x = U t_nominal + film x, film x = x_true - U t_true.
    fr = cat["frame-rate"]
    p = np.array([[60.0, 0.0]])
    t_true = fr.time_map(T, p)
    sim = _sim(t=t_true[0])
    x, z, th = fr.measure(T, t_true, sim.x_m, sim.z_m, sim.theta_deg, p, U)
    np.testing.assert_allclose(x - U * T, sim.x_m - U * t_true, atol=1e-12)
    np.testing.assert_array_equal(z, sim.z_m)
    np.testing.assert_array_equal(th, sim.theta_deg)


def test_aircraft_motion_measure(cat):
    am = cat["aircraft-motion"]
    sim = _sim()
    t2 = T[None, :]
    az, rate = -2.0, 3.0
    x, z, th = am.measure(T, t2, sim.x_m, sim.z_m, sim.theta_deg, np.array([[az, 0.0, 0.0, 0.0]]), U)
    np.testing.assert_allclose(z, sim.z_m - 0.5 * az * T**2, atol=1e-12)      # aircraft rose: store looks lower
    np.testing.assert_allclose(x, sim.x_m, atol=1e-12)
    x, z, th = am.measure(T, t2, sim.x_m, sim.z_m, sim.theta_deg, np.array([[0.0, rate, 0.0, 0.0]]), U)
    phi = np.radians(rate) * T
    np.testing.assert_allclose(th, sim.theta_deg - rate * T, atol=1e-12)     # nose-down aircraft: store looks nose-up
    # In axes turned nose-down by phi, a store below the aircraft appears ahead by z sin(phi).
    xr = sim.x_m - U * T
    np.testing.assert_allclose(x - U * T, xr * np.cos(phi) + sim.z_m * np.sin(phi), atol=1e-12)
    np.testing.assert_allclose(z, -xr * np.sin(phi) + sim.z_m * np.cos(phi), atol=1e-12)


def test_aircraft_motion_pivot_matches_the_renderers_rigid_aircraft(cat):
    # The renderer (synth.physics, written independently) moves the roundel as a point of
    # a rigid aircraft pitching about its c.g.; what a perfect reader then measures,
    # reduced to the release c.g. as dropfilm.reduce does, must be the effect's measure
    # with the pivot at (aircraft c.g. - store release c.g.).
    from synth.physics import AIRCRAFT_CG_M, STORE_RELEASE_CG_M, aircraft_pose
    am = cat["aircraft-motion"]
    sim = _sim()
    az, rate = -3.0, -1.5
    roundel, phi = aircraft_pose(T, {"aircraft-motion": {"az_m_s2": az, "pitch_rate_deg_s": rate}})
    r0 = np.array(STORE_RELEASE_CG_M)
    S = r0 + np.stack([sim.x_m[0] - U * T, sim.z_m[0]], -1)                 # store c.g., formation frame
    c, s = np.cos(phi), np.sin(phi)
    d = S - roundel
    body = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1) - r0
    pivot = np.array(AIRCRAFT_CG_M) - r0
    x, z, th = am.measure(T, T[None, :], sim.x_m, sim.z_m, sim.theta_deg, np.array([[az, rate, *pivot]]), U)
    np.testing.assert_allclose(x[0] - U * T, body[:, 0], atol=1e-12)
    np.testing.assert_allclose(z[0], body[:, 1], atol=1e-12)
    # and the pivot matters: about the release point instead, the error is over 10 mm
    x0, z0, _ = am.measure(T, T[None, :], sim.x_m, sim.z_m, sim.theta_deg, np.array([[az, rate, 0, 0]]), U)
    assert np.max(np.hypot(x0[0] - U * T - body[:, 0], z0[0] - body[:, 1])) > 0.010


def test_interference_decays_with_the_separation_from_release(cat):
    dcl0, dcm0, L = 0.3, 0.01, 0.8
    it = cat["interference"]
    s = _sim(it.terms(np.array([[dcl0, dcm0, L]])))
    # The separation computed here from the trajectory, independently of AeroInput.
    sep = np.hypot(s.x_m - U * T, s.z_m)[0]
    f = np.exp(-sep / L)
    np.testing.assert_allclose(s.CL[0] - SEED_TRUTH.cl_of(s.alpha_deg, s.alpha_dot)[0], dcl0 * f, atol=1e-10)
    np.testing.assert_allclose(s.CM[0] - SEED_TRUTH.cm_of(s.alpha_deg, s.alpha_dot)[0], dcm0 * f, atol=1e-10)
    assert f[0] == 1.0 and f[-1] < 0.2         # fades as the store falls ~2 m away
    base = _sim()
    assert abs(s.z_m[0, -1] - base.z_m[0, -1]) > 0.05  # and it moves the trajectory measurably


def test_apparent_mass_alpha_ddot_approximates_the_trajectory_s(cat):
    # The term's alpha-double-dot is -q_dot of the reference moment (gamma_ddot
    # neglected, 5-10 % here); compare with the numerical derivative of the
    # simulated alpha-dot on a fine grid (differentiation error << 1 %).
    am = cat["apparent-mass"]
    t = np.linspace(0.0, 0.6, 601)
    s = _sim(t=t)

    class _S:
        alpha_deg, alpha_dot, V = s.alpha_deg[0], s.alpha_dot[0], np.hypot(s.u_m_s[0], s.w_m_s[0])
    approx = am.alpha_ddot(_S)
    numeric = np.gradient(s.alpha_dot[0], t)
    inner = slice(5, -5)
    err = np.sqrt(np.mean((approx - numeric)[inner] ** 2)) / np.sqrt(np.mean(numeric[inner] ** 2))
    assert err < 0.15
    # and the term adds CL_addot, CM_addot times it
    p = np.array([[0.01, 0.002]])
    s2 = _sim(am.terms(p), t=T)

    class _S2:
        alpha_deg, alpha_dot, V = s2.alpha_deg[0], s2.alpha_dot[0], np.hypot(s2.u_m_s[0], s2.w_m_s[0])
    add = am.alpha_ddot(_S2)
    np.testing.assert_allclose(s2.CM[0] - SEED_TRUTH.cm_of(s2.alpha_deg, s2.alpha_dot)[0], 0.002 * add, atol=1e-10)
    np.testing.assert_allclose(s2.CL[0] - SEED_TRUTH.cl_of(s2.alpha_deg, s2.alpha_dot)[0], 0.01 * add, atol=1e-10)


@pytest.mark.parametrize("name", ["pull-up", "push-over"])
def test_a_steady_manoeuvre_through_the_effect_hooks_is_the_scenarios_flight(cat, name):
    # tests/helpers/diagnose_scenarios.py flies the manoeuvre its own way (complex numbers: the aircraft's c.g. on
    # a circle at U, the film in its turning axes, the store released as a point of the turning body);
    # the effect's initial state and measurement, through the same integrator, must give the same film.
    from tests.helpers.diagnose_scenarios import CONFIG, make_scenario
    from dropfilm.dynamics import simulate as sim_
    sc = make_scenario(name, 0, thetas_deg=(2.25,), sigma_pos_m=0.0, sigma_theta_deg=0.0)
    d, truth = sc.drops[0], sc.truth
    am = catalog(CFG, manoeuvre=True)["aircraft-motion"]
    assert am.param_names[4:] == ("manoeuvre_deg_s", "ax_m_s2") and "manoeuvre_deg_s" in am.key_params
    p = np.array([[0.0, 0.0, truth["pivot_x_m"], truth["pivot_z_m"], truth["manoeuvre_deg_s"], 0.0]])
    y0 = am.initial(np.array([[0.0, 0.0, U, 0.0, np.radians(2.25), 0.0]]), p)
    s = sim_(CONFIG.store, CONFIG.flight, [SEED_TRUTH], y0, d.t_s)
    x, z, th = am.measure(d.t_s, d.t_s[None, :], s.x_m, s.z_m, s.theta_deg, p, U)
    np.testing.assert_allclose(x[0] - x[0, 0], d.x_m, atol=1e-9)
    np.testing.assert_allclose(z[0] - z[0, 0], d.z_m, atol=1e-9)
    np.testing.assert_allclose(th[0], d.theta_deg, atol=1e-9)
    # and the manoeuvre is far above the reader's noise: 2 deg/s moves the store by centimetres in the film
    flat = am.measure(d.t_s, d.t_s[None, :], s.x_m, s.z_m, s.theta_deg, p * [[1, 1, 1, 1, 0, 1]], U)
    assert np.max(np.abs(flat[1][0] - z[0])) > 0.02


def test_the_renderers_pull_up_is_the_effects_manoeuvre(cat):
    # synth (written independently) flies the pull-up as a rigid aircraft whose c.g. follows a circle at U,
    # and releases the store as a point of it; what a perfect reader then measures, reduced to the release
    # c.g. as dropfilm.reduce does, and the store's state at release must be the effect's.
    import synth
    from synth.physics import (AIRCRAFT_CG_M, STORE_RELEASE_CG_M, aircraft_pose, effect_params, film_config,
                               simulate_truth)
    sc = synth.load_scenario("pull-up")
    cfg = film_config(sc)
    effects = effect_params(sc)
    om = effects["aircraft-motion"]["manoeuvre_deg_s"]
    assert om == -2.0
    s = simulate_truth(sc, cfg, T, effects)
    r0 = np.array(STORE_RELEASE_CG_M)
    pivot = np.array(AIRCRAFT_CG_M) - r0
    p = np.array([[0.0, 0.0, *pivot, om, 0.0]])
    am = catalog(CFG, manoeuvre=True)["aircraft-motion"]
    y0 = am.initial(np.array([[0.0, 0.0, U, 0.0, np.radians(2.25), 0.0]]), p)
    np.testing.assert_allclose([s.u_m_s[0], s.w_m_s[0], s.q_rad_s[0]], y0[0, [2, 3, 5]], atol=1e-12)
    roundel, phi = aircraft_pose(T, effects, U)
    S = r0 + np.stack([s.x_m - U * T, s.z_m], -1)
    c, sn = np.cos(phi), np.sin(phi)
    d = S - roundel
    body = np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], -1) - r0
    x, z, th = am.measure(T, T[None, :], s.x_m[None], s.z_m[None], s.theta_deg[None], p, U)
    np.testing.assert_allclose(x[0] - U * T, body[:, 0], atol=1e-9)
    np.testing.assert_allclose(z[0], body[:, 1], atol=1e-9)
    np.testing.assert_allclose(th[0], s.theta_deg - np.degrees(phi), atol=1e-12)
