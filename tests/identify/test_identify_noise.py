"""output_error's optional starting noise (``noise=``) and fixed noise (``refine_noise=False``)."""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.identify import output_error
from dropfilm.identify.known_truth import make_drops
from dropfilm.identify.result import CHANNELS

GOOD = dict(sigma_position_m=1e-3, sigma_angle_deg=0.05)


@pytest.fixture(scope="module")
def first():
    td = make_drops(seed=4, **GOOD)
    return td, output_error(td.drops, quiet=True)


def test_refit_from_its_own_noise_takes_one_pass_and_agrees(first):
    """Started from a converged fit and its noise, the refinement stops after one
    minimisation, and the estimate stays within 0.25 standard errors: the first fit's
    last minimisation used the noise of the pass before, which the loop accepts within
    20 % of the final one, so the two fits weight a channel differently by up to
    1.2^2 - 1 = 44 %; a relative weight change e moves an estimate by about e/2 of
    its standard error at most (0.12 here, seed 4)."""
    td, fit = first
    again = output_error(td.drops, start=fit, noise=fit, quiet=True)
    assert again.info["noise_passes"] == 1
    z = np.abs(again.estimate - fit.estimate) / fit.std
    assert np.max(z[np.isfinite(z)]) < 0.25
    for film in fit.noise:
        for c in CHANNELS:
            assert again.noise[film][c] == pytest.approx(fit.noise[film][c], rel=0.2)


def test_fixed_noise_is_kept_and_scales_the_errors(first):
    """refine_noise=False keeps the given noise; the Cramer-Rao errors scale with it
    (the estimate does not change when every sigma is scaled by the same factor)."""
    td, fit = first
    true = {d.name: {"x_m": 1e-3, "z_m": 1e-3, "theta_deg": 0.05} for d in td.drops}
    a = output_error(td.drops, start=fit, noise=true, refine_noise=False, quiet=True)
    double = {n: {c: 2 * v for c, v in ch.items()} for n, ch in true.items()}
    b = output_error(td.drops, start=fit, noise=double, refine_noise=False, quiet=True)
    assert a.info["noise_passes"] == 1 and b.info["noise_passes"] == 1
    for n in true:
        for c in CHANNELS:
            assert a.noise[n][c] == pytest.approx(true[n][c], rel=1e-12)
    np.testing.assert_allclose(b.estimate, a.estimate, rtol=0, atol=0.05 * np.max(a.std))
    free = a.std > 0
    np.testing.assert_allclose(b.std[free], 2 * a.std[free], rtol=1e-3)
    # with the true noise the chi^2 per degree of freedom is near 1 (N ~ 340, sd ~ 0.08)
    assert 0.7 < a.info["chi2_per_dof"] < 1.3


def test_bad_noise_is_refused(first):
    td, fit = first
    with pytest.raises(ValueError, match="unknown films"):
        output_error(td.drops, noise={"nosuch": {"x_m": 1e-3, "z_m": 1e-3, "theta_deg": 0.05}})
    with pytest.raises(ValueError, match="positive"):
        output_error(td.drops, noise={td.drops[0].name: {"x_m": 0.0, "z_m": 1e-3, "theta_deg": 0.05}})
