"""The long edges' systematic errors that a film's many frames reveal (FilmReader.finish).

On a rendered 800 x 600 film without grain, scan noise or dust (clean-a, seed 0: blur 0.6 px,
clouds; a 210 px store), the reader's axis error is bias, not noise, and two parts of it were
measured against the renderer's truth (axis angle, mdeg RMS over the 40 frames):

* **pixel-phase bias** (:func:`dropfilm.locate.store.edge_phase_bias`): the erf edge model is not
  the exact profile of a pixel-integrated, blurred step, and each column's edge is pulled toward
  the pixel boundaries by up to 0.02 px, periodically in its subpixel phase. Where the store flies
  level the whole edge has one phase and the bias tilts the axis (41 mdeg at the frame where it
  crosses the pixel rows). Calibrated on the film's tilted frames and taken out: 13.9 -> 7.7 mdeg
  (0.55x; the rest is the clouds' and the caps').
* **the store under the pylon**: the pylon's outline hides the middle of the top edge, and the
  bottom edge was fitted only where both edges were seen, its two ends near the caps; fitted over
  all the cylinder's columns (from the film's cap shape, :func:`cylinder_span`) the first frames'
  axis error falls from 60.6 to 9.1 mdeg RMS (frames 1-8).

Tolerances: the corrected film's axis error within 0.65x the uncorrected one's (measured 0.55x),
and the first frames' within 0.3x of theirs without the cylinder's span (measured 0.15x); both
compared in the same test, from the same kept edge profiles.
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.config import load_config
from dropfilm.frames import iter_frames, list_frames, to_gray
from dropfilm.locate import store as store_mod
from dropfilm.locate.track import FilmReader

import synth


@pytest.fixture(scope="module")
def film(tmp_path_factory):
    path = tmp_path_factory.mktemp("phase") / "film"
    synth.render_film("clean-a", path, seed=0, overrides={
        "camera": {"width_px": 800, "height_px": 600}, "frames": 40,
        "degrade": {"grain_percent": 0.0, "noise_percent": 0.0, "dust_per_frame": 0, "flicker_percent": 0.0}})
    reader = FilmReader(load_config(path / "film.toml"))
    ms = [reader.measure(f.frame, f.image, f.path.name).measurement
          for f in iter_frames(list_frames(path), convert=to_gray) if f.image is not None]
    out = reader.finish(ms)
    truth = np.genfromtxt(path / "truth.csv", delimiter=",", names=True)
    return reader, ms, out, truth


def _axis_errors(reader, truth, bias, caps):
    """Each frame's axis angle (image, deg) refitted from its kept profiles, minus the truth's."""
    err = {}
    for frame, fit in reader.store_fits.items():
        new = store_mod.refit_edges(fit, reader.edge_shape, bias, caps)
        i = list(truth["frame"]).index(frame)
        err[frame] = (new.pose.phi_deg - truth["axis_deg"][i] - truth["aircraft_axis_deg"][i]) * 1e3
    return err


def test_phase_bias_calibrated(film):
    reader, _, _, _ = film
    b = reader.phase_bias
    assert b is not None
    for side in (-1, 1):
        amp = float(np.hypot(*b.coef[side][:2]))          # the first harmonic
        assert 0.01 < amp < 0.04, (side, b.coef[side])     # about 0.02 px at 0.6 px blur
        assert np.all(b.sigma[side] < 0.2 * amp)


def test_phase_bias_removed_reduces_axis_error(film):
    reader, _, out, truth = film
    caps = reader.cap_ratios()
    with_bias = _axis_errors(reader, truth, reader.phase_bias, caps)
    without = _axis_errors(reader, truth, None, caps)
    rms = lambda d: float(np.sqrt(np.mean(np.square(list(d.values())))))
    assert rms(with_bias) < 0.65 * rms(without), (rms(with_bias), rms(without))
    # and the film's output is the corrected one
    idx = [list(truth["frame"]).index(m.frame) for m in out]
    e = np.array([m.axis_deg for m in out]) - truth["axis_deg"][idx]
    assert float(np.sqrt(np.mean(e**2))) * 1e3 < 1.1 * rms(with_bias)


def test_bottom_edge_under_pylon(film):
    reader, _, _, truth = film
    caps = reader.cap_ratios()
    span = _axis_errors(reader, truth, reader.phase_bias, caps)
    both = _axis_errors(reader, truth, reader.phase_bias, None)
    first = [f for f in sorted(span) if f <= 8]
    rms = lambda d: float(np.sqrt(np.mean([d[f] ** 2 for f in first])))
    print(f"frames 1-8 axis error: {rms(span):.1f} mdeg over the cylinder's span, {rms(both):.1f} without")
    assert rms(span) < 0.3 * rms(both), (rms(span), rms(both))
