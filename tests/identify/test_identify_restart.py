"""The output-error fit restarts where its first fit ends far from the data.

The first pass weights the channels by the smoothing residuals (the data's noise within a
factor of about 1.5). Its fit can stop in a local minimum; the noise refinement that follows
then takes the misfit for noise (the channels' sigmas grow tenfold) and keeps it, and the
identification reports a wrong model with chi^2 1 per degree of freedom.

fixtures/identify-restart holds a campaign where that happened: three drops rendered by synth
(clean-a/b/c, seed 26 of the 65-campaign study in benchmarks/bench_reader_identify.py, 800 x 600,
40 frames), read by a development revision of the reader (trajectory.csv), with the renderer's
truth (truth.csv: the visited alpha, alpha-dot; coefficients.json). From the best start by
start cost, the first fit ends at chi^2 89 per degree of freedom and C_L 0.42 off (RMS over the
visited points, 3.9x the bound of 0.11 it then reports); from the next start it ends at 1.2
and C_L within its bound. Measured after the restart: C_L's error 0.014 against a bound of 0.012.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import dropfilm.identify.output as output
from dropfilm.aero import PolynomialAero, cl_regressors
from dropfilm.identify import load_drops, output_error

ROOT = Path(__file__).resolve().parents[2] / "fixtures" / "identify-restart"
FILMS = ("clean-a-26", "clean-b-26", "clean-c-26")


def _cl_error_and_bound(ident, drops):
    truth = PolynomialAero.from_dict(json.loads((ROOT / "coefficients.json").read_text())["coefficients"])
    a, q = [], []
    for d, name in zip(drops, FILMS):
        T = np.genfromtxt(ROOT / name / "truth.csv", delimiter=",", names=True)
        sel = np.isin(T["frame"], d.frame)
        a.append(T["alpha_deg"][sel])
        q.append(T["alpha_dot_rad_s"][sel])
    a, q = np.concatenate(a), np.concatenate(q)
    err = ident.model.cl_of(a, q) - truth.cl_of(a, q)
    X = cl_regressors(a, q)
    bound = np.sqrt(np.einsum("...i,ij,...j->...", X, ident.covariance[:6, :6], X))
    return float(np.sqrt(np.mean(err**2))), float(np.sqrt(np.mean(bound**2)))


@pytest.fixture(scope="module")
def drops():
    return load_drops([ROOT / f / "trajectory.csv" for f in FILMS])


def test_single_start_is_trapped(drops, monkeypatch):
    """Without the restart the fit keeps the local minimum (so the test below can fail)."""
    monkeypatch.setattr(output, "RESTART_CHI2", np.inf)
    ident = output_error(drops, quiet=True)
    err, bound = _cl_error_and_bound(ident, drops)
    assert err > 0.1 and err > 3.0 * bound, (err, bound)


def test_restart_reaches_the_data(drops):
    ident = output_error(drops, quiet=True)
    err, bound = _cl_error_and_bound(ident, drops)
    # a fit at the data: C_L within 3 of its own standard deviations (RMS over the visited points)
    assert err < 3.0 * bound, (err, bound)
    assert ident.info["success"]
    # and the noise it settled at is the reader's, not the misfit's (theta: 7 mdeg on these films)
    assert all(n["theta_deg"] < 0.02 for n in ident.noise.values()), ident.noise
