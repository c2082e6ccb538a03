"""Independent measurements of rendered synthetic frames (test helpers; no synth internals used).

They read only the image and the *approximate* geometry (where to look), and measure:
the roundel centre as the centroid of its colour (coverage by linear unmixing against a
plane fitted to the surrounding fuselage), the tail and nose tips as the edges of the
intensity profile along the store's axis (located by the profile's area), and the axis line
from the midpoints of the two body edges at stations along the cylinder.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img, float)
    return img if img.ndim == 2 else img @ np.array([0.2126, 0.7152, 0.0722])


def sample(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of a grey image at pixel positions (u column, v row)."""
    return map_coordinates(_gray(img), [np.ravel(v), np.ravel(u)], order=1, mode="nearest").reshape(np.shape(u))


def roundel_centroid(img: np.ndarray, uv_guess, radius_px: float, iterations: int = 60):
    """Roundel centre (u, v) and outer diameter (px) from its colour, near ``uv_guess``.

    The fuselage around the roundel (an annulus 1.15-1.35 radii) is fitted by a plane per
    channel (bg). Near the outer edge each pixel's coverage of the roundel is the linear
    unmixing |pixel - bg| / |ring colour - bg| clipped to [0, 1] (the ring colour: the
    median of the outer ring); well inside (r < 0.85 R from the current estimate) the
    coverage is 1, since the inner rings are part of the disc whatever their colours.
    The centre is the coverage-weighted centroid, iterated to its fixed point (which is
    the true centre: both parts of the weight are then symmetric about it); the diameter
    follows from the total coverage (the disc's area).
    """
    img = np.asarray(img, float)
    if img.ndim == 2:
        img = img[..., None]
    u0, v0 = uv_guess
    R = radius_px
    half = int(np.ceil(1.45 * R)) + 2
    uu, vv = np.meshgrid(np.arange(int(u0) - half, int(u0) + half + 1), np.arange(int(v0) - half, int(v0) + half + 1))
    patch = img[vv, uu]
    r = np.hypot(uu - u0, vv - v0)
    ring = (r > 1.15 * R) & (r < 1.35 * R)
    A = np.stack([np.ones(ring.sum()), uu[ring] - u0, vv[ring] - v0], -1)
    bg = np.empty(patch.shape)
    for c in range(patch.shape[-1]):
        coef, *_ = np.linalg.lstsq(A, patch[..., c][ring], rcond=None)
        bg[..., c] = coef[0] + coef[1] * (uu - u0) + coef[2] * (vv - v0)
    outer = (r > 0.75 * R) & (r < 0.9 * R)
    ring_colour = np.median(patch[outer], axis=0)
    w_edge = np.clip(np.linalg.norm(patch - bg, axis=-1) / np.linalg.norm(ring_colour - bg, axis=-1), 0.0, 1.0)
    cu, cv = float(u0), float(v0)
    for _ in range(iterations):
        rr = np.hypot(uu - cu, vv - cv)
        w = np.where(rr < 0.85 * R, 1.0, np.where(rr < 1.12 * R, w_edge, 0.0))
        s = w.sum()
        cu, cv = float((w * uu).sum() / s), float((w * vv).sum() / s)
    return cu, cv, float(2.0 * np.sqrt(s / np.pi))


def crossing(img: np.ndarray, start, direction, *, half_len: float = 3.0, step: float = 0.02,
             method: str = "level") -> float:
    """Position (px along ``direction`` from ``start``) of the 50 % crossing of the profile.

    The profile runs from ``start - half_len * direction`` (one side, level taken over its
    first 1 px) to ``start + half_len * direction`` (other side, level over its last 1 px):
    close to the edge, so that the sky's and the shading's gradients hardly bias the levels
    (the rendered edge ramp is 1 px wide, 3 px once bilinearly sampled).
    ``method="level"``: where the interpolated profile crosses 50 %, off by up to 0.09 px
    with the edge's sub-pixel phase; ``method="area"``: the edge of the step with the same
    integral, which is exact for an area-sampled straight edge at any phase.
    """
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    s = np.arange(-half_len, half_len + step / 2, step)
    p = sample(img, start[0] + s * d[0], start[1] + s * d[1])
    lo, hi = p[s < -half_len + 1].mean(), p[s > half_len - 1].mean()
    f = (p - lo) / (hi - lo)
    if method == "area":
        # the edge of a step from 0 to 1 at e: the integral of (1 - f) from -L to L is e + L
        g = 1.0 - f
        return float(-half_len + step * (g.sum() - 0.5 * (g[0] + g[-1])))
    j = int(np.argmax(f >= 0.5))
    if j == 0:
        return float("nan")
    return float(s[j - 1] + (0.5 - f[j - 1]) / (f[j] - f[j - 1]) * step)


def store_check(img: np.ndarray, tail_uv, axis_dir, length_px: float, radius_px: float,
                cylinder=(0.28, 0.70), stations: int = 15) -> dict:
    """Measure the store against its stated geometry; returns the errors in px (and deg).

    ``tail_uv``, ``axis_dir`` (unit image direction tail -> nose) and ``length_px`` are
    the geometry under test. Measured: the body's two edges at ``stations`` stations along
    the cylinder (fractions of the length) -> midpoints -> the lateral offset of the body's
    midline from the stated axis line (mean, px) and the midline's angle error (deg, line
    fit); the tail and nose tips as the 50 % crossings of the profile along the stated axis
    -> the tail's error along the axis and the length error (px).
    """
    e = np.asarray(axis_dir, float) / np.linalg.norm(axis_dir)
    n = np.array([-e[1], e[0]])
    t0 = np.asarray(tail_uv, float)
    offs, along = [], []
    for frac in np.linspace(cylinder[0], cylinder[1], stations):
        c = t0 + frac * length_px * e
        a = crossing(img, c - radius_px * n, n, method="area")      # edge on the -n side, outside -> inside
        b = crossing(img, c + radius_px * n, -n, method="area")     # edge on the +n side
        offs.append(0.5 * (a - b))
        along.append(frac * length_px)
    offs, along = np.array(offs), np.array(along)
    slope, icpt = np.polyfit(along - along.mean(), offs, 1)
    dt = crossing(img, t0, e, method="area")                        # aft of the tail -> inside the body
    dn = crossing(img, t0 + length_px * e, -e, method="area")       # ahead of the nose -> inside
    return dict(lateral_px=float(offs.mean()), angle_deg=float(np.degrees(np.arctan(slope))),
                tail_along_px=float(dt), length_err_px=float(-dn - dt),
                tail_lateral_px=float(icpt - slope * along.mean()))
