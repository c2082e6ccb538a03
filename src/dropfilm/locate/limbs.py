"""The store's two limbs, found as lines parallel to its axis before the precise edge fit.

A store's paint, markings and lighting put edges inside its silhouette that can be stronger than
the silhouette itself: a dark stripe along a metal tank, a specular streak, a band's edge, a
stencil. The per-column edge fit (:mod:`.store`) takes the edge nearest to where it is told to
look, so it must be told where the limb is. Here the frame is sampled along the store's
middle (the stretch of the body that is cylinder on any store: behind the longest nose and
ahead of the longest tail and fins) into a strip whose rows are offsets across the axis; the
strip's derivative across the axis, as the median over the stretch, is the evidence for a line
parallel to the axis: a band or a stencil covers part of the stretch and does not move the
median, while the limbs and long stripes do. Of those lines, the limbs are the widest pair
that lies about symmetrically about the axis: the silhouette encloses every marking painted
on the body.

A limb can vanish against what is behind it (a light store against white cloud, the pylon at
release): then only one line is found, and the caller is told (:attr:`Limbs.one_sided`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.signal import find_peaks

# the stretch of the body sampled, as fractions of the length from the tail: the cylinder lies
# within it on any store (caps up to 0.37 of the length at the nose and 0.30 at the tail, fin
# roots up to 0.33 from the tail)
STRETCH = (0.34, 0.62)
STEP_N = 0.5               # px between the strip's rows (across the axis)
SMOOTH_N = 0.8             # px: the strip smoothed across the axis before its derivative
SMOOTH_S = 2.0             # px: ... and along it
MIN_SNR = 6.0              # a line's median derivative, at least this many of its standard errors
MIN_SHARE = 0.06           # ... and at least this fraction of the strongest line's
OUTER_REACH = 2.0          # lines are looked for out to this many times the largest radius looked for
MIN_PROMINENCE = 0.5       # ... standing this fraction of itself above the derivative beside it (a step, not a ramp)


@dataclass(frozen=True)
class Limbs:
    """Offsets (px, along n = (-e_v, e_u) from the pose's axis) of the limbs on its negative and positive
    side, and the sign of the frame's derivative along n at each; an offset is None where that limb
    was not found (its sign then 0)."""

    neg: float | None
    pos: float | None
    neg_sign: float = 0.0
    pos_sign: float = 0.0
    inside_wider: bool = False     # none taken: a wider pair of lines about the same axis encloses the range

    @property
    def one_sided(self) -> bool:
        return (self.neg is None) != (self.pos is None)

    @property
    def found(self) -> bool:
        return self.neg is not None and self.pos is not None

    def image_sides(self, e) -> tuple[bool, bool]:
        """Whether the (upper, lower) limb in the image was found, for an axis direction ``e``: n points
        down the image where the axis points right."""
        down, up = (self.pos, self.neg) if e[0] > 0 else (self.neg, self.pos)
        return up is not None, down is not None

    @property
    def radius(self) -> float:
        return 0.5 * (self.pos - self.neg)

    @property
    def centre(self) -> float:
        return 0.5 * (self.pos + self.neg)


def _strip(gray: np.ndarray, pose, s0: float, s1: float, nmax: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame sampled at s in [s0, s1) along the pose's axis (1 px apart) and n in [-nmax, nmax] across it
    (STEP_N apart): (strip (n, s), n)."""
    from dropfilm.locate.store import _axis_points      # (here: store imports this module)
    s = np.arange(s0, s1, 1.0)
    n = np.arange(-nmax, nmax + 0.5 * STEP_N, STEP_N)
    mu, mv = _axis_points(pose, s[None, :], n[:, None])
    strip = cv2.remap(np.asarray(gray, np.float32), mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return strip, n


def line_profile(gray: np.ndarray, pose, nmax: float):
    """(n, median derivative along n, its standard error) over the body's middle stretch."""
    L = pose.length
    strip, n = _strip(gray, pose, STRETCH[0] * L, STRETCH[1] * L, nmax)
    sm = cv2.GaussianBlur(strip, (0, 0), sigmaX=SMOOTH_S, sigmaY=SMOOTH_N / STEP_N)
    G = np.gradient(sm, axis=0) / STEP_N
    prof = np.median(G, axis=1)
    # the median's standard error from the spread along the stretch; neighbouring samples along it are
    # correlated over about the smoothing's reach, which leaves fewer independent ones
    n_eff = max(G.shape[1] / (2.5 * SMOOTH_S), 1.0)
    se = 1.2533 * 1.4826 * np.median(np.abs(G - prof[:, None]), axis=1) / np.sqrt(n_eff)
    return n, prof, se


def _lines(n, prof, se):
    """Offsets and signs of the lines parallel to the axis: prominent extrema of the median derivative."""
    a = np.abs(prof)
    peaks, props = find_peaks(a, prominence=0.0)
    if len(peaks) == 0:
        return np.array([]), np.array([])
    top = float(np.max(a[peaks]))
    keep = ((a[peaks] >= MIN_SNR * np.maximum(se[peaks], 1e-9)) & (a[peaks] >= MIN_SHARE * top)
            & (props["prominences"] >= MIN_PROMINENCE * a[peaks]))
    k = peaks[keep]
    # sub-sample offset: the parabola through the extremum and its neighbours
    off = []
    for i in k:
        if 0 < i < len(a) - 1:
            d = a[i - 1] - 2 * a[i] + a[i + 1]
            off.append(n[i] + (0.5 * (a[i - 1] - a[i + 1]) / d * STEP_N if d < 0 else 0.0))
        else:
            off.append(n[i])
    return np.array(off), np.sign(prof[k])


def find_limbs(gray: np.ndarray, pose, radius_lo: float, radius_hi: float, symmetry: float) -> Limbs:
    """The store's limbs near ``pose``: the widest pair of lines parallel to its axis, one on each side,
    at distances in [radius_lo, radius_hi] whose mid-line is within ``symmetry`` px of the axis; else
    the single such line on one side nearest in size to the middle of that range (a limb lost against
    its background); else none. None either where a wider such pair (out to OUTER_REACH times
    ``radius_hi``) encloses the range: the body there is larger than the pose says."""
    reach = OUTER_REACH * radius_hi
    n, prof, se = line_profile(gray, pose, reach + symmetry + 3.0)
    off, sg = _lines(n, prof, se)
    neg = [(o, s) for o, s in zip(off, sg) if radius_lo - symmetry <= -o <= reach + symmetry]
    pos = [(o, s) for o, s in zip(off, sg) if radius_lo - symmetry <= o <= reach + symmetry]
    pairs = [(p - q, q, p, qs, ps) for q, qs in neg for p, ps in pos
             if abs(0.5 * (p + q)) <= symmetry and radius_lo <= 0.5 * (p - q) <= reach]
    if pairs and 0.5 * max(pairs)[0] > radius_hi:
        # a wider pair about the same axis: the pose lies inside a larger body (a wrong size prior's
        # search has found a part of the store), whose limbs these are not
        return Limbs(neg=None, pos=None, inside_wider=True)
    neg = [(o, s) for o, s in neg if -o <= radius_hi + symmetry]
    pos = [(o, s) for o, s in pos if o <= radius_hi + symmetry]
    if pairs:
        _, q, p, qs, ps = max(pairs)
        return Limbs(neg=float(q), pos=float(p), neg_sign=float(qs), pos_sign=float(ps))
    mid = 0.5 * (radius_lo + radius_hi)
    singles = [(abs(abs(o) - mid), o, s) for o, s in neg + pos if radius_lo <= abs(o) <= radius_hi]
    if singles:
        _, o, s = min(singles)
        return Limbs(neg=float(o), pos=None, neg_sign=float(s)) if o < 0 else \
            Limbs(neg=None, pos=float(o), pos_sign=float(s))
    return Limbs(neg=None, pos=None)
