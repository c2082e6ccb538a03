"""Roundel templates: the ring model (default), a user's template file, and one cut from the first frame.

On the bundled fixture films (640 x 480, roundel 33.6 px across) with the renderer's truth.
A template cut from frame 1 must find the roundel in a later frame on its own (the
search's integer-pixel location at a reduction of 2-4, so within ~2 px and one scale
step, 10 %), and refined it must agree with the truth as the model's search does
(the refinement, not the template, sets the precision: 0.05 px is the issue's target).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dropfilm.config import load_config
from dropfilm.extract import extract_film
from dropfilm.frames import read_frame, to_gray
from dropfilm.locate.roundel import cut_template, locate_roundel, search_roundel
from dropfilm.locate.track import FilmReader

FILM = Path(__file__).resolve().parents[2] / "fixtures" / "clean-b"


def _truth():
    return np.genfromtxt(FILM / "truth.csv", delimiter=",", names=True)


def _frame(f):
    return to_gray(read_frame(FILM / f"frame_{f:04d}.png"))


def test_template_cut_from_first_frame_finds_later_frames():
    T = _truth()
    reader = FilmReader(load_config(FILM / "film.toml"), template_from_first_frame=True)
    assert reader.template is None
    reader.measure(1, _frame(1))
    tmpl = reader.template
    assert tmpl is not None and tmpl.ndim == 2 and tmpl.shape[0] == tmpl.shape[1]
    assert abs(tmpl.shape[1] - T["roundel_diam_px"][0]) <= 1.0        # the outer ring spans the width
    g = _frame(20)
    u, v, r, score = search_roundel(g, template=tmpl, radius_range=(8.0, 200.0))
    assert np.hypot(u - T["roundel_u_px"][19], v - T["roundel_v_px"][19]) < 2.0
    assert abs(2 * r / T["roundel_diam_px"][19] - 1) < 0.1
    fit, _ = locate_roundel(g, template=tmpl)
    assert np.hypot(fit.u - T["roundel_u_px"][19], fit.v - T["roundel_v_px"][19]) < 0.05
    assert abs(fit.diameter - T["roundel_diam_px"][19]) < 0.2


def test_cut_template_follows_a_zoom():
    # the frame scaled by 1.3 (a zoom): the 33.6 px template is searched over scales
    T = _truth()
    g = _frame(1)
    fit, _ = locate_roundel(g)
    tmpl = cut_template(g, fit)
    big = cv2.resize(_frame(5), None, fx=1.3, fy=1.3, interpolation=cv2.INTER_CUBIC)
    u, v, r, _ = search_roundel(big, template=tmpl)
    # cv2.resize maps pixel centres x -> (x + 0.5) 1.3 - 0.5
    tu, tv = (T["roundel_u_px"][4] + 0.5) * 1.3 - 0.5, (T["roundel_v_px"][4] + 0.5) * 1.3 - 0.5
    assert np.hypot(u - tu, v - tv) < 2.5
    assert abs(2 * r / (1.3 * T["roundel_diam_px"][4]) - 1) < 0.1


def test_cut_template_off_the_frame_is_none():
    g = _frame(1)
    fit, _ = locate_roundel(g)
    from dataclasses import replace
    assert cut_template(g, replace(fit, u=3.0)) is None


def test_extract_with_first_frame_template_matches_the_model(tmp_path):
    a = extract_film(FILM, tmp_path / "a.csv").trajectory
    b = extract_film(FILM, tmp_path / "b.csv", template_from_first_frame=True).trajectory
    assert np.array_equal(a.usable, b.usable)
    T = _truth()
    err = np.hypot(b.roundel_u_px - T["roundel_u_px"], b.roundel_v_px - T["roundel_v_px"])[b.usable]
    assert float(np.sqrt(np.mean(err**2))) < 0.05
