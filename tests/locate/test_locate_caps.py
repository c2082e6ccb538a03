"""The store's caps refitted with the film's cap shape (store.refit_caps, FilmReader.finish).

Drawn scenes (tests/helpers/scene.py: elliptic caps of known semi-axes, white grain)
with the truth known exactly. One frame's near-vertex lines see the cap's semi-axis a
only weakly and its vertex estimate is correlated with it; with a fixed at the true
fraction of the length the vertex must be at least as precise (Monte Carlo over seeds),
and unbiased on a noise-free frame.
"""

from __future__ import annotations

import numpy as np

from scipy.special import ndtr

from dropfilm.locate import store as store_mod
from dropfilm.locate.edges import fit_erf_edges
from dropfilm.locate.store import locate_store, refit_caps, search_store
from tests.helpers.scene import Scene, draw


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
    film = Path(__file__).resolve().parents[2] / "fixtures" / "clean-c"
    t = extract_film(film, tmp_path / "t.csv").trajectory
    T = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    assert T["gate_pass"].all() and t.usable.all(), [(f, r) for f, r in zip(t.frame, t.reason) if r]
    assert np.max(np.abs(t.length_px - T["length_px"])) < 0.25        # frame 29 was +1.7 px


def _sloped_sky_cap(rng, g, grain, *, contrast=-0.4, w=0.8, b=10.0):
    """One frame's tail-cap lines (11 lines, 15 samples, the crossing at s = 0) as the reader fits
    them: the sky at s < 0 rises by ``g`` per px of +s (a cloud's gradient), the body beyond is flat,
    the step blurred by ``w``; the sky's samples beyond the crossing give the slope's terms."""
    n = np.arange(-5.0, 6.0)
    ds = np.repeat(np.arange(-7.0, 8.0)[None, :], len(n), 0)
    width = np.full(len(n), w)
    xr = -ds                                   # reversed: the sky on the far side of the exact sloped-step model
    z = xr / w
    prof = (0.7 + contrast) - contrast * ndtr(z) - g * (xr * ndtr(z) + w * np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi))
    prof = prof + grain * rng.standard_normal(prof.shape)
    d = -(2.5 * w + np.arange(13.0))[None, :].repeat(len(n), 0)
    sky = 0.7 + g * d + grain * rng.standard_normal(d.shape)
    flat = fit_erf_edges(prof, ds, s0=width, fix_s=True)
    beta, var = store_mod._sky_terms(sky, d, flat.ok & np.isfinite(flat.x0), n / b)
    st = store_mod.SkyTerms(prof=prof, ds=ds, width=width, s_pred=np.zeros(len(n)), flat=flat, beta=beta, var=var)
    x0, sig, ok = store_mod._crossings(st, -1.0, flat, store_mod._shrunk_slope(beta, var, n / b))
    lines = store_mod.CapLines(direction=-1.0, n=n, s_obs=x0, sig=sig, ok=ok, radius=b, blur=w, sky=st)
    pose = store_mod.StorePose(tail_u=100.0, tail_v=50.0, phi_deg=0.0, length=200.0, radius=b, tail_a=10.0,
                               nose_a=20.0)
    return store_mod.StoreFit(pose=pose, sigma_tail=0.1, sigma_phi_deg=0.01, sigma_length=0.1, quality=1.0,
                              blur=w, snr=10.0, n_edge_points=100, tail_lines=lines)


def _mean_crossing(fits):
    return np.array([np.mean(f.tail_lines.s_obs[f.tail_lines.ok]) for f in fits.values()])


def test_sky_slope_pooled_over_frames_takes_out_a_gentle_clouds_bias():
    """A gentle sky gradient behind the tail (0.4 % of the sky per px, 2 % grain): one frame's slope
    estimate stands only ~6 standard errors out of its grain, so it is shrunk by (4 / 6)^2 and the
    crossings keep +0.022 px of bias, the same in every frame (a cloud's, which the identification
    would take for motion). Pooled over the frames whose cap is at the same place in the sky
    (pool_sky_slopes), the slope is used nearly whole: the bias falls below 0.01 px. Under a
    flat sky nothing changes: the pooled slope is grain, shrunk to nothing, as the frame's was."""
    rng = np.random.default_rng(3)
    fits = {f: _sloped_sky_cap(rng, 0.004, 0.02) for f in range(1, 30)}
    own, pooled = _mean_crossing(fits), _mean_crossing(store_mod.pool_sky_slopes(fits))
    assert own.mean() > 0.015                        # the shrunk per-frame slope leaves the bias
    assert abs(pooled.mean()) < 0.4 * own.mean()
    assert np.std(pooled) < 1.1 * np.std(own)        # and the pooled slope adds no noise of its own
    flat = {f: _sloped_sky_cap(rng, 0.0, 0.02) for f in range(1, 30)}
    own, pooled = _mean_crossing(flat), _mean_crossing(store_mod.pool_sky_slopes(flat))
    assert np.sqrt(np.mean(pooled**2)) < 1.05 * np.sqrt(np.mean(own**2))
