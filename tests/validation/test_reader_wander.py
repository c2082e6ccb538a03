"""The reader's slowly varying error (wander) against the renderer's truth.

A downstream diagnosis tests for missing physics against a noise floor estimated from the
trajectory's third differences, which a white error sets but a slowly wandering one passes
through: a wander well above the floor is taken for physics. On a rendered 1600 x 1200 film
without grain or scan noise the reader's error is bias, and its frame-to-frame variation is
what the scene behind the store does to it: drifting clouds behind the caps (a sky gradient
along the cap lines moved the vertices by up to 0.1 px, wandering with the clouds) and the
cap errors entering the c.g. through the per-frame length (d-hat) and the scale (the first
frame's length alone). Measured on this film (clean-b, seed 0, clouds, no grain; 1 px = 7.1 mm):

    5-frame-smoothed x_m error, RMS about its mean:   old reader 0.305 mm, now 0.070 mm
    5-frame-smoothed length error, RMS about its mean: old 0.053 px, now 0.013 px
    (the same film without clouds: 0.016 mm, 0.0035 px)

Tolerances: x_m 0.10 mm, the lowest third-difference noise floor of the x_m error on the
same scene with the campaign's 1 % grain (0.10-0.20 mm over the rendered 1600 x 1200 films):
a wander below the floor cannot pass for physics. The length enters the c.g. by d / l = 0.605
of its error, so its slow part is held to the same 0.10 mm: 0.10 / (0.605 x 7.14) = 0.023 px.
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.extract import extract_film

import synth

PX_PER_M = 140.0
X_WANDER_TOL_M = 0.10e-3
LENGTH_WANDER_TOL_PX = X_WANDER_TOL_M * PX_PER_M / (1.815 / 3.0)   # 0.023 px


def _slow(e: np.ndarray, k: int = 5) -> float:
    """RMS about its mean of the k-frame centred moving average of an error series."""
    e = np.asarray(e, float)
    ma = np.convolve(e, np.ones(k) / k, mode="valid")
    return float(np.std(ma))


@pytest.fixture(scope="module")
def cloudy_film(tmp_path_factory):
    film = tmp_path_factory.mktemp("wander") / "film"
    synth.render_film("clean-b", film, seed=0, overrides={
        "frames": 40, "camera": {"width_px": 1600, "height_px": 1200},
        "degrade": {"grain_percent": 0.0, "noise_percent": 0.0, "dust_per_frame": 0}})
    out = film.parent / "trajectory.csv"
    extract_film(film, out)
    got = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    truth = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(truth["frame"]).index(f) for f in got["frame"]]
    return got, {k: truth[k][idx] for k in truth.dtype.names}


def test_all_frames_read(cloudy_film):
    got, truth = cloudy_film
    assert len(got) == 40
    assert np.all(got["usable"] == 1)


def test_x_error_does_not_wander(cloudy_film):
    got, truth = cloudy_film
    err = got["x_m"] - (truth["x_m"] - truth["x_m"][0])
    assert np.all(np.isfinite(err))
    slow = _slow(err)
    assert slow < X_WANDER_TOL_M, f"x_m error's slow part {slow * 1e3:.3f} mm"


def test_length_error_does_not_wander(cloudy_film):
    got, truth = cloudy_film
    slow = _slow(got["length_px"] - truth["length_px"])
    assert slow < LENGTH_WANDER_TOL_PX, f"length error's slow part {slow:.4f} px"
