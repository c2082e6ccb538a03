"""The store's caps refitted with the film's cap shape (store.refit_caps, FilmReader.finish).

Drawn scenes (tests/test_locate_scene.py: elliptic caps of known semi-axes, white grain)
with the truth known exactly. One frame's near-vertex lines see the cap's semi-axis a
only weakly and its vertex estimate is correlated with it; with a fixed at the true
fraction of the length the vertex must be at least as precise (Monte Carlo over seeds),
and unbiased on a noise-free frame.
"""

from __future__ import annotations

import numpy as np

from dropfilm.locate.store import locate_store, refit_caps, search_store
from test_locate_scene import Scene, draw


def _fit(sc: Scene):
    img = draw(sc).astype(np.float32)
    guess = search_store(img, length_px=230.0, radius_px=11.0, flying_left=False)
    assert guess
    fit = locate_store(img, guess, flying_left=False)
    assert fit, fit
    return fit


def _tail_along(fit, sc: Scene) -> float:
    p = fit.pose
    return float(np.dot([p.tail_u - sc.tail_uv[0], p.tail_v - sc.tail_uv[1]], p.e))


def test_refit_with_true_cap_shape_is_unbiased_without_noise():
    # a flat silhouette (no limb shading), noise-free: with the true cap shape what is left is
    # the curvature correction's model error (first order in sigma kappa = 1 px x a / b^2 ~ 0.2
    # at the tail's vertex), measured ~0.015 px at the tail and ~0.06 px on the length. (A
    # limb-shaded body pulls the fitted semi-axes by a few %; the free fits absorb that, which
    # is why the film's own median shape is used, not a nominal one.)
    sc = Scene(grain=0.0, blur=1.0, shading=0.0)
    fit = _fit(sc)
    new = refit_caps(fit, sc.tail_a / sc.length, sc.nose_a / sc.length)
    assert new.tail_lines is not None and new.nose_lines is not None
    assert abs(_tail_along(new, sc)) < 0.04
    assert abs(new.pose.length - sc.length) < 0.1
    # the semi-axes held are the given fractions of the (refitted) length
    assert np.isclose(new.pose.tail_a, sc.tail_a / sc.length * new.pose.length, rtol=1e-3)
    assert np.isclose(new.pose.nose_a, sc.nose_a / sc.length * new.pose.length, rtol=1e-3)


def test_refit_with_film_cap_shape_is_more_precise():
    rng = np.random.default_rng(4)
    free, fixed, ratios = [], [], []
    scenes = [Scene(seed=int(s), grain=0.04, tail_uv=(210.42 + rng.uniform(-3, 3), 260.17 + rng.uniform(-3, 3)))
              for s in rng.integers(0, 10_000, 8)]
    fits = [_fit(sc) for sc in scenes]
    rt = float(np.median([f.pose.tail_a / f.pose.length for f in fits]))
    rn = float(np.median([f.pose.nose_a / f.pose.length for f in fits]))
    for sc, f in zip(scenes, fits):
        new = refit_caps(f, rt, rn)
        free.append((_tail_along(f, sc), f.pose.length - sc.length))
        fixed.append((_tail_along(new, sc), new.pose.length - sc.length))
        ratios.append(new.sigma_tail <= f.sigma_tail * 1.001)
    rms_free = np.sqrt(np.mean(np.square(free), axis=0))
    rms_fixed = np.sqrt(np.mean(np.square(fixed), axis=0))
    # the median shape of 8 frames is within a few % of the truth ...
    assert abs(rt * 240.0 - sc.tail_a) < 0.1 * sc.tail_a and abs(rn * 240.0 - sc.nose_a) < 0.1 * sc.nose_a
    # ... and fixing it removes the vertex's correlation with a: the tail along the axis and
    # the length are more precise than the free per-frame fits (here by ~1.2-2x)
    assert rms_fixed[0] < rms_free[0] and rms_fixed[1] < rms_free[1]
    assert all(ratios)                   # the reported error shrinks too


def _cap_lines(s_v, a, b, sig, rng, speck=()):
    """A nose cap's crossings s(n) = s_v + a (sqrt(1 - n^2/b^2) - 1)... as the reader samples them."""
    from dropfilm.locate.store import CapLines
    n = np.arange(-np.floor(0.8 * b), np.floor(0.8 * b) + 1)
    g = np.sqrt(1 - (n / b) ** 2)
    s = s_v - a * (1 - g) + sig * rng.standard_normal(len(n))
    for k, shift in speck:
        s[list(n).index(k)] += shift
    return CapLines(direction=1.0, n=n, s_obs=s, sig=np.full(len(n), sig), ok=np.ones(len(n), bool), radius=b, blur=0.0)


def test_known_cap_fit_rejects_a_dust_speck_on_the_vertex():
    from dropfilm.locate.store import _fit_cap
    rng = np.random.default_rng(4)
    a, b = 30.0, 8.4
    clean = [_fit_cap(_cap_lines(100.0, a, b, 0.05, rng), a, fixed_a=True)[0] for _ in range(20)]
    # clean lines: the vertex to the lines' precision (0.05 / sqrt(13) ~ 0.014 px)
    assert np.sqrt(np.mean((np.array(clean) - 100.0) ** 2)) < 0.03
    # a speck 1.7 px beyond the vertex over the three lines nearest the axis (the bundled clean-c
    # film's frame 29): those lines are rejected and the vertex stays (it moved ~0.4 px before)
    speck = ((-1.0, 1.7), (0.0, 1.7), (1.0, 1.7))
    hit = [_fit_cap(_cap_lines(100.0, a, b, 0.05, rng, speck), a, fixed_a=True)[0] for _ in range(20)]
    assert np.max(np.abs(np.array(hit) - 100.0)) < 0.08, hit


def test_bundled_film_frame_with_dust_on_the_nose_passes_the_gate(tmp_path):
    from pathlib import Path
    from dropfilm.extract import extract_film
    film = Path(__file__).resolve().parents[1] / "fixtures" / "clean-c"
    t = extract_film(film, tmp_path / "t.csv").trajectory
    T = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    assert T["gate_pass"].all() and t.usable.all(), [(f, r) for f, r in zip(t.frame, t.reason) if r]
    assert np.max(np.abs(t.length_px - T["length_px"])) < 0.25        # frame 29 was +1.7 px
