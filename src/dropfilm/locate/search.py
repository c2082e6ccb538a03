"""The store found by its shape: two long parallel limbs, whatever their colour or polarity.

A store is an elongated body of revolution hanging below the aircraft. Whatever its paint
(lighter or darker than the sky, or both along its outline, a specular streak, bands, text) its
silhouette has two long straight limbs a cylinder's diameter apart, parallel to its axis.
The search looks for that shape and nothing else:

1. Edge energy in colour, either sign. On a reduced frame the colour structure tensor
   (Di Zenzo) J = sum over channels of g g^T is formed from luma and two opponent-colour
   channels, so that a grey limb on a blue sky of the same luma is an edge, and a dark limb
   and a light one are alike. The energy of edges running along a direction e is
   sqrt(n^T J n), n the normal to e.
2. The limbs' template. For every axis angle of a fan about the flight direction and every
   apparent size (a geometric series, or a prior's few), two parallel thin segments
   (the cylinder's limbs, at +-b about the axis) are correlated with that energy, and the
   caps' outline with the energy's magnitude. A limb that vanishes against its background
   halves the score but leaves the peak where it is.
3. Candidates. The best peaks over the angles and sizes (apart by a third of a length) are
   the candidates; each is verified by the precise fit (:func:`dropfilm.locate.store.locate_store`),
   and scored by its fit quality and by how well its fitted diameter-to-length ratio agrees with
   the store's (film.toml: the reference area and length). Pylons, wings, a fuselage's lower edge
   and clouds give parallel edges too, but not a capsule of the store's proportions that the
   edge fits hold.

Every candidate is recorded (:class:`dropfilm.locate.candidates.Candidate`) for ``inspect``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from dropfilm.locate import roundel as _roundel
from dropfilm.locate.candidates import Candidate
from dropfilm.locate.store import StorePose

FAN_DEG = 35.0          # the axis within this angle of the flight direction
FAN_STEP_DEG = 4.0       # the global stage's angle step (the candidates are then refined 1 deg apart)
REDUCED_RADIUS_PX = 3.0   # each size is searched on the power-of-two reduction where the store's radius is 3-6 px
MAX_CANDIDATES = 6      # candidates verified by the precise fit, best first
CAP_FRACTION = 0.25     # each cap's length as a fraction of the store's in the template (ellipsoid or ogive)
RATIO_TOLERANCE = 0.3   # the fitted diameter-to-length ratio agrees with film.toml's within this fraction
ALONG_KEPT = 6          # per reduction, the per-angle edge energies kept (the refinement's +-2 deg about one)


@dataclass(frozen=True)
class EdgeEnergy:
    """The colour structure tensor of a reduced frame (Jxx, Jxy, Jyy) and its reduction factor."""

    jxx: np.ndarray
    jxy: np.ndarray
    jyy: np.ndarray
    factor: int

    def along(self, phi_deg: float) -> np.ndarray:
        """The energy of edges running along the image angle phi: sqrt(n^T J n), n the normal."""
        p = np.radians(phi_deg)
        nx, ny = -np.sin(p), np.cos(p)
        # in float32 throughout (a float64 weight would promote the frame-sized sums)
        e = self.jxx * np.float32(nx * nx)
        e += self.jxy * np.float32(2 * nx * ny)
        e += self.jyy * np.float32(ny * ny)
        np.maximum(e, np.float32(0.0), out=e)
        return np.sqrt(e, out=e)

    def magnitude(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.jxx + self.jyy, np.float32(0.0)))


def _channels(gray: np.ndarray, colour: np.ndarray | None, factor: int) -> list[np.ndarray]:
    """Luma, and where the frame is in colour two opponent channels (red-green, blue-yellow), reduced."""
    H, W = gray.shape
    size = (max(W // factor, 8), max(H // factor, 8))
    out = [cv2.resize(gray, size, interpolation=cv2.INTER_AREA)]
    if colour is not None:
        c = cv2.resize(_roundel.float_colour(colour), size, interpolation=cv2.INTER_AREA)
        b, g, r = c[..., 0], c[..., 1], c[..., 2]
        out += [(r - g) * np.float32(0.5), (b - 0.5 * (r + g)) * np.float32(0.5)]
    return out


def edge_energy(gray: np.ndarray, colour: np.ndarray | None, factor: int) -> EdgeEnergy:
    """The reduced frame's colour structure tensor, each channel's gradient by Sobel, lightly smoothed."""
    jxx = jxy = jyy = None
    for ch in _channels(gray, colour, factor):
        gx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=3)
        xx, xy, yy = gx * gx, gx * gy, gy * gy
        jxx = xx if jxx is None else jxx + xx
        jxy = xy if jxy is None else jxy + xy
        jyy = yy if jyy is None else jyy + yy
    smooth = [cv2.GaussianBlur(j, (0, 0), 0.7) for j in (jxx, jxy, jyy)]
    return EdgeEnergy(*smooth, factor=factor)


def _templates(length: float, radius: float, phi_deg: float):
    """The limbs' template (two parallel segments over the cylinder), the caps' outline and the body inside
    the limbs, all of one size."""
    half = int(np.ceil(0.5 * length + radius)) + 3
    limbs = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    caps = np.zeros_like(limbs)
    a = CAP_FRACTION * length
    p = np.radians(phi_deg)
    e = np.array([np.cos(p), np.sin(p)])
    nv = np.array([-e[1], e[0]])
    s = np.linspace(0.0, length, max(int(length * 2), 16))
    hw = np.full_like(s, radius)
    tail, nose = s < a, s > length - a
    hw[tail] = radius * np.sqrt(np.clip(1 - ((a - s[tail]) / a) ** 2, 0, 1))
    hw[nose] = radius * np.sqrt(np.clip(1 - ((s[nose] - (length - a)) / a) ** 2, 0, 1))
    cyl = ~(tail | nose)
    for sgn in (-1, 1):
        pts = half + (s - length / 2)[:, None] * e + (sgn * hw)[:, None] * nv
        for mask, img in ((cyl, limbs), (tail, caps), (nose, caps)):
            q = pts[mask]
            if len(q) >= 2:
                cv2.polylines(img, [np.round(q * 16).astype(np.int32)], False, 1.0, 1, cv2.LINE_AA, shift=4)
    # the body inside the limbs (|n| < 0.5 b over the cylinder)
    inner = np.zeros_like(limbs)
    c0, c1 = half + (a - length / 2) * e, half + (length / 2 - a) * e
    width = max(int(round(radius)), 1)
    cv2.line(inner, tuple(np.round(c0 * 16).astype(int)), tuple(np.round(c1 * 16).astype(int)), 1.0, width,
             cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(limbs, (0, 0), 0.7), cv2.GaussianBlur(caps, (0, 0), 0.7), inner


def _peaks(score: np.ndarray, n: int, min_dist: float):
    """Up to n local maxima of a score map, each at least min_dist from the better ones: [(score, u, v)]."""
    out = []
    s = score.copy()
    r = max(int(min_dist), 1)
    for _ in range(n):
        _, mx, _, loc = cv2.minMaxLoc(s)
        if mx <= 0:
            break
        out.append((float(mx), loc[0], loc[1]))
        cv2.circle(s, loc, r, 0.0, -1)
    return out


class _Levels:
    """The frame's edge energy at each reduction (masked: above the aircraft edge, the roundel), with its
    magnitude and its per-angle energies, computed when first asked for."""

    def __init__(self, gray, colour, exclude_above, exclude_circle):
        self.gray, self.colour = gray, colour
        self.exclude_above, self.exclude_circle = exclude_above, exclude_circle
        self.cache: dict[int, tuple] = {}
        self.lock = threading.Lock()     # the angles of the fan are matched on search_map's threads

    @staticmethod
    def factor(radius: float) -> int:
        return int(np.clip(2 ** np.floor(np.log2(max(radius / REDUCED_RADIUS_PX, 1.0))), 1, 16))

    def get(self, factor: int):
        with self.lock:
            if factor not in self.cache:
                self._compute(factor)
            return self.cache[factor]

    def _compute(self, factor: int) -> None:
        W = self.gray.shape[1]
        en = edge_energy(self.gray, self.colour, factor)
        h, w = en.jxx.shape
        mask = np.ones((h, w), np.float32)
        if self.exclude_above is not None:
            v_mid, slope = self.exclude_above
            vv = (v_mid + slope * (np.arange(w) * factor - W / 2.0)) / factor
            mask *= (np.arange(h)[:, None] > vv[None, :] + 1).astype(np.float32)
        if self.exclude_circle is not None:
            cu, cvv, cr = self.exclude_circle
            cv2.circle(mask, (int(cu / factor), int(cvv / factor)), int(np.ceil(1.2 * cr / factor)) + 1,
                       0.0, -1)
        self.cache[factor] = (en, mask, en.magnitude() * mask, {})

    def along(self, factor: int, phi: float) -> np.ndarray:
        """The energy along ``phi`` at a reduction, the last ALONG_KEPT of them kept (each is a reduced
        frame: kept for every angle, a 1600 x 1200 frame's would take 140 MB)."""
        en, mask, _, along = self.get(factor)
        key = round(phi % 180.0, 6)
        with self.lock:
            got = along.get(key)
        if got is None:
            got = en.along(phi) * mask
            with self.lock:
                if key not in along and len(along) >= ALONG_KEPT:
                    along.pop(next(iter(along)))
                along[key] = got
        return got


def _match(levels: _Levels, L: float, b: float, phi: float, window=None):
    """The shape's score map (limbs' mean energy plus half the caps', each less its window's mean: a
    clutter's level cancels, and a long and a short template score alike on a true match), over the whole
    reduced frame or over ``window`` (u0, v0, u1, v1 in reduced px, for the template's corner). Returns
    (score map, template shape, factor, (u0, v0)) or None where the template does not fit."""
    factor = levels.factor(b)
    _, mask, mag, _ = levels.get(factor)
    along = levels.along(factor, phi)
    limbs, caps, _ = _templates(L / factor, b / factor, phi)
    th, tw = limbs.shape
    h, w = mask.shape
    u0, v0, u1, v1 = (0, 0, w - tw + 1, h - th + 1) if window is None else window
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - tw + 1), min(v1, h - th + 1)
    if u1 <= u0 or v1 <= v0:
        return None
    sl = (slice(v0, v1 + th - 1), slice(u0, u1 + tw - 1))
    out = None
    for img, t, k in ((along[sl], limbs, 1.0), (mag[sl], caps, 0.5)):
        tz = t - t.mean()
        # (correlation with the zero-mean template is TM_CCOEFF, without its window sums: 1.5x faster)
        r = cv2.matchTemplate(img, tz, cv2.TM_CCORR) * np.float32(k / max(float(np.sum(tz * t)), 1e-6))
        out = r if out is None else out + r
    return out, (th, tw), factor, (u0, v0)


def _centre(loc, shape, factor, corner) -> np.ndarray:
    c = np.array([corner[0] + loc[0] + (shape[1] - 1) / 2.0, corner[1] + loc[1] + (shape[0] - 1) / 2.0])
    return c * factor + (factor - 1) / 2.0


def _refine(levels: _Levels, cand, size_steps: int):
    """A candidate refined locally: the best score over sizes 4 % apart (+-size_steps) and angles 1 deg
    apart (+-2) within a few reduced pixels of where it was found."""
    sc0, c0, phi0, L0, b0 = cand
    best = cand
    for k in range(-size_steps, size_steps + 1):
        L, b = L0 * 1.04 ** k, b0 * 1.04 ** k
        factor = levels.factor(b)
        for phi in phi0 + np.arange(-2.0, 2.5, 1.0):
            limbs_half = int(np.ceil(0.5 * L / factor + b / factor)) + 3
            cu, cvv = (c0 - (factor - 1) / 2.0) / factor - limbs_half
            reach = int(np.ceil(max(b / factor, 2.0))) + 2
            got = _match(levels, L, b, phi, (int(cu) - reach, int(cvv) - reach, int(cu) + reach + 2,
                                             int(cvv) + reach + 2))
            if got is None:
                continue
            r, shape, f, corner = got
            _, mx, _, loc = cv2.minMaxLoc(r)
            if mx > best[0]:
                best = (float(mx), _centre(loc, shape, f, corner), phi, L, b)
    return best


def find_candidates(gray: np.ndarray, colour: np.ndarray | None, *, sizes: list[tuple[float, float]],
                    flying_left: bool, exclude_above=None, exclude_circle=None,
                    n: int = MAX_CANDIDATES) -> list[tuple[float, StorePose]]:
    """Store poses whose two limbs and caps the frame's edge energy holds best, best first, with their
    scores (rough poses: to be verified by the precise fit). ``sizes``: (length, radius) px to try, a prior's
    one or a series (searched at every other size of a long series, then refined locally between them).
    ``exclude_above``: the aircraft's reference edge (v_mid, slope): nothing above it is the store.
    ``exclude_circle``: (u, v, r) of the roundel."""
    levels = _Levels(gray, colour, exclude_above, exclude_circle)
    base = 180.0 if flying_left else 0.0
    phis = [base + d for d in np.arange(-FAN_DEG, FAN_DEG + 1e-9, FAN_STEP_DEG)]
    coarse = sizes if len(sizes) <= 3 else sizes[::2]
    # a series is refined between its searched sizes; a prior's size is kept (the fit's ends settle it)
    ratio = (sizes[1][0] / sizes[0][0]) ** 2 if len(sizes) > 3 else 1.0
    size_steps = int(np.ceil(np.log(ratio) / np.log(1.04) / 2)) if ratio > 1 else 0

    def one_angle(phi):
        out = []
        for L, b in coarse:
            got = _match(levels, L, b, phi)
            if got is None:
                continue
            r, shape, factor, corner = got
            for sc, pu, pv in _peaks(r, 3, b / factor):
                out.append((sc, _centre((pu, pv), shape, factor, corner), phi, L, b))
        return out

    for factor in sorted({levels.factor(b) for _, b in coarse}):
        levels.get(factor)
    # (angle outer: one angle's energies at a time, see _Levels.along; the angles on search_map's threads,
    # their candidates in the order of the angles, as one by one)
    found = [f for part in _roundel.search_map(one_angle, phis) for f in part]
    found.sort(key=lambda f: -f[0])
    kept: list[tuple] = []
    for f in found:
        # one candidate per place: another within a radius across its axis and a third of its length along
        # it is the same (two stacked bodies, a store under its pylon, stay two candidates)
        if all(not _same_place(f, k) for k in kept):
            kept.append(f)
        if len(kept) >= n:
            break
    refined = sorted((_refine(levels, f, size_steps) for f in kept), key=lambda f: -f[0])
    poses = []
    for sc, c, phi, L, b in refined:
        e = np.array([np.cos(np.radians(phi)), np.sin(np.radians(phi))])
        tail = c - 0.5 * L * e
        poses.append((sc, StorePose(tail_u=float(tail[0]), tail_v=float(tail[1]), phi_deg=float(phi),
                                    length=float(L), radius=float(b), tail_a=CAP_FRACTION * L,
                                    nose_a=CAP_FRACTION * L)))
    return poses


def _same_place(f, k) -> bool:
    e = np.array([np.cos(np.radians(k[2])), np.sin(np.radians(k[2]))])
    d = f[1] - k[1]
    return abs(float(d @ e)) < 0.3 * min(f[3], k[3]) and abs(float(d[0] * e[1] - d[1] * e[0])) < min(f[4], k[4])


def candidate_of(score: float, pose: StorePose, *, accepted: bool = False, reason: str = "") -> Candidate:
    return Candidate(kind="store", u=pose.tail_u, v=pose.tail_v, size_px=pose.length, score=float(score),
                     accepted=accepted, reason=reason, phi_deg=pose.phi_deg, radius_px=pose.radius)


def ratio_agreement(pose: StorePose, d_over_l: float) -> float:
    """How well a fitted pose's diameter-to-length ratio matches the store's: 1 at equality, falling as a
    Gaussian of the relative difference (RATIO_TOLERANCE at one standard deviation)."""
    got = 2.0 * pose.radius / max(pose.length, 1e-9)
    return float(np.exp(-0.5 * ((got / d_over_l - 1.0) / RATIO_TOLERANCE) ** 2))
