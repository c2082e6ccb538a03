"""The store seen in colour: the projection of a colour frame that best separates it from the sky.

A grey store against a blue sky can have nearly the sky's luminance: in luma its
outline is a faint step under the grain (the ``harsh`` film: 25 % contrast, 6 %
grain), while in colour a person sees it at once. Film grain multiplies all three
channels alike, and a neutral store's shading too, so a colour difference such as
blue minus red is nearly free of both on the store and carries the sky's colour
as contrast.

The projection is Fisher's linear discriminant: with the mean colours of the
store's body and of the sky around it (mu_b, mu_s) and the within-class colour
covariance S, w = S^-1 (mu_s - mu_b) maximises the edge's contrast over what
varies within the classes, (w . (mu_s - mu_b))^2 / (w' S w). S is the pixel noise's
covariance Sn (grain and scan noise: from differences of neighbouring pixels along
the axis, which cancel the body's shading and the sky's gradient, both modelled by
the edge fits) plus the sky's own structure, its clouds: the sky band's colour
covariance beyond its noise. Clouds behind the store's edges bend the sky's level
across the edge windows, which the edge model cannot tell from the edge (it moved
the edges by hundredths of a pixel, the axis by 20-50 mdeg over the frames a cloud
took to pass); white-grey clouds on a blue sky differ from it in a colour direction
of their own, and the projection turns away from it. Measured on the cloudy 800 x 600
campaigns of benchmarks/bench_reader_identify.py: luma's edge contrast over noise and
clouds 3-8 where the projection's is 18-46, at the same contrast over the noise alone;
the axis error over 36 films 9.8 -> 8.0 mdeg RMS, C_M's error halved. Both classes are
sampled in each frame around the store's predicted (or found) pose, so the
projection follows the sky behind the store. A blurred step edge is a blurred step
at the same place in every channel, so any projection leaves the outline where it
is; only its contrast and noise change.

Whether a film's store is read so is decided once, on the first frame where it is
found (:func:`use_colour`): the projection must beat luma's contrast over the noise
and the clouds (MIN_GAIN: at all), and the store must not be small (below
MIN_RADIUS_PX its edge windows reach the limb and highlight that only luma's
shading model describes). Where it barely beats luma on the first frame, later
frames' clouds still favour it (three such campaign films: 11-14 -> 9-10 mdeg).

The projected region is scaled and offset so that its sky and body levels are
luma's (contrast at least MIN_CONTRAST): every level-based rule of the store fit
behaves as on a luma frame, with less noise. The fuselage edge stays in luma; the roundel's
rings are found and fitted in luma and colour together (:mod:`dropfilm.locate.roundel`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import cv2
import numpy as np

from dropfilm.frames import full_scale, is_colour
from dropfilm.locate.store import SHARED_SHAPE_MAX_RADIUS_PX

LUMA_BGR = np.array([0.114, 0.587, 0.299])   # Rec. 601, as frames.to_gray (cv2.COLOR_BGR2GRAY)
MIN_GAIN = 1.001        # the film's store is read in colour only if the projection's edge contrast over the
                        # noise and the sky's clouds beats luma's on the first frame where the store is found
                        # (by more than a 3-weight projection's own sampling optimism over thousands of pixels,
                        # ~3e-4: a neutral scene, whose projection is luma's, stays in luma)
MIN_RADIUS_PX = SHARED_SHAPE_MAX_RADIUS_PX   # ... and only if the store's radius (px) is at least this
MIN_CONTRAST = 0.1      # the projected body-sky contrast, at least (luma's if larger)
SKY_GAP_PX = 3.0        # the sky band starts this far (plus three blurs) outside the edge
SKY_BAND_PX = 14.0      # ... and is this wide
MARGIN_PX = 40          # the projected region reaches this far beyond the store's outline (cap and edge windows)


@dataclass(frozen=True)
class Projection:
    """grey = weights . (bgr - sky_bgr) + sky_level, on the decoded colour values (BGR, the frame's dtype
    scale: weights per unit of it), grey on luma's [0, 1] scale."""

    weights: np.ndarray      # (3,) BGR
    sky_bgr: np.ndarray      # (3,)
    sky_level: float
    gain: float              # the projection's edge contrast over luma's, each over the noise and the clouds
    luma_cnr: float = 0.0    # luma's edge contrast over its pixel noise


def _samples(colour: np.ndarray, pose, s: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Pixels (lines n across the axis, columns s along it) of a colour frame: (len(n), len(s), 3), NaN outside."""
    e = pose.e
    nv = np.array([-e[1], e[0]])
    mu = (pose.tail_u + s[None, :] * e[0] + n[:, None] * nv[0]).astype(np.float32)
    mv = (pose.tail_v + s[None, :] * e[1] + n[:, None] * nv[1]).astype(np.float32)
    H, W = colour.shape[:2]
    inside = (mu >= 0) & (mu <= W - 1) & (mv >= 0) & (mv <= H - 1)
    px = cv2.remap(colour[..., :3], mu, mv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE).astype(float)
    px[~inside] = np.nan
    return px


def _noise_cov(px: np.ndarray) -> np.ndarray:
    """The pixel noise's colour covariance from differences of neighbours along the axis: the
    body's shading (a function of n only) and the sky's gradient drop out, grain and scan noise
    stay (var(a - b) = 2 var for independent neighbours)."""
    return _cov((px[:, 1:] - px[:, :-1]).reshape(-1, 3)) / 2.0


def _finite_rows(x: np.ndarray) -> np.ndarray:
    """The rows of ``x`` (N, 3) without a NaN (``x`` itself when all are finite: the usual case)."""
    return x if np.isfinite(x).all() else x[np.isfinite(x).all(axis=1)]


def _cov(x: np.ndarray) -> np.ndarray:
    """The (3, 3) covariance of the finite rows of ``x`` (N, 3) (np.cov's, with less overhead)."""
    x = _finite_rows(x)
    if len(x) < 2:
        return np.full((3, 3), np.nan)
    xc = x - x.mean(axis=0)
    return (xc.T @ xc) / (len(x) - 1)


def store_projection(colour: np.ndarray, pose, *, blur: float = 1.0) -> Projection | None:
    """Fisher's projection for the store at ``pose`` in a decoded colour frame (BGR, any dtype).

    The body is sampled over the cylinder (0.15-0.85 of the length, |n| < 0.6 b), the sky in a
    band beyond the outline on the side away from the aircraft (the store hangs below it; above
    it, at release, is the pylon). The within-class covariance is the pixel noise's (neighbour
    differences along the axis: not the shading, which the edge fits model) plus the sky band's
    structure beyond its noise (clouds). None if either sample is too small or the covariance
    singular.
    """
    if colour is None or not is_colour(colour):
        return None
    L, b = float(pose.length), float(pose.radius)
    s = np.arange(0.15 * L, 0.85 * L, 1.0)
    body = _samples(colour, pose, s, np.arange(-np.floor(0.6 * b), np.floor(0.6 * b) + 1.0))
    # the side away from the aircraft: +v in the image (n along (-e_v, e_u); e_u > 0 flying right)
    away = 1.0 if pose.e[0] > 0 else -1.0
    gap = b + SKY_GAP_PX + 3.0 * blur
    sky = _samples(colour, pose, s, away * np.arange(gap, gap + SKY_BAND_PX))
    scale = 1.0 / full_scale(colour.dtype)
    fb, fs = _finite_rows(body.reshape(-1, 3)), _finite_rows(sky.reshape(-1, 3))
    if len(fb) < 200 or len(fs) < 200:
        return None
    mb, ms = fb.mean(axis=0) * scale, fs.mean(axis=0) * scale
    d = ms - mb
    Sn_sky = _noise_cov(sky) * scale**2
    Sn = 0.5 * (_noise_cov(body) * scale**2 + Sn_sky)
    if not np.all(np.isfinite(Sn)):
        return None
    # the sky's own structure (clouds) beyond its pixel noise: the band's colour covariance less the
    # noise's, its negative part (sampling) dropped
    Ssky = _cov(fs) * scale**2
    lam, V = np.linalg.eigh(Ssky - Sn_sky) if np.all(np.isfinite(Ssky)) else (np.zeros(3), np.eye(3))
    Sc = (V * np.maximum(lam, 0.0)) @ V.T
    S = Sn + Sc
    try:
        w = np.linalg.solve(S + 1e-9 * max(np.trace(S), 1e-12) * np.eye(3), d)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(w)) or abs(w @ d) < 1e-12:
        return None

    def cnr(v, C=S):       # edge contrast over the noise and the sky's clouds along v
        return abs(v @ d) / np.sqrt(max(v @ C @ v, 1e-30))

    gain = cnr(w) / max(cnr(LUMA_BGR), 1e-12)
    # levels: the sky at luma's sky level, the body at luma's body level (contrast >= MIN_CONTRAST)
    c_luma = float(LUMA_BGR @ d)
    c = np.sign(c_luma if c_luma != 0 else 1.0) * max(abs(c_luma), MIN_CONTRAST)
    w = w * (c / (w @ d))
    return Projection(weights=w * scale, sky_bgr=ms / scale, sky_level=float(LUMA_BGR @ ms), gain=float(gain),
                      luma_cnr=float(cnr(LUMA_BGR, Sn)))


def use_colour(proj: Projection, radius_px: float) -> bool:
    """Read the film's store in colour: the projection's contrast over the noise and the clouds beats
    luma's (by MIN_GAIN), and the store is not small (radius at least MIN_RADIUS_PX).

    A small store's edge windows reach its limb and the highlight band a few pixels inside
    the outline; the long edges' limb shape is then fitted (:func:`dropfilm.locate.store.film_edge_shape`),
    a model of luma's shading. In the projection that shading is mostly cancelled but the
    highlight (white, added to the metal's colour) is not, and on the bundled 640 x 480 films
    (radius 8.4 px) the projection moved the mid-line by ~0.15 px and z by 1-2 mm.
    """
    return proj.gain >= MIN_GAIN and colour_declined(proj, radius_px) is None


def colour_declined(proj: Projection, radius_px: float) -> str | None:
    """Why :func:`use_colour` keeps luma although the projection beats it (a store too small), or None."""
    if proj.gain >= MIN_GAIN and radius_px < MIN_RADIUS_PX:
        return f"the store's radius is under {MIN_RADIUS_PX:g} px, where its highlight biases the colour projection"
    return None


def store_region(pose, shape, margin: int = MARGIN_PX) -> tuple[int, int, int, int]:
    """The pixel box (v0, v1, u0, u1) the store fit at ``pose`` samples, clipped to the frame."""
    H, W = shape[:2]
    L, b = float(pose.length), float(pose.radius)
    p0, p1 = pose.point(-0.1 * L), pose.point(1.1 * L)
    u0 = int(max(0, np.floor(min(p0[0], p1[0])) - margin))
    u1 = int(min(W, np.ceil(max(p0[0], p1[0])) + margin + 1))
    v0 = int(max(0, np.floor(min(p0[1], p1[1]) - b) - margin))
    v1 = int(min(H, np.ceil(max(p0[1], p1[1]) + b) + margin + 1))
    return v0, v1, u0, u1


def _projected_roi(colour: np.ndarray, proj: Projection, box) -> np.ndarray:
    """The box's colour projection (float32)."""
    v0, v1, u0, u1 = box
    roi = colour[v0:v1, u0:u1, :3].astype(np.float32)
    w = proj.weights.astype(np.float32)
    off = np.float32(proj.sky_level - float(proj.weights @ proj.sky_bgr))
    return roi @ w + off


@contextmanager
def projected_in_place(gray: np.ndarray, colour: np.ndarray, proj: Projection, box):
    """The grey frame itself with ``box`` replaced by the colour projection while the block runs,
    restored after it (no copy of the frame)."""
    v0, v1, u0, u1 = box
    saved = gray[v0:v1, u0:u1].copy()
    try:
        gray[v0:v1, u0:u1] = _projected_roi(colour, proj, box)
        yield gray
    finally:
        gray[v0:v1, u0:u1] = saved
