"""The store's limbs found as lines along its body, past the markings inside its silhouette."""

import numpy as np
import cv2

from dropfilm.locate.limbs import find_limbs
from dropfilm.locate.store import StorePose, _measure_store, measure_store

RADIUS = 12.0
V_AXIS = 100.3
TAIL_U, NOSE_U = 100.0, 500.0


def _tank(rng, *, limb_lost: bool = False):
    """A light metal tank on a mid-grey sky (the seed's scene, repainted): its upper limb slightly darker
    than the sky, its lower limb lighter, a black stripe and a specular streak along the body (both
    stronger steps than either limb) and a band round it; blurred by 1 px, grain 0.004."""
    H, W = 200, 600
    v, u = np.mgrid[0:H, 0:W].astype(float)
    n = v - V_AXIS
    a = 40.0                                             # the caps' semi-axis along the body
    s = np.clip(np.maximum(TAIL_U + a - u, u - (NOSE_U - a)) / a, 0.0, None)
    half = RADIUS * np.sqrt(np.clip(1.0 - s ** 2, 0.0, 1.0))
    inside = (np.abs(n) < half) & (u > TAIL_U) & (u < NOSE_U)
    img = np.full((H, W), 0.45)
    body = 0.40 + 0.2 * (n + RADIUS) / (2 * RADIUS)      # darker than the sky above, lighter below
    if limb_lost:
        body = np.full_like(body, 0.45) + 0.15 * (n > 0)  # the upper limb at the sky's level
    body = np.where(np.abs(n + 3.0) < 1.5, 0.05, body)    # the stripe
    body = np.where(np.abs(n - 5.0) < 1.0, 0.95, body)    # the streak
    body = np.where(np.abs(u - 330.0) < 8.0, 0.9, body)   # the band
    img = np.where(inside, body, img)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0).astype(float)
    return img + 0.004 * rng.standard_normal(img.shape)


def _pose(radius):
    L = NOSE_U - TAIL_U
    return StorePose(tail_u=TAIL_U, tail_v=V_AXIS, phi_deg=0.0, length=L, radius=radius, tail_a=40.0, nose_a=40.0)


def test_limbs_are_found_outside_stronger_markings_from_a_radius_a_fifth_off():
    rng = np.random.default_rng(11)
    img = _tank(rng)
    limbs = find_limbs(img, _pose(1.2 * RADIUS), 0.75 * 1.2 * RADIUS, 1.3 * 1.2 * RADIUS, 3.0)
    assert limbs.found
    # the limbs to the parabola's precision on a 0.5 px grid (the precise fit follows)
    assert abs(limbs.neg + RADIUS) < 0.35 and abs(limbs.pos - RADIUS) < 0.35, limbs
    assert limbs.neg_sign < 0 and limbs.pos_sign < 0   # darker inward above, darker outward below


def test_a_limb_lost_against_the_sky_is_reported_and_the_other_kept():
    rng = np.random.default_rng(12)
    limbs = find_limbs(_tank(rng, limb_lost=True), _pose(RADIUS), 0.9 * RADIUS, 1.1 * RADIUS, 2.0)
    assert limbs.one_sided and limbs.neg is None
    assert abs(limbs.pos - RADIUS) < 0.35


def test_precise_fit_from_the_limbs_where_the_radius_centred_window_fails():
    rng = np.random.default_rng(13)
    img = _tank(rng)
    start = _pose(1.2 * RADIUS)
    kw = dict(flying_left=False, half=5, step=None, fixed_caps=False, blur=1.0, coarse_ends=False,
              opposite_limbs=None, cap_kinds=None)
    plain = measure_store(img, start, flying_left=False, opposite_limbs=None)
    limbs = find_limbs(img, start, 0.75 * start.radius, 1.3 * start.radius, 3.0)
    fit = _measure_store(img, start, limbs=limbs, **kw)
    assert fit, fit
    assert abs(fit.pose.radius - RADIUS) < 0.2 and abs(fit.pose.tail_v - V_AXIS) < 0.2, fit.pose
    # the window centred 2.4 px outside each limb takes the stripe's or the streak's step, or nothing
    assert not plain or abs(plain.pose.radius - RADIUS) > 0.5
