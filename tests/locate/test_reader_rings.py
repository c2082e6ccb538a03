"""The roundel's diameter over a film: the rings' ratios must give one diameter (FilmReader).

From the second frame on the roundel is tracked and its diameter estimated from every ring
(radius / ratio, weighted by precision), the ratios being those measured on the first frame.
On this film (synth clean-a, 800 x 600, seed 9000: a 42 px roundel, the inner ring 7 px in
radius) the first frame's inner rings were fitted 0.3 and 0.9 px inside their edges, from a
start that the blurred radial profile had put there; the ratios made every later frame's
diameter 1.7 % large (42.72 px against 42.00), the zoom ratio with it, and the length gate
rejected 39 of the 40 frames. The reader now checks, on the first tracked frame, that the
rings agree on the diameter (chi-square per dof within 25) and otherwise takes the outer ring's
alone for the whole film (one estimator for the whole film: the zoom ratio compares frames).

Tolerance: the diameter within 0.05 px RMS of the truth (the outer ring's precision here is
about 0.01 px; 0.05 px is 1.2e-3 of the diameter, a quarter of the length gate's half-width).
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.extract import extract_film

import synth


def test_inconsistent_ring_ratios_do_not_gate_the_film(tmp_path):
    film = tmp_path / "film"
    synth.render_film("clean-a", film, seed=9000, overrides={"camera": {"width_px": 800, "height_px": 600},
                                                             "frames": 40})
    s = extract_film(film, tmp_path / "t.csv")
    got = np.genfromtxt(tmp_path / "t.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    truth = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    assert int(np.sum(got["usable"])) == 40, s
    err = got["roundel_diam_px"] - truth["roundel_diam_px"]
    assert float(np.sqrt(np.mean(err**2))) < 0.05
