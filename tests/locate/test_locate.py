"""Locators on drawn scenes with known truth (tests/helpers/scene.py), against the issue's targets.

Scenes are 640 x 480 (fast); the roundel, the store and the edges have the sizes
they have at about 80 px/m, the scale of the 1600 x 1200 renders at the roundel.
Mild degradation: Gaussian blur 1 px, white grain 2 % of full scale.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.scene import Scene, draw
from dropfilm.locate.axis import locate_reference_edge
from dropfilm.locate.roundel import locate_roundel
from dropfilm.locate.store import locate_store, search_store

SIGMA_E = np.sqrt(1.0 + 1.0 / 12.0)        # effective blur: 1 px Gaussian and the pixel box


def _scenes(n, **kw):
    rng = np.random.default_rng(42)
    for i in range(n):
        yield Scene(seed=i, roundel_uv=(400 + 40 * rng.random(), 90 + 10 * rng.random()),
                    roundel_r=26 + 8 * rng.random(), tail_uv=(180 + 40 * rng.random(), 250 + 30 * rng.random()),
                    store_deg=rng.uniform(-15, 15), **kw)


def test_roundel_centre_and_diameter_mild():
    errs, sig = [], []
    for sc in _scenes(6):
        fit, fractions = locate_roundel(draw(sc).astype(np.float32))
        assert fit, fit
        assert len(fractions) == 3        # the three ring edges of the drawn roundel are found
        errs.append((fit.u - sc.roundel_uv[0], fit.v - sc.roundel_uv[1], fit.diameter - 2 * sc.roundel_r))
        sig.append(fit.sigma)
    e = np.array(errs)
    rms_centre = np.sqrt(np.mean(e[:, :2] ** 2))
    # target 0.05 px. Cramer-Rao for the outer ring alone (contrast 0.30, grain 0.02, R ~30 px):
    # 1.06 sqrt(sigma_e / R) / SNR = 0.013 px; the inner rings only lower it; allow 3x the bound.
    cr = 1.06 * np.sqrt(SIGMA_E / 30.0) / (0.30 / 0.02)
    assert rms_centre < min(0.05, 3 * cr)
    # the fit's own standard error is honest to within a factor 2
    assert 0.5 < rms_centre / np.mean(sig) < 2.0
    # diameter: 2x the radius error of ~1000 edge points; curvature bias sigma_e^2/(2R) corrected
    assert np.sqrt(np.mean(e[:, 2] ** 2)) < 0.06


def test_roundel_covered_is_reported():
    sc = Scene(grain=0.02)
    img = draw(sc).astype(np.float32)
    cu, cv_ = sc.roundel_uv
    img[int(cv_ - 40):int(cv_ + 40), int(cu - 40):int(cu + 40)] = 0.42      # painted over
    fit, _ = locate_roundel(img)
    assert not fit and fit.reason == "no-roundel"


@pytest.mark.parametrize("roll", [-3.0, 0.0, 2.5])
def test_fuselage_edge_angle(roll):
    sc = Scene(roll_deg=roll)
    edge = locate_reference_edge(draw(sc).astype(np.float32))
    assert edge
    # ~150 edge points over 600 px at ~0.1 px each: slope error ~ 0.1 sqrt(12/150) / 600 rad = 0.003 deg
    assert abs(edge.angle_deg - roll) < 0.012
    assert edge.sigma_angle_deg < 0.01


@pytest.mark.parametrize("left", [False, True])
def test_store_tail_axis_length_mild(left):
    errs = []
    for sc in _scenes(6):
        if left:   # mirror the pose: the nose points toward -u
            sc = Scene(seed=sc.seed, tail_uv=(640 - sc.tail_uv[0], sc.tail_uv[1]), store_deg=180 - sc.store_deg,
                       flying_left=True)
        img = draw(sc).astype(np.float32)
        guess = search_store(img, length_px=230.0, radius_px=11.0, flying_left=left)
        assert guess
        fit = locate_store(img, guess, flying_left=left)
        assert fit, fit
        p = fit.pose
        d_phi = (p.phi_deg - sc.store_deg + 180) % 360 - 180
        errs.append((np.hypot(p.tail_u - sc.tail_uv[0], p.tail_v - sc.tail_uv[1]), d_phi, p.length - sc.length))
    e = np.array(errs)
    rms = np.sqrt(np.mean(e**2, axis=0))
    # issue targets (mild): tail 0.1 px, axis 0.02 deg, length 0.2 px. Error budget of this scene:
    # limb-darkened shading shifts the silhouette edges ~0.05 px (mid-line) — the largest part of the
    # tail error; edge noise ~0.1 px per column over ~150 columns -> 0.006 deg; caps ~20 lines each.
    assert rms[0] < 0.1
    assert rms[1] < 0.02
    assert rms[2] < 0.2


def test_no_store_in_frame():
    sc = Scene(tail_uv=(2000.0, 260.0))      # drawn outside the image
    img = draw(sc).astype(np.float32)
    guess = search_store(img, length_px=230.0, radius_px=11.0, flying_left=False)
    fit = locate_store(img, guess, flying_left=False) if guess else guess
    assert not fit
