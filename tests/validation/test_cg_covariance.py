"""The c.g.'s per-frame error covariance (reduce.cg_covariance) and the identification that uses it.

The reader resolves the tail's error along and across the store's axis and gives the
across part's correlation with the axis angle (the long edges' line pivots about its
centroid, not about the tail), and the fuselage reference's angle error. The reduction
propagates these through Eq. 1 to the c.g. (sigma_x_m, sigma_z_m and the correlations
corr_x_z, corr_x_theta, corr_z_theta). Checked here against Monte Carlo through
:func:`dropfilm.reduce.reduce` itself, and the correlated output-error fit against
synthetic drops with correlated channel errors.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dropfilm.config import Film, FilmConfig
from dropfilm.identify import output_error
from dropfilm.identify.known_truth import CONFIG, coefficient_function_errors, make_drops
from dropfilm.reduce import reduce
from dropfilm.trajectory import FrameMeasurement


def _frames(direction: str, n: int = 6):
    """Nominal measurements of a store falling away below the roundel, pitching, seen with roll."""
    sgn = 1.0 if direction == "right" else -1.0
    out = []
    for k in range(n):
        psi = 1.5 + (0.0 if sgn > 0 else 180.0)
        theta = 2.0 + 0.8 * k
        phi = psi + sgn * theta                       # the store axis's image angle
        out.append(dict(frame=k + 1, roundel_u_px=800.0, roundel_v_px=300.0, roundel_diam_px=40.0,
                        aircraft_axis_deg=psi, tail_u_px=800.0 - sgn * 140.0, tail_v_px=360.0 + 12.0 * k * k,
                        axis_deg=theta, length_px=200.0, phi=phi,
                        sigma_roundel_px=0.004, sigma_tail_px=0.02, sigma_length_px=0.03, quality=1.0,
                        sigma_tail_along_px=0.03, sigma_tail_across_px=0.012, corr_tail_axis=-0.8,
                        s_phi_deg=0.01, sigma_aircraft_axis_deg=0.004))
    return out


def _measure(nominal, rng):
    """One draw of the reader's errors, as cg_covariance models them."""
    ms = []
    for f in nominal:
        e = np.array([np.cos(np.radians(f["phi"])), np.sin(np.radians(f["phi"]))])
        n = np.array([-e[1], e[0]])                  # StorePose's across-axis direction
        s_phi = np.radians(f["s_phi_deg"])
        d_phi = rng.normal(0.0, s_phi)
        rho = f["corr_tail_axis"]
        d_across = rho * f["sigma_tail_across_px"] * d_phi / s_phi \
            + rng.normal(0.0, f["sigma_tail_across_px"] * np.sqrt(1 - rho**2))
        d_along = rng.normal(0.0, f["sigma_tail_along_px"])
        d_psi = rng.normal(0.0, f["sigma_aircraft_axis_deg"])
        tail = np.array([f["tail_u_px"], f["tail_v_px"]]) + d_along * e + d_across * n
        sgn = 1.0 if abs(f["aircraft_axis_deg"]) < 90 else -1.0
        ms.append(FrameMeasurement(
            frame=f["frame"], roundel_u_px=f["roundel_u_px"] + rng.normal(0, f["sigma_roundel_px"]),
            roundel_v_px=f["roundel_v_px"] + rng.normal(0, f["sigma_roundel_px"]), roundel_diam_px=f["roundel_diam_px"],
            aircraft_axis_deg=f["aircraft_axis_deg"] + d_psi, tail_u_px=float(tail[0]), tail_v_px=float(tail[1]),
            axis_deg=f["axis_deg"] + sgn * (np.degrees(d_phi) - d_psi), length_px=f["length_px"],
            sigma_roundel_px=f["sigma_roundel_px"], sigma_tail_px=f["sigma_tail_px"],
            sigma_axis_deg=float(np.hypot(f["s_phi_deg"], f["sigma_aircraft_axis_deg"])),
            sigma_length_px=f["sigma_length_px"], quality=1.0, sigma_tail_along_px=f["sigma_tail_along_px"],
            sigma_tail_across_px=f["sigma_tail_across_px"], corr_tail_axis=rho,
            sigma_aircraft_axis_deg=f["sigma_aircraft_axis_deg"]))
    return ms


@pytest.mark.parametrize("direction", ["right", "left"])
def test_cg_covariance_matches_monte_carlo(direction):
    cfg = dataclasses.replace(CONFIG, film=dataclasses.replace(CONFIG.film, flight_direction=direction))
    nominal = _frames(direction)
    rng = np.random.default_rng(20261213)
    # the zoom and the length are held (the roundel's diameter and the length are not perturbed), so
    # the draws differ only in what cg_covariance propagates
    draws = [reduce(_measure(nominal, rng), cfg) for _ in range(3000)]
    ref = reduce(_measure(nominal, np.random.default_rng(1)), cfg)
    # x_m and z_m are referred to the first frame (Eq. 2), whose error is in every frame's: frame k's
    # x, z (and theta minus frame 1's) carry the sum of the two frames' covariances
    X = np.array([[t.x_m, t.z_m, t.theta_deg] for t in draws])            # (draws, 3, frames)
    first = np.array([[t.x_m[0], t.z_m[0]] for t in draws])
    assert np.allclose(first, 0.0)
    for k in range(1, len(nominal)):
        d = np.stack([X[:, 0, k], X[:, 1, k], X[:, 2, k] - X[:, 2, 0]], axis=1)
        emp = np.cov(d.T)
        sx, sz, sth = ref.sigma_x_m, ref.sigma_z_m, np.radians(ref.sigma_theta_deg)
        C = []
        for i in (0, k):
            s = np.array([sx[i], sz[i], sth[i]])
            P = np.array([[1, ref.corr_x_z[i], ref.corr_x_theta[i]], [ref.corr_x_z[i], 1, ref.corr_z_theta[i]],
                          [ref.corr_x_theta[i], ref.corr_z_theta[i], 1]])
            C.append(P * np.outer(s, s))
        pred = C[0] + C[1]
        pred[:, 2] *= np.degrees(1.0)
        pred[2, :] *= np.degrees(1.0)
        # 3000 draws: standard deviations to ~2.6 %, correlations to ~0.02
        sd_e, sd_p = np.sqrt(np.diag(emp)), np.sqrt(np.diag(pred))
        assert sd_e == pytest.approx(sd_p, rel=0.08), (k, sd_e, sd_p)
        corr_e = emp / np.outer(sd_e, sd_e)
        corr_p = pred / np.outer(sd_p, sd_p)
        assert np.abs(corr_e - corr_p).max() < 0.06, (k, corr_e, corr_p)
    # the reader's correlation matters: z and theta are strongly tied through the axis at d-hat
    assert np.all(np.abs(ref.corr_z_theta) > 0.5)


def test_without_resolved_tail_errors_the_old_sigmas_and_no_correlation():
    """Another reader's measurements (no along/across split): sigmas as before, correlations NaN."""
    nominal = _frames("right")
    ms = [dataclasses.replace(m, sigma_tail_along_px=float("nan"), sigma_tail_across_px=float("nan"),
                              corr_tail_axis=float("nan"), sigma_aircraft_axis_deg=float("nan"))
          for m in _measure(nominal, np.random.default_rng(3))]
    t = reduce(ms, CONFIG)
    assert np.all(np.isnan(t.corr_z_theta)) and np.all(np.isfinite(t.sigma_z_m))
    th = np.radians(t.axis_deg)
    dhat = CONFIG.store.cg_from_tail_m * t.length_px / CONFIG.store.length_m
    expect = t.scale_m_per_px * np.sqrt(0.004**2 + 0.02**2 + (dhat * np.cos(th) * np.radians(t.sigma_axis_deg)) ** 2)
    assert t.sigma_z_m == pytest.approx(expect, rel=1e-3)


def _correlated_drops(seed: int, rho_zt: float = 0.8, rho_xt: float = -0.3):
    """known_truth's drops with each frame's x, z, theta errors correlated (and the reader's corr)."""
    td = make_drops(seed=seed, sigma_position_m=1e-9, sigma_angle_deg=1e-9)
    rng = np.random.default_rng(seed)
    P = np.array([[1.0, 0.0, rho_xt], [0.0, 1.0, rho_zt], [rho_xt, rho_zt, 1.0]])
    L = np.linalg.cholesky(P)
    sig = np.array([3e-4, 3e-4, 0.01])
    drops = []
    for d in td.drops:
        n = len(d)
        e = (L @ rng.standard_normal((3, n))) * sig[:, None]
        drops.append(dataclasses.replace(d, x_m=d.x_m + e[0], z_m=d.z_m + e[1], theta_deg=d.theta_deg + e[2],
                                         sigma_x_m=np.full(n, sig[0]), sigma_z_m=np.full(n, sig[1]),
                                         sigma_theta_deg=np.full(n, sig[2]),
                                         corr=np.tile([P[0, 1], P[0, 2], P[1, 2]], (n, 1))))
    return dataclasses.replace(td, drops=drops)


def test_correlated_fit_is_the_efficient_one_and_its_bound_holds():
    """Errors correlated as the reader's (z-theta +0.8): the fit that whitens them is the maximum-
    likelihood one, so its coefficient errors are smaller than the fit's that takes the channels as
    independent, and its bound (the Cramer-Rao bound for correlated errors) matches its errors.
    Measured over these 16 seeds: C_M error 0.81x the independent fit's, C_L 0.92x; err / bound
    C_L 1.00, C_M 0.92 (the independent fit's: 1.17, 0.91)."""
    r = {"corr": [], "indep": []}
    for seed in range(16):
        td = _correlated_drops(seed)
        r["corr"].append(coefficient_function_errors(output_error(td.drops, quiet=True, correlated=True), td))
        r["indep"].append(coefficient_function_errors(output_error(td.drops, quiet=True), td))
    pool = lambda rs, k: float(np.sqrt(np.mean([x[k] ** 2 for x in rs])))  # noqa: E731
    assert pool(r["corr"], "cm_rms") < 0.9 * pool(r["indep"], "cm_rms")
    assert pool(r["corr"], "cl_rms") < pool(r["indep"], "cl_rms")
    for c in ("cl", "cm"):
        # 16 seeds x 3 drops: a pooled ratio scatters by ~15 %
        assert 0.7 < pool(r["corr"], c + "_rms") / pool(r["corr"], c + "_bound") < 1.4
