"""Polynomial smoothing (the seed's Solution step): the degree from the data, derivatives."""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.smooth import fit_polynomial


@pytest.mark.parametrize("criterion", ["aicc", "gcv"])
def test_degree_is_chosen_from_the_data(criterion):
    # a cubic in tau with noise 1e-3 against a cubic term of size ~0.5 over the range:
    # both criteria should find degree 3 in most seeds (not a hard-coded degree)
    tau = np.linspace(0, 20, 40)
    y = 0.1 + 0.02 * tau + 1e-3 * tau**2 + 6e-5 * tau**3
    picks = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        picks.append(fit_polynomial(tau, y + rng.normal(0, 1e-3, tau.size), criterion=criterion).degree)
    assert np.mean(np.array(picks) == 3) >= 0.6, picks
    # a quadratic's data give lower degrees than a quintic's
    quint = y + 1e-7 * tau**5
    rng = np.random.default_rng(0)
    assert fit_polynomial(tau, quint + rng.normal(0, 1e-3, 40), criterion=criterion).degree >= 5


def test_derivatives_and_sigma():
    tau = np.linspace(0, 20, 40)
    y = 0.5 * 0.01 * tau**2
    rng = np.random.default_rng(1)
    s = fit_polynomial(tau, y + rng.normal(0, 1e-3, 40))
    # second derivative of a quadratic fitted to 40 points with 1e-3 noise over tau 0..20:
    # sigma(y'') ~ 1e-3 * sqrt(180) / 20^2 / sqrt(40) ~ 2e-6 (Legendre p2 variance); allow 2e-5
    mid = tau[5:-5]
    assert np.max(np.abs(s(mid, 2) - 0.01)) < 2e-5 * max(1, s.degree - 1) ** 2
    assert 0.6e-3 < s.sigma < 1.4e-3
    assert s(0.0) == pytest.approx(0.0, abs=2e-3)


def test_fixed_degree_and_tiny_samples():
    tau = np.arange(6.0)
    s = fit_polynomial(tau, tau**2, degree=2)
    assert s.degree == 2 and s.criterion == "fixed"
    np.testing.assert_allclose(s(tau, 1), 2 * tau, atol=1e-9)
    s = fit_polynomial(tau, tau**2)       # 6 samples: degree capped to keep residual dof
    assert s.degree <= 2
