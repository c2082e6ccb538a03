"""Known-truth identification: drops simulated with SEED_TRUTH (C_L Eq. 13, C_M Eq. 12b), full tank.

Three drops released at theta0 = 1.8, 2.25, 2.75 deg, 40/38/36 frames at 64 fps, u = U, w = q = 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pytest

from dropfilm.aero import COEFF_NAMES, SEED_TRUTH, PolynomialAero
from dropfilm.dynamics import simulate
from dropfilm.effects import Effect
from dropfilm.identify import Drop, equation_error, output_error
from dropfilm.identify.equation import _regress
from dropfilm.identify.output import _Model
from dropfilm.identify.known_truth import CONFIG, coefficient_function_errors, make_drops

GOOD = dict(sigma_position_m=1e-3, sigma_angle_deg=0.05)
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def oe_runs():
    runs = []
    for seed in SEEDS:
        td = make_drops(seed=seed, **GOOD)
        runs.append((td, output_error(td.drops)))
    return runs


def test_output_error_within_1p5_cramer_rao(oe_runs):
    """C_L and C_M errors at the visited (alpha, alpha-dot) against the bound the tool reports.

    The error function at the visited points is Gaussian with the Cramer-Rao covariance if
    the estimator is efficient, so mean(err^2)/mean(bound^2) ~ 1 with a chi-square spread.
    One seed's ratio exceeds 1.5 with ~10 % probability (few effective degrees of freedom),
    so the test pools 3 seeds (P(ratio > 1.5) ~ 3 %) and requires the pooled RMS ratio <= 1.5.
    """
    e = [coefficient_function_errors(r, td) for td, r in oe_runs]
    for f in ("cl", "cm"):
        err = np.sqrt(np.mean([x[f + "_rms"] ** 2 for x in e]))
        bound = np.sqrt(np.mean([x[f + "_bound"] ** 2 for x in e]))
        assert err <= 1.5 * bound, (f, err, bound)
        # the bound is not vacuous: C_L and C_M over the visited points vary by more. For a
        # 200 kg store lift barely moves the trajectory, so the C_L bound is ~0.3 of C_L's
        # spread; pitch responds strongly, so the C_M bound is a few per cent of C_M's.
        a = np.concatenate([s.alpha_deg for s in oe_runs[0][0].truth])
        q = np.concatenate([s.alpha_dot for s in oe_runs[0][0].truth])
        spread = np.std(SEED_TRUTH.cl_of(a, q) if f == "cl" else SEED_TRUTH.cm_of(a, q))
        assert bound < (0.5 if f == "cl" else 0.1) * spread, (f, bound, spread)


def test_resimulation_within_half_a_percent_of_travel(oe_runs):
    """The re-simulated drops against the measurements (the paper: 2 %).

    z travels ~2 m, so 1 mm noise is 0.05 %. theta ranges 21-23 deg in drops 1 and 3
    (0.05 deg noise: 0.25 %); drop 2 hardly pitches (1.3 deg), where any fit is at 4 %
    of its range from noise alone, so it is judged in degrees. x relative to the aircraft
    moves only 1-6 mm (no drag), of the order of the noise: judged against the noise.
    """
    for td, r in oe_runs:
        for k, check in enumerate(r.resim):
            pct = check.percent_of_travel()
            assert pct["z_m"]["rms"] < 0.5
            if check.travel["theta_deg"] > 10:
                assert pct["theta_deg"]["rms"] < 0.5
            assert check.rms["theta_deg"] < 1.25 * 0.05
            assert check.rms["x_m"] < 1.25e-3 and check.rms["z_m"] < 1.25e-3
            # and the model's trajectory is closer to the truth than the noise
            truth = td.truth[k]
            assert np.sqrt(np.mean((check.simulated["z_m"] - truth.z_m) ** 2)) < 0.5e-3
            assert np.sqrt(np.mean((check.simulated["theta_deg"] - truth.theta_deg) ** 2)) < 0.025


def test_output_error_result_record(oe_runs):
    td, r = oe_runs[0]
    assert r.param_names[:13] == COEFF_NAMES
    assert r.param_names[13:16] == ("x0_m@drop1", "z0_m@drop1", "theta0_deg@drop1")
    n = len(r.param_names)
    assert r.covariance.shape == (n, n) and np.allclose(r.covariance, r.covariance.T)
    assert np.all(np.linalg.eigvalsh(r.covariance) > -1e-12)
    # release attitude recovered within 4 sigma of its bound
    for k, init in enumerate(td.initial):
        st = r.initial_states[f"drop{k + 1}"]
        assert abs(st["theta0_deg"] - init.theta_deg) < 4 * st["theta0_deg_std"]
    # the noise estimated from the residuals is the noise put in: from ~40 residuals per
    # drop and channel a standard deviation is known to ~11 %, so +-33 % is 3 sigma
    for chan, sig in (("x_m", 1e-3), ("z_m", 1e-3), ("theta_deg", 0.05)):
        for d in r.noise.values():
            assert 0.67 * sig < d[chan] < 1.33 * sig
    d = r.to_dict()
    assert set(d["cramer_rao"]) == set(r.param_names) and "std_errors_coloured" in d


def test_output_error_beats_equation_error_at_good_measurement(oe_runs):
    for td, r in oe_runs[:2]:
        ee = equation_error(td.drops, resimulate=False)
        e_oe, e_ee = coefficient_function_errors(r, td), coefficient_function_errors(ee, td)
        assert e_oe["cl_rms"] < e_ee["cl_rms"] and e_oe["cm_rms"] < e_ee["cm_rms"]


def test_fix_holds_a_coefficient():
    td = make_drops(seed=5, frames=(24, 24, 24), **GOOD)
    r = output_error(td.drops, fix={"CL0": 0.044})
    assert r.value("CL0") == 0.044 and r.std_errors["CL0"] == 0.0 and not r.free[0]
    with pytest.raises(ValueError):
        output_error(td.drops, fix={"CL9": 1.0})


# ---------------------------------------------------------------- effects hook
@dataclass(frozen=True)
class _Drag(Effect):
    def terms(self, p):
        cd0 = p[:, 0]
        return [lambda s: (0.0, cd0, 0.0)]


@dataclass(frozen=True)
class _Eject(Effect):
    def initial(self, y0, p):
        y = np.array(y0, float)
        y[:, 3] = y[:, 3] + p[:, 0]
        return y


DRAG = _Drag(id="drag", name="drag", explanation="axial force", param_names=("CD0",), units=("",),
             guess=(0.1,), lower=(0.0,), upper=(5.0,), shared=True)
EJECT = _Eject(id="ejection", name="ejector", explanation="downward velocity at release",
               param_names=("w0_m_s",), units=("m/s",), guess=(0.0,), lower=(-5.0,), upper=(10.0,), shared=False)


def test_effects_are_fitted_with_bounds_and_correlations():
    """Truth with drag CD0 = 0.8 and per-drop ejection velocities; the fit recovers them."""
    rng = np.random.default_rng(9)
    w0 = (1.5, 0.0, 2.5)
    drops, truth_cd = [], 0.8
    for k, (th0, n) in enumerate(zip((1.8, 2.25, 2.75), (30, 30, 30))):
        t = np.arange(n) / 64.0
        y0 = np.array([0.0, 0.0, 110.0, w0[k], np.radians(th0), 0.0])
        sim = simulate(CONFIG.store, CONFIG.flight, [SEED_TRUTH, lambda s: (0.0, truth_cd, 0.0)], y0, t)
        x = sim.x_m + rng.normal(0, 1e-3, n)
        z = sim.z_m + rng.normal(0, 1e-3, n)
        th = sim.theta_deg + rng.normal(0, 0.05, n)
        drops.append(Drop(name=f"d{k}", cfg=CONFIG, frame=np.arange(1, n + 1), t_s=t, x_m=x - x[0], z_m=z - z[0],
                          theta_deg=th))
    r = output_error(drops, effects=(DRAG, EJECT))
    names = r.param_names
    assert "drag.CD0" in names and "ejection.w0_m_s@d0" in names and "ejection.w0_m_s@d2" in names
    s = dict(zip(names, r.std))
    assert abs(r.value("drag.CD0") - truth_cd) < 4 * s["drag.CD0"] + 1e-9
    for k in range(3):
        n = f"ejection.w0_m_s@d{k}"
        assert abs(r.value(n) - w0[k]) < 4 * s[n]
    assert r.info["minimiser"] == "trf"           # bounded parameters
    c = r.correlation
    assert c.shape == (len(names), len(names)) and np.allclose(np.diag(c), 1.0)
    # w0 and z0 of the same drop are strongly correlated: the diagnosis needs to see that
    i, j = names.index("ejection.w0_m_s@d0"), names.index("z0_m@d0")
    assert abs(c[i, j]) > 0.3


# ---------------------------------------------------------------- equation-error
def test_equation_error_variants_and_collinearity(caplog):
    td = make_drops(seed=3, **GOOD)
    with caplog.at_level(logging.WARNING):
        free = equation_error(td.drops[:1], resimulate=False)
    assert any("collinear" in m and "alpha" in m for m in caplog.messages)
    assert free.collinearity["cl"]["strong"]
    fixed = equation_error(td.drops, cl0=0.044, resimulate=False)
    assert fixed.coefficients["CL0"] == 0.044 and fixed.std_errors["CL0"] == 0.0
    assert fixed.info["variant"] == "CL0 fixed"
    assert all(d["xi"] >= 2 for d in fixed.info["smoothing_degrees"].values())


def test_equation_error_noise_free_is_close():
    """With (nearly) noise-free data the smoother's bias is small: C_L, C_M within 2 % of their spread."""
    td = make_drops(seed=0, sigma_position_m=1e-7, sigma_angle_deg=1e-6)
    r = equation_error(td.drops, resimulate=False)
    e = coefficient_function_errors(r, td)
    a = np.concatenate([s.alpha_deg for s in td.truth])
    q = np.concatenate([s.alpha_dot for s in td.truth])
    assert e["cl_rms"] < 0.02 * np.std(SEED_TRUTH.cl_of(a, q))
    assert e["cm_rms"] < 0.02 * np.std(SEED_TRUTH.cm_of(a, q))


def test_coloured_residual_covariance_is_calibrated():
    """Morelli's correction against Monte Carlo: regression with AR(1) errors (phi = 0.8).

    400 replications: the empirical std of each coefficient is known to ~3.5 %. With
    40 samples per block and a correlation length of ~5 samples, the residuals'
    autocorrelation is itself biased low at long lags (residuals of a fit with a constant
    sum to zero, so their lags sum to zero), which shows most on the constant term (~0.75
    of the truth here, with the fit's white share put back; 0.73 without); the slope terms
    come within 15 %. The white formula is ~2x too small.
    """
    rng = np.random.default_rng(42)
    n, blocks = 40, 3
    X = [np.stack([np.ones(n), np.linspace(-1, 1, n) + 0.1 * b, np.linspace(-1, 1, n) ** 3], axis=1)
         for b in range(blocks)]
    betas, se_c, se_w = [], [], []
    for _ in range(400):
        ys = []
        for Xb in X:
            e = np.zeros(n)
            e[0] = rng.normal()
            for i in range(1, n):
                e[i] = 0.8 * e[i - 1] + rng.normal() * np.sqrt(1 - 0.64)
            ys.append(Xb @ np.array([1.0, 2.0, -1.0]) + e)
        b, cc, cw, _ = _regress(X, ys)
        betas.append(b)
        se_c.append(np.sqrt(np.diag(cc)))
        se_w.append(np.sqrt(np.diag(cw)))
    emp = np.std(betas, axis=0)
    ratio_c = np.mean(se_c, axis=0) / emp
    ratio_w = np.mean(se_w, axis=0) / emp
    assert np.all((ratio_c > 0.6) & (ratio_c < 1.15)), ratio_c
    assert np.all(np.abs(ratio_c[1:] - 1) < 0.2), ratio_c
    assert np.all(ratio_w < 0.6) and np.all(ratio_c > 1.3 * ratio_w), (ratio_w, ratio_c)
    # white errors: the coloured figure must be the white one's (the fit's own share of the errors put
    # back into the residuals' autocovariance; without it the constant came out at 0.77 of the truth,
    # the slopes at 0.88 and 0.94; measured with it 0.94, 0.96, 1.00, the white formula 0.96-1.01)
    betas, se_c = [], []
    for _ in range(400):
        ys = [Xb @ np.array([1.0, 2.0, -1.0]) + rng.normal(size=n) for Xb in X]
        b, cc, _, _ = _regress(X, ys)
        betas.append(b)
        se_c.append(np.sqrt(np.diag(cc)))
    ratio_white = np.mean(se_c, axis=0) / np.std(betas, axis=0)
    assert np.all(np.abs(ratio_white - 1) < 0.1), ratio_white


def test_output_error_coloured_covariance_is_calibrated_on_white_errors():
    """On white measurement errors the coloured-residual covariance (Morelli's correction) must give
    the Cramer-Rao (white) standard errors. The residuals of the fit lack the part it absorbed (the
    hat matrix's share, largest at the lags over which the sensitivities vary), and without putting
    it back the coloured figure was 0.74x the white one (median over the 13 coefficients of these
    drops; 0.87-0.89x in the coefficient functions, which made C_L's coloured ratio on rendered film
    1.53x instead of 1.36x). Measured with the share put back: 0.99x on these four seeds; over 64
    seeds in the coefficient functions 1.03x (C_L) and 1.05x (C_M)
    (benchmarks/bench_identify.py --seeds 64 --levels good --speed-runs 0)."""
    ratios = []
    for seed in range(4):
        td = make_drops(seed=seed, **GOOD)
        r = output_error(td.drops, quiet=True)
        ratios.append(np.sqrt(np.diag(r.covariance_alt)[:13] / np.diag(r.covariance)[:13]))
    med = float(np.median(ratios))
    assert 0.9 < med < 1.1, (med, np.round(ratios, 3))


def test_a_member_that_tumbles_leaves_the_batch_alone():
    """The fit integrates a drop's model and its perturbations as one batch, whose members share the
    integrator's steps and its tumble event. A member that tumbles (here C_M 100x the truth's, as a
    perturbation of a start near a cliff may) must leave the others reached and unchanged: on a
    rendered campaign (seed 64, the sky slope unshrunk beyond 2 standard errors) one such member
    had made every base model unreached, the Jacobian zero and the fit "converge" at its start
    with chi^2 1e8 per degree of freedom. The fit integrates split where a batch leaves its base
    models unreached but they fly on their own (``_Problem``)."""
    td = make_drops(seed=0)
    model = _Model(td.drops, (), np.ones(13))
    good = np.zeros(len(model.params))
    good[:13] = td.model.vector()
    for d, init in enumerate(td.initial):
        good[model._init_index(d)] = [init.x_m, init.z_m, init.theta_deg]
    bad = good.copy()
    bad[6:13] *= 100.0
    alone = model.simulate([(0, good)])[0]
    shared = model.simulate([(0, good), (0, bad), (0, good)])
    assert not np.all(np.isfinite(shared[0]["z_m"]))              # one batch: the tumble ends it for all
    batch = model.simulate([(0, good), (0, bad), (0, good)], split=True)
    assert not np.all(np.isfinite(batch[1]["z_m"]))               # the tumbling member is not reached
    for k in (0, 2):
        for c in ("x_m", "z_m", "theta_deg"):
            assert np.all(np.isfinite(batch[k][c]))
            np.testing.assert_allclose(batch[k][c], alone[c], rtol=0, atol=1e-12)
