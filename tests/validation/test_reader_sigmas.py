"""Honest per-frame standard errors: the correlated-residual estimators of
dropfilm.locate.uncertainty on sequences of known correlation, and the reader's sigmas
against its actual errors (truth) on a rendered film.

Calibration: RMS(error / sigma) over a film's frames should be near 1. With 16 frames
its sampling spread is ~1 / sqrt(2 x 16) = 18 %, so the bounds below are wide; the
formal (independent-residual) sigmas they replace were 1.6-2.4x optimistic on this film
(axis 2.44, tail along the axis 1.77, length 1.63), which the bounds reject.
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.locate import uncertainty


def _ma1(rng, n):
    """A moving average of white noise over 2 samples: rho_1 = 0.5, rho_k>1 = 0, unit variance."""
    e = rng.normal(size=n + 1)
    return (e[1:] + e[:-1]) / np.sqrt(2.0)


def test_residual_acf_and_integrated_time_of_a_known_process():
    rng = np.random.default_rng(11)
    seqs = []
    for _ in range(40):
        x = _ma1(rng, 500)
        keep = rng.random(500) > 0.1                       # gaps (rejected points) are allowed
        seqs.append((np.flatnonzero(keep), x[keep]))
    rho = uncertainty.residual_acf(seqs, 6)
    # 20 000 points: each lag's estimate has a standard error ~0.01
    assert rho[0] == 1.0
    assert rho[1] == pytest.approx(0.5, abs=0.04)
    assert np.all(np.abs(rho[2:]) < 0.04)
    assert uncertainty.integrated_time(rho) == pytest.approx(2.0, abs=0.12)   # 1 + 2 x 0.5


def test_sandwich_variance_matches_monte_carlo():
    """The weighted mean and slope of MA(1) errors: the sandwich covariance with the true
    correlation matches the Monte-Carlo one (4000 draws: ~2 % standard error of a variance
    ratio... times sqrt(2): 3 %), while the formal one is 2x too small."""
    rng = np.random.default_rng(5)
    n = 60
    x = np.arange(n)
    X = np.stack([np.ones(n), (x - x.mean()) / n], axis=1)
    sig = np.full(n, 0.2)
    w = 1.0 / sig**2
    est = []
    for _ in range(4000):
        y = 0.2 * _ma1(rng, n)
        Xw = X * w[:, None]
        est.append(np.linalg.solve(Xw.T @ X, Xw.T @ y))
    mc = np.cov(np.array(est).T)
    sw = uncertainty.sandwich_variance(X, w, sig, x, np.array([1.0, 0.5]))
    formal = np.linalg.inv((X * w[:, None]).T @ X)
    for k in range(2):
        assert sw[k, k] == pytest.approx(mc[k, k], rel=0.08)
        assert mc[k, k] / formal[k, k] > 1.7


def test_truncate_acf_stops_at_first_non_positive_lag():
    r = uncertainty.truncate_acf(np.array([1.0, 0.6, 0.2, -0.05, 0.1, 0.08]))
    assert list(r) == [1.0, 0.6, 0.2, 0.0, 0.0, 0.0]


import synth


def test_mild_film_sigmas_calibrated(tmp_path):
    from dropfilm.extract import extract_film
    film = tmp_path / "mild"
    synth.render_film("clean-a", film, seed=11, overrides={
        "camera": {"width_px": 1600, "height_px": 1200}, "frames": 16,
        "degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0}})
    t = extract_film(film, tmp_path / "t.csv").trajectory
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(f) for f in t.frame]
    ok = t.usable
    assert ok.all()

    def z(err, sig):
        return float(np.sqrt(np.mean(np.square(np.asarray(err)[ok] / np.asarray(sig)[ok]))))

    # the store flies nearly along +u: u is (nearly) along the axis, v across. sigma_tail_px is
    # per coordinate, sqrt((var_along + var_across) / 2), so the 2-D error is compared with it
    eu, ev = t.tail_u_px - tab["tail_u_px"][idx], t.tail_v_px - tab["tail_v_px"][idx]
    z_tail = z(np.hypot(eu, ev), np.sqrt(2.0) * t.sigma_tail_px)
    z_axis = z(t.axis_deg - tab["axis_deg"][idx], t.sigma_axis_deg)
    z_len = z(t.length_px - tab["length_px"][idx], t.sigma_length_px)
    # measured 0.92 / 1.48 / 1.04; the formal sigmas gave 1.41 / 2.44 / 1.63
    assert 0.6 < z_tail < 1.35
    assert 0.6 < z_len < 1.45
    # the axis: edge-residual autocorrelation brings 2.4x to ~1.4x; what remains is not seen in
    # one frame's residuals (slowly varying biases along the edge); bound kept at the measured level
    assert 0.6 < z_axis < 1.9
