"""The sky behind the caps as the neighbouring frames see it (dropfilm.locate.background).

Drawn frames with the truth known exactly: a dark capsule (the store, still) against a sky
whose cloud edge drifts past its tail by two pixels a frame, blurred and grainy. Each frame's
tail crossings are fitted as the reader does (store._cap_lines: the flat-sky step, with the
sky's slope beyond the crossings where it stands out of the grain); the cloud's structure
within the fit's window still moves the vertex. With the sky taken from the frames in which
the store no longer covers it (SkyBackground, refit_with_background) the vertex must be
nearer the truth, and under a flat sky it must not get noisier.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import ndtr

from dropfilm.locate import background as bg_mod
from dropfilm.locate import store as store_mod
from dropfilm.locate.edges import fit_erf_edges
from tests.helpers.scene import _supersample

H, W = 120, 260
TAIL = (100.0, 60.0)                   # the tail vertex (u, v); the axis along +u
L, B, AT, AN = 140.0, 10.0, 10.0, 25.0
BLUR = 0.8
DRIFT = 2.0                            # px a frame


def _inside(U, V):
    s, n = U - TAIL[0], V - TAIL[1]
    hw = np.where((s >= AT) & (s <= L - AN), B, 0.0)
    hw = np.where((s >= 0) & (s < AT), B * np.sqrt(np.clip(1 - ((AT - s) / AT) ** 2, 0, 1)), hw)
    hw = np.where((s > L - AN) & (s <= L), B * np.sqrt(np.clip(1 - ((s - (L - AN)) / AN) ** 2, 0, 1)), hw)
    return np.abs(n) <= hw


_COVER = None


def _frame(shift: float, rng, *, cloud: float, grain: float) -> np.ndarray:
    """The frame whose sky is moved by ``shift`` px along u: a soft cloud edge (tanh over 2 px) and a
    gentle ramp; the store at TAIL."""
    global _COVER
    if _COVER is None:
        _COVER = np.zeros((H, W), np.float32)
        box = (int(TAIL[0]) - 2, int(TAIL[1] - B) - 2, int(TAIL[0] + L) + 3, int(TAIL[1] + B) + 3)
        _COVER[box[1]:box[3], box[0]:box[2]] = _supersample(_inside, *box)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x = u - shift
    sky = 0.7 + 0.0005 * x + cloud * np.tanh((x - 110.0) / 2.0) * (1.0 + 0.02 * (v - TAIL[1]))
    img = sky * (1 - _COVER) + 0.35 * _COVER
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), BLUR)
    return (img * (1.0 + grain * rng.standard_normal(img.shape))).astype(np.float32)


def _fits(cloud: float, grain: float, frames=range(12), seed=0):
    rng = np.random.default_rng(seed)
    pose = store_mod.StorePose(tail_u=TAIL[0], tail_v=TAIL[1], phi_deg=0.0, length=L, radius=B, tail_a=AT, nose_a=AN)
    width = float(np.hypot(BLUR, np.sqrt(1 / 12)))
    sky = bg_mod.SkyBackground()
    fits = {}
    for f in frames:
        img = _frame(-DRIFT * f, rng, cloud=cloud, grain=grain)     # the sky drifts toward -u
        lines = store_mod._cap_lines(img, pose, 0.0, AT, -1.0, 5, width)
        fit = store_mod.StoreFit(pose=pose, sigma_tail=0.1, sigma_phi_deg=0.01, sigma_length=0.1, quality=1.0,
                                 blur=width, snr=30.0, n_edge_points=100, tail_lines=lines)
        sky.add(f, img, None, None, fit, {f: np.array([-DRIFT * f, 0.0])})
        fits[f] = fit
    sky.flush()
    return fits, bg_mod.refit_with_background(fits, sky)


def _vertex(fits):
    return np.array([store_mod._fit_cap(fit.tail_lines, AT, fixed_a=True)[0] for fit in fits.values()])


def test_the_sky_seen_in_the_neighbouring_frames_takes_out_a_cloud_edges_bias():
    """The cloud edge (6 % of the sky over 2 px) passing behind the tail. The sky drifts out from behind
    the still store, so a frame's sky by the outline is seen open only by the frames four or more
    after it: frames 0-7 have their looks, 8-11 keep their crossings. Measured on 0-7: the frames' own
    vertices off by up to 0.13 px (0.060 px RMS, the bias wandering as the edge passes), with the
    looked-up sky 0.009 px RMS (at most 0.021); frames 0-3, whose bias (under 0.025 px) does not stand
    out of the looks' noise, are left as they were (the change is shrunk by its significance)."""
    own, new = _fits(cloud=0.03, grain=0.01)
    e_own, e_new = _vertex(own), _vertex(new)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))      # noqa: E731
    assert rms(e_own[:8]) > 0.04, e_own
    assert rms(e_new[:8]) < 0.35 * rms(e_own[:8]), (e_own, e_new)
    changed = [f for f in own if not np.array_equal(own[f].tail_lines.s_obs, new[f].tail_lines.s_obs)]
    assert set(range(4, 8)) <= set(changed) and not set(changed) & set(range(8, 12)), changed
    assert np.all(np.abs(e_new[4:8]) < 0.5 * np.abs(e_own[4:8])), (e_own, e_new)


def test_under_a_flat_sky_the_looked_up_sky_adds_no_noise():
    """2 % grain, no cloud: the looks' own grain would add to the vertex's noise (0.017 -> 0.020 px RMS
    over 20 frames unshrunk); shrunk by its significance the change is left out (one frame of 20
    changed; 0.0169 -> 0.0163 px), and there is no bias."""
    own, new = _fits(cloud=0.0, grain=0.02, frames=range(20), seed=1)
    e_own, e_new = _vertex(own), _vertex(new)
    assert np.sqrt(np.mean(e_new ** 2)) < 1.05 * np.sqrt(np.mean(e_own ** 2)), (e_own, e_new)
    assert abs(np.mean(e_new)) < 0.01


def test_background_crossings_with_the_true_sky_are_unbiased():
    """Noise-free profiles across a sky whose level curves (a sine over 15 px plus a slope) on the sky
    side: the flat-sky step is off by ~0.13 px, the step with the known sky to ~0.01 px (the erf model
    of a curved sky's blur), at the tail (sky at -s) and at the nose (sky at +s)."""
    rng = np.random.default_rng(2)
    lines, S, w = 12, 15, 1.2
    ds = np.tile(np.arange(-7.0, 8.0), (lines, 1))
    xf = np.linspace(-20, 20, 4001)
    level = lambda x: 0.7 + 0.03 * np.sin(x / 2.5) + 0.004 * x      # noqa: E731
    for direction in (1.0, -1.0):
        x0 = rng.uniform(-0.5, 0.5, lines)
        prof = np.empty((lines, S))
        for i in range(lines):
            truth = np.where(direction * (xf - x0[i]) > 0, level(xf), 0.3)
            k = np.exp(-0.5 * ((xf[:, None] - ds[i][None, :]) / w) ** 2)
            prof[i] = (truth[:, None] * k).sum(0) / k.sum(0)
        flat = fit_erf_edges(prof, ds, s0=np.full(lines, w), fix_s=True)
        st = store_mod.SkyTerms(prof=prof, ds=ds, width=np.full(lines, w), s_pred=np.zeros(lines), flat=flat,
                                beta=np.zeros(2), var=np.ones(2))
        x2, _, ok = store_mod.background_crossings(st, direction, flat.x0, level(ds))
        assert ok.all()
        assert np.max(np.abs(flat.x0 - x0)) > 0.1
        assert np.max(np.abs(x2 - x0)) < 0.025, (direction, x2 - x0)


def test_covered_marks_the_capsule_and_its_margin():
    pose = store_mod.StorePose(tail_u=10.0, tail_v=20.0, phi_deg=30.0, length=100.0, radius=8.0, tail_a=8.0,
                               nose_a=20.0)
    e = pose.e
    nv = np.array([-e[1], e[0]])
    pts = [(50.0, 0.0, True), (50.0, 9.5, True), (50.0, 11.0, False), (-1.5, 0.0, True), (-3.5, 0.0, False),
           (101.5, 0.0, True), (104.0, 0.0, False)]
    for s, n, want in pts:
        p = np.array([pose.tail_u, pose.tail_v]) + s * e + n * nv
        assert bool(bg_mod.covered(pose, np.array([p[0]]), np.array([p[1]]), 2.0)[0]) is want, (s, n)


def _field(rng, shape, scale):
    g = rng.standard_normal((shape[0] // scale + 2, shape[1] // scale + 2)).astype(np.float32)
    return cv2.resize(g, (shape[1] + 2 * scale, shape[0] + 2 * scale), interpolation=cv2.INTER_CUBIC)


def test_sky_motion_follows_a_drifting_cloud_field():
    """A cloud field moved by 0.75 px a frame along u and 0.25 along v (whole-pixel rounding, as the
    renderer does), 2 % grain, under a store: the cumulative displacement within a pixel over 20
    frames (a pixel's precision is what the background needs)."""
    rng = np.random.default_rng(4)
    Hf, Wf = 300, 400
    big = 0.7 + 0.05 * _field(rng, (Hf + 80, Wf + 80), 16)
    pose = store_mod.StorePose(tail_u=120.0, tail_v=80.0, phi_deg=5.0, length=150.0, radius=10.0, tail_a=10.0,
                               nose_a=25.0)
    motion = bg_mod.SkyMotion()
    got = {}
    for f in range(20):
        du, dv = int(round(0.75 * f)), int(round(0.25 * f))
        img = big[40 - dv:40 - dv + Hf, 40 - du:40 - du + Wf]
        img = (img * (1 + 0.02 * rng.standard_normal(img.shape))).astype(np.float32)
        got.update(motion.update(f, img, pose))
    for f in range(20):
        du, dv = int(round(0.75 * f)), int(round(0.25 * f))
        assert np.hypot(got[f][0] - du, got[f][1] - dv) < 1.0, (f, got[f], du, dv)


def test_a_colour_films_looks_go_through_the_looking_frames_projection():
    """A colour film's store is read in its projection (locate.colour); a kept frame's colour pixels,
    interpolated and then projected with the looking frame's projection, must equal the projected
    frame interpolated (the projection is linear), and the store's own pixels must be left out."""
    from dropfilm.locate.colour import Projection, _projected_roi
    rng = np.random.default_rng(5)
    colour = np.clip(cv2.GaussianBlur(rng.uniform(0, 255, (120, 200, 3)).astype(np.float32), (0, 0), 3), 0, 255)
    colour = colour.astype(np.uint8)
    proj = Projection(weights=np.array([0.004, -0.001, -0.002]), sky_bgr=np.array([200.0, 150.0, 100.0]),
                      sky_level=0.7, gain=2.0)
    pose = store_mod.StorePose(tail_u=60.0, tail_v=60.0, phi_deg=0.0, length=80.0, radius=8.0, tail_a=8.0,
                               nose_a=20.0)
    kept = bg_mod._Kept(3, colour[10:110, 20:180].copy(), 20, 10, proj, pose, 1.0, np.zeros(2), {})
    u = rng.uniform(25, 175, 400).astype(np.float32)
    v = rng.uniform(15, 105, 400).astype(np.float32)
    got = bg_mod._projected(kept.look(u, v), proj)
    ref = cv2.remap(_projected_roi(colour, proj, (0, 120, 0, 200)), u[None], v[None], cv2.INTER_CUBIC)[0]
    hidden = bg_mod.covered(pose, u, v, 3.0 + 2.0)
    assert np.all(np.isnan(got[hidden])) and hidden.any()
    free = ~hidden & (u > 22) & (u < 177) & (v > 12) & (v < 107)
    assert free.sum() > 200
    np.testing.assert_allclose(got[free], ref[free], atol=2e-5)


def test_fill_nearest_takes_the_nearest_seen_sample_along_each_line():
    b = np.array([[np.nan, 1.0, np.nan, np.nan, 4.0, np.nan],
                  [np.nan, np.nan, np.nan, np.nan, np.nan, np.nan],
                  [2.0, np.nan, np.nan, np.nan, np.nan, np.nan]])
    out = bg_mod._fill_nearest(b)
    np.testing.assert_array_equal(out[0], [1.0, 1.0, 1.0, 4.0, 4.0, 4.0])
    np.testing.assert_array_equal(out[1], np.zeros(6))
    np.testing.assert_array_equal(out[2], np.full(6, 2.0))
