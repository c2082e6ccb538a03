"""The roundel: found by multi-scale template matching, refined to subpixel by a circle fit.

Search (first frame, or recovery): the frame is reduced (INTER_AREA) and its
gradient magnitude correlated (``cv2.matchTemplate``, TM_CCOEFF_NORMED) with the
gradient magnitude of a concentric-ring template (:class:`RoundelModel`, or the
user's template image) over a geometric series of scales. Working on gradients
makes the match independent of the rings' colours and of the exposure.

Refinement: every ring edge is a circle about one centre. Edge points are found
along image rows (where the circle's normal is within 45 deg of u) and columns
(elsewhere) by erf-step fits of the raw pixels (no interpolation), and the
centre and each ring's radius come from a robust geometric least-squares fit of
concentric circles. The apparent diameter is twice the outer ring radius.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from dropfilm.locate.edges import fit_erf_edges, median


@dataclass(frozen=True)
class RoundelModel:
    """Ring edges as fractions of the outer radius (outer first)."""

    ring_fractions: tuple[float, ...] = (1.0, 2.0 / 3.0, 1.0 / 3.0)


@dataclass(frozen=True)
class RoundelFit:
    """A refined roundel: centre (u, v) px, outer diameter px, per-coordinate sigma px."""

    u: float
    v: float
    diameter: float
    sigma: float
    sigma_diameter: float
    quality: float
    radii: tuple[float, ...]
    n_points: int
    blur: float
    snr: float
    outer_diameter: float = float("nan")     # the outer ring's alone (``diameter`` may combine the rings)
    sigma_outer: float = float("nan")
    ring_chi2: float = float("nan")          # combine_rings: the rings' disagreement, chi-square per dof
    weights: tuple = ()                      # per ring, its colour projection's weights or None (luma)


@dataclass(frozen=True)
class RoundelFailure:
    reason: str

    def __bool__(self) -> bool:
        return False


def _edge_image(img: np.ndarray) -> np.ndarray:
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.magnitude(gx, gy)


# BGR -> (luma (Rec. 601, as frames.to_gray), red-green, blue-yellow), the opponent channels at half weight
_OPPONENT = np.array([[0.114, 0.587, 0.299], [0.0, -0.5, 0.5], [0.5, -0.25, -0.25]], np.float32)


def _colour_edge_image(gray_small: np.ndarray, colour_small: np.ndarray) -> np.ndarray:
    """The gradient magnitude of luma and two opponent colour channels together (the square root of the
    colour structure tensor's trace): a ring boundary between two colours of one luma has an edge here.
    ``colour_small``: float BGR in [0, 1], the size of ``gray_small``."""
    # the three channels' gradients by one Sobel each way of the BGR image, mixed into luma's and the
    # opponent channels' (linear), their squares summed over the channels
    gx = cv2.transform(cv2.Sobel(colour_small, cv2.CV_32F, 1, 0, ksize=3), _OPPONENT)
    gy = cv2.transform(cv2.Sobel(colour_small, cv2.CV_32F, 0, 1, ksize=3), _OPPONENT)
    sq = cv2.add(cv2.multiply(gx, gx), cv2.multiply(gy, gy))
    return cv2.sqrt(cv2.transform(sq, np.ones((1, 3), np.float32)))


def ring_template(radius_px: float, model: RoundelModel) -> np.ndarray:
    """Gradient-magnitude template of the model's rings (thin circles), float32, square."""
    half = int(np.ceil(radius_px * 1.15)) + 2
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float32)
    r = np.hypot(xx, yy)
    t = np.zeros_like(r)
    for f in model.ring_fractions:
        t += np.exp(-0.5 * ((r - f * radius_px) / 0.8) ** 2)
    return t


# The scales of a whole-frame search are independent matchTemplate calls (which release
# the GIL): with OpenCV's thread pool on (cv2.getNumThreads() > 1, i.e. not in a batch
# worker, which runs one thread) they are spread over this many threads. The result is
# the same as a sequential search: the scales are compared in the same order.
SEARCH_THREADS = 2


def search_map(fn, items) -> list:
    """``fn`` over ``items``, on SEARCH_THREADS threads where OpenCV's are on; the results in the order
    of ``items``, as one by one (the whole-frame searches' independent matchTemplate calls)."""
    items = list(items)
    threads = SEARCH_THREADS if cv2.getNumThreads() > 1 else 1
    if threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dropfilm-search") as pool:
            return list(pool.map(fn, items))
    return [fn(i) for i in items]


def coarse_to_fine(fn, n: int) -> dict:
    """``fn`` (index -> (score, ...) or None) over every other index of ``range(n)``, then over the
    two beside the best of those (a whole-frame search's scales or angles, whose match falls off
    smoothly over neighbouring ones: the best of all is taken to lie beside the best of half; on 18
    rendered films every trajectory.csv came out byte-identical to the full search). Index -> result,
    the indices evaluated only, each list on :func:`search_map`'s threads."""
    coarse = list(range(0, n, 2))
    found = dict(zip(coarse, search_map(fn, coarse)))
    k_best = max((k for k in coarse if found[k] is not None), key=lambda k: found[k][0], default=None)
    if k_best is not None:
        fine = [k for k in (k_best - 1, k_best + 1) if 0 <= k < n]
        found.update(zip(fine, search_map(fn, fine)))
    return found


def weighted_match(edges: np.ndarray, tmpl: np.ndarray, *, with_score: bool = False):
    """A template's normalised correlation with an edge image, weighted by the edge strength under it
    (so that faint texture, sky or clouds, that happens to correlate cannot win): the best weighted
    score, its (u, v) corner and the unweighted correlation map (and, ``with_score``, the weighted map and the
    edge strength map)."""
    res = cv2.matchTemplate(edges, tmpl, cv2.TM_CCOEFF_NORMED)
    strength = cv2.matchTemplate(edges, tmpl / tmpl.sum(), cv2.TM_CCORR)
    score = res * np.sqrt(np.maximum(strength, 0.0))
    _, mx, _, loc = cv2.minMaxLoc(score)
    return (mx, loc, res, score, strength) if with_score else (mx, loc, res)


SEARCH_PLACES = 8     # places a whole-frame roundel search returns for verification (keep_others)
SHAPE_PLACES = 4      # ... and the places best correlated in shape alone (of each scale's best two), of edges at least
SHAPE_STRENGTH = 2.0  # ... this many times the frame's median edge strength, with a correlation above
SHAPE_MIN_NCC = 0.3
ONE_CIRCLE = RoundelModel(ring_fractions=(1.0,))
CLEAR_EVIDENCE = 80.0  # a place with this much ring evidence (three boundaries well above the noise) is the roundel:
                       # the second search, by one circle's template, is not needed


def search_roundel(gray: np.ndarray, *, model: RoundelModel = RoundelModel(), radius_range=(8.0, 200.0),
                   template: np.ndarray | None = None, step: float = 1.1, keep_others: bool = False,
                   pyramid: dict | None = None, colour: np.ndarray | None = None):
    """Find the roundel in a whole frame: returns (u, v, radius_px, score) or RoundelFailure; with
    ``keep_others`` a list of up to SEARCH_PLACES such tuples, best first, one per place.
    ``pyramid``: a dict in which the frame's edge images per reduction are kept for another search of
    the same frame. ``colour``: the frame in colour (any dtype), whose colour edges are searched as well
    as luma's (:func:`_colour_edge_image`).

    ``template``: a user's grey roundel image (cropped to the outer ring; its
    outer radius is taken as half its width).
    """
    H, W = gray.shape
    user = None
    if template is not None:
        user = _edge_image(np.asarray(template, np.float32))
        user_r = template.shape[1] / 2.0
    scales: list[tuple[float, int]] = []
    r = radius_range[0]
    # (no reduction below 8 px a side: a frame too small for the roundel searched has no roundel to find)
    top = int(np.clip(np.floor(np.log2(max(min(H, W) / 8.0, 1.0))), 0, 4))
    while r <= radius_range[1] * 1.0001:
        # each scale is searched on a reduction where the roundel is 5-10 px in radius
        scales.append((r, int(2 ** np.clip(np.floor(np.log2(max(r / 5.0, 1.0))), 0, top))))
        r *= step

    in_colour = colour is not None and user is None and colour.ndim == 3
    full = float_colour(colour) if in_colour and any(f not in (pyramid or {}) for f in
                                                     {f for _, f in scales}) else None

    def edges_at(f: int) -> np.ndarray:
        small = cv2.resize(gray, (W // f, H // f), interpolation=cv2.INTER_AREA) if f > 1 else gray
        if full is None:
            return _edge_image(small)
        c = cv2.resize(full, (W // f, H // f), interpolation=cv2.INTER_AREA) if f > 1 else full
        return _colour_edge_image(np.asarray(small, np.float32), c)

    def match(r: float, edges: np.ndarray, f: int):
        """The best (score, u, v, r) of one scale, or None (template too big, weak match)."""
        rs = r / f
        if user is not None:
            size = int(round(user.shape[1] * rs / user_r)) | 1
            tmpl = cv2.resize(user, (size, size), interpolation=cv2.INTER_AREA)
        else:
            tmpl = ring_template(rs, model)
        if not (tmpl.shape[0] < edges.shape[0] and tmpl.shape[1] < edges.shape[1]):
            return None
        mx, loc, res, score, strength = weighted_match(edges, tmpl, with_score=True)
        if not res[loc[1], loc[0]] > 0.2:
            return None
        cu = (loc[0] + (tmpl.shape[1] - 1) / 2.0) * f + (f - 1) / 2.0
        cv = (loc[1] + (tmpl.shape[0] - 1) / 2.0) * f + (f - 1) / 2.0
        if not keep_others:
            return mx, cu, cv, r
        # the scale's next best places too (a stencil's letter or a rivet can outscore a faint roundel)
        others = []
        for _ in range(SEARCH_PLACES - 1):
            cv2.circle(score, loc, max(int(rs), 2), 0.0, -1)
            _, m2, _, loc = cv2.minMaxLoc(score)
            if m2 <= 0 or not res[loc[1], loc[0]] > 0.2:
                break
            others.append((m2, (loc[0] + (tmpl.shape[1] - 1) / 2.0) * f + (f - 1) / 2.0,
                           (loc[1] + (tmpl.shape[0] - 1) / 2.0) * f + (f - 1) / 2.0, r))
        # and the places most like the rings in shape, whatever their contrast (a dark marking on a dark
        # fuselage is outscored by every stencil's strong edges): where the edges are above the frame's
        # typical level, so that a flat patch's correlation with its grain does not count
        shape = np.where(strength > SHAPE_STRENGTH * float(np.median(strength)), res, -1.0).astype(np.float32)
        for _ in range(SHAPE_PLACES):
            _, m2, _, loc = cv2.minMaxLoc(shape)
            if not m2 > SHAPE_MIN_NCC:
                break
            cv2.circle(shape, loc, max(int(rs), 2), -1.0, -1)
            others.append((float(score[loc[1], loc[0]]), (loc[0] + (tmpl.shape[1] - 1) / 2.0) * f + (f - 1) / 2.0,
                           (loc[1] + (tmpl.shape[0] - 1) / 2.0) * f + (f - 1) / 2.0, r, float(m2)))
        return mx, cu, cv, r, others

    levels = sorted({f for _, f in scales})
    pyramid = {} if pyramid is None else pyramid
    missing = [f for f in levels if f not in pyramid]
    pyramid.update(zip(missing, search_map(edges_at, missing)))
    found = coarse_to_fine(lambda k: match(scales[k][0], pyramid[scales[k][1]], scales[k][1]), len(scales))
    best = (-2.0, 0.0, 0.0, 0.0)
    for k in sorted(found):             # in the order of the scales, as a sequential search
        cand = found[k]
        if cand is not None and cand[0] > best[0]:
            best = cand
    if best[0] <= 0.0:
        return RoundelFailure("no-roundel")
    if keep_others:
        pool = [c[:4] for c in found.values() if c is not None]
        pool += [o for c in found.values() if c is not None for o in c[4]]

        def one_per_place(items, limit, kept=()):
            kept = list(kept)
            out: list[tuple] = []
            for c in items:      # one per place: the best scale of each
                if all(np.hypot(c[1] - k[1], c[2] - k[2]) > 0.5 * min(c[3], k[3]) for k in kept):
                    kept.append(c)
                    out.append(c)
                    if len(out) >= limit:
                        break
            return out

        by_score = one_per_place(sorted((c[:4] for c in pool), key=lambda c: -c[0]), SEARCH_PLACES)
        # then the places best in shape alone (of every scale's), where not among those already
        by_shape = one_per_place(sorted((c for c in pool if len(c) == 5), key=lambda c: -c[4]), SHAPE_PLACES,
                                 kept=by_score)
        return [(c[1], c[2], c[3], c[0]) for c in by_score + by_shape]
    return best[1], best[2], best[3], best[0]


def ring_fractions_from_profile(gray: np.ndarray, u: float, v: float, radius: float,
                                max_rings: int = 4) -> tuple[tuple[float, ...], float]:
    """The ring edges seen in the azimuthally averaged radial profile about (u, v).

    ``gray``: a grey frame, or a float colour frame (H, W, 3), where an edge is the size of the colour step.

    Returns (fractions of the outer edge radius, outer edge radius px). Only edges
    at least 5 px from the centre and a fifth as strong as the strongest are kept.
    """
    rr = np.arange(0.0, PROFILE_REACH * radius, 0.25, dtype=np.float32)   # the search may have matched an inner ring
    ang = np.linspace(0, 2 * np.pi, 128, endpoint=False, dtype=np.float32)
    mx = (u + rr[None, :] * np.cos(ang)[:, None]).astype(np.float32)
    my = (v + rr[None, :] * np.sin(ang)[:, None]).astype(np.float32)
    samples = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = samples.mean(axis=0)
    if prof.ndim == 1:
        d = np.abs(np.gradient(cv2.GaussianBlur(prof[None, :].astype(np.float64), (0, 0), 2.0)[0]))
    else:
        # colour: the size of the colour step (Euclidean over the channels), so that a boundary between two
        # colours of one luma (a saffron ring on a grey fuselage) counts as the edge it is
        sm = cv2.GaussianBlur(prof[None, :, :].astype(np.float64), (0, 0), 2.0)[0]
        d = np.sqrt(np.sum(np.gradient(sm, axis=0) ** 2, axis=1))
    peaks = [i for i in range(1, len(d) - 1) if d[i] >= d[i - 1] and d[i] > d[i + 1] and rr[i] >= 5.0]
    if not peaks:
        return (1.0,), radius
    strongest = max(d[i] for i in peaks)
    z = _ring_consistency(samples)
    keep: list[int] = []
    # a boundary a fifth as strong as the strongest, or one of any contrast that every sector of the circle
    # sees alike (a low-visibility ring, an outer ring of nearly the fuselage's shade)
    for i in sorted((i for i in peaks if d[i] >= strongest / 5.0 or z[i] >= RING_MIN_Z), key=lambda i: -d[i]):
        # one edge per ring boundary: a noisy profile has twin peaks on a blurred edge
        if all(abs(rr[i] - rr[j]) >= max(5.0, 0.12 * radius) for j in keep) and len(keep) < max_rings:
            keep.append(i)
    radii = sorted((float(rr[i]) for i in keep), reverse=True)
    outer = radii[0]
    return tuple(r / outer for r in radii), outer


PROFILE_REACH = 2.2   # the rings are looked for out to this many times the radius the search matched (one circle's
                      # template matches an inner ring as readily as the outer: 0.6 m outside 0.46 m is 1.3x)
RING_SECTORS = 16     # a ring boundary's consistency is judged over this many sectors of the circle
RING_MIN_Z = 12.0     # ... its sectors' mean step over the mean's standard error, at least (a panel line or a
                      # stencil crossing the circle is one sector's step, the fuselage's shading none's)


def _ring_consistency(samples: np.ndarray) -> np.ndarray:
    """Per radius, how consistently the sectors of the circle see a step there: the sectors' radial
    derivatives (projected, for colour, on their mean's direction) averaged, over their standard error."""
    n_ang = samples.shape[0] - samples.shape[0] % RING_SECTORS
    sec = samples[:n_ang].reshape(RING_SECTORS, n_ang // RING_SECTORS, *samples.shape[1:]).mean(axis=1)
    sec = sec.astype(np.float64)
    if sec.ndim == 2:
        sec = sec[..., None]
    sm = np.stack([cv2.GaussianBlur(np.ascontiguousarray(sec[..., c]), (0, 0), sigmaX=2.0, sigmaY=1e-3)
                   for c in range(sec.shape[2])], axis=-1)
    d = np.gradient(sm, axis=1)                                   # (sectors, radii, channels)
    mean = d.mean(axis=0)
    unit = mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    proj = np.einsum("src,rc->sr", d, unit)
    se = proj.std(axis=0, ddof=1) / np.sqrt(RING_SECTORS)
    return proj.mean(axis=0) / np.maximum(se, 1e-12)


EVIDENCE_REACH = 1.7    # ... looked for out to this many times the matched radius (farther, a stencil's lines and
                        # the fuselage's edges, crossed in most sectors, pass for rings)
RING_EVIDENCE_Z = 6.0   # a ring boundary, for the roundel's verification: its step this many times the noise
                        # in the median sector of the circle (either sign: a fuselage shaded across the roundel
                        # turns an outer ring of its mean shade lighter on one side, darker on the other)


def ring_evidence(img: np.ndarray, u: float, v: float, radius: float) -> tuple[float, int]:
    """How much a place looks like a roundel: the concentric boundaries about (u, v) out to EVIDENCE_REACH ``radius``
    that most sectors of the circle see at the same radius (a letter, a rivet, a cloud or a panel corner
    has one or none), as (the sum of their strengths, capped at 40 each, over the best four; their number).
    ``img``: grey, or float colour (H, W, 3)."""
    rr = np.arange(0.0, EVIDENCE_REACH * radius, 0.5, dtype=np.float32)
    ang = np.linspace(0, 2 * np.pi, 128, endpoint=False, dtype=np.float32)
    mx = (u + rr[None, :] * np.cos(ang)[:, None]).astype(np.float32)
    my = (v + rr[None, :] * np.sin(ang)[:, None]).astype(np.float32)
    samples = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    if samples.ndim == 2:
        samples = samples[..., None]
    sec = samples.reshape(RING_SECTORS, -1, len(rr), samples.shape[2]).mean(axis=1)
    sm = np.stack([cv2.GaussianBlur(np.ascontiguousarray(sec[..., c]), (0, 0), sigmaX=1.0, sigmaY=1e-3)
                   for c in range(sec.shape[2])], axis=-1)
    d = np.linalg.norm(np.gradient(sm, axis=1), axis=2)                  # (sectors, radii)
    noise = 1.4826 * np.median(np.abs(d - np.median(d, axis=1, keepdims=True)), axis=1) + 1e-9
    zz = np.median(d / noise[:, None], axis=0)
    peaks = [i for i in range(1, len(zz) - 1) if zz[i] >= zz[i - 1] and zz[i] > zz[i + 1]
             and rr[i] >= 3.0 and zz[i] >= RING_EVIDENCE_Z]
    kept: list[int] = []
    for i in sorted(peaks, key=lambda i: -zz[i]):
        if all(abs(rr[i] - rr[j]) >= max(3.0, 0.12 * radius) for j in kept):
            kept.append(i)
    # a ring's boundary is seen by every sector, a line's, an arc's or a letter's by some: each boundary
    # counts as strong as its weakest quarter of the sectors sees it (within a few per cent of its radius,
    # for the search's centre is known to a reduced pixel), and not at all where that is under the threshold
    zs = d / noise[:, None]
    w = max(2, int(np.ceil(0.06 * radius / 0.5)))
    strength = []
    for i in kept:
        z25 = float(np.percentile(zs[:, max(i - w, 0):i + w + 1].max(axis=1), 25))
        if z25 >= RING_EVIDENCE_Z:
            strength.append(min(z25, 40.0))
    n = len(strength)
    return float(sum(sorted(strength, reverse=True)[:4])), n


def _circle_points(img: np.ndarray, u: float, v: float, radius: float, half: int, step: int):
    """Edge samples on one circle: row profiles where the normal is near u, column profiles elsewhere.

    Returns (profiles (E, 2*half+1), fixed coordinate (E,), start (E,), along_u (E,) bool).
    """
    H, W = img.shape
    k = np.arange(-int(radius / np.sqrt(2.0)), int(radius / np.sqrt(2.0)) + 1, step)
    out = []
    for along_u, (c_fix, c_var, size_fix) in ((True, (v, u, H)), (False, (u, v, W))):
        fix = np.rint(c_fix).astype(int) + k
        off = np.sqrt(np.maximum(radius**2 - (fix - c_fix) ** 2, 0.0))
        for sgn in (-1.0, 1.0):
            centre = c_var + sgn * off
            start = np.rint(centre).astype(int) - half
            lim = W if along_u else H
            ok = (fix >= 0) & (fix < size_fix) & (start >= 0) & (start + 2 * half < lim)
            fx, st = fix[ok], start[ok]
            idx = st[:, None] + np.arange(2 * half + 1)[None, :]
            prof = img[fx[:, None], idx] if along_u else img[idx, fx[:, None]]
            if sgn < 0:
                prof = prof[:, ::-1]  # always scan outward: inside -> outside
            out.append((prof, fx.astype(float), st.astype(float), np.full(len(fx), along_u), np.full(len(fx), sgn)))
    prof = np.concatenate([o[0] for o in out])
    return (prof, np.concatenate([o[1] for o in out]), np.concatenate([o[2] for o in out]),
            np.concatenate([o[3] for o in out]), np.concatenate([o[4] for o in out]))


LUMA_BGR = np.array([0.114, 0.587, 0.299], np.float32)   # Rec. 601, as frames.to_gray
RING_COLOUR_GAIN = 1.5   # a ring boundary is fitted in its colour projection where that beats luma's contrast over
                         # the noise by this factor (a boundary of two colours of one luma); else in luma, which a
                         # neutral or strongly shaded marking (dark blue on light grey: ~1.0) keeps


def float_colour(colour: np.ndarray, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """A colour frame's (or its box (u0, v0, u1, v1)'s) BGR channels as float32 in [0, 1]."""
    from dropfilm.frames import full_scale
    part = colour if box is None else colour[box[1]:box[3], box[0]:box[2]]
    return np.multiply(part[..., :3], np.float32(1.0 / full_scale(colour.dtype)), dtype=np.float32)


def _circle_colour(colour: np.ndarray, u: float, v: float, r: float, n: int = 96) -> np.ndarray:
    """The median colour (3,) on the circle of radius r about (u, v) (bilinear samples)."""
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    mx = (u + r * np.cos(ang)).astype(np.float32)[None, :]
    my = (v + r * np.sin(ang)).astype(np.float32)[None, :]
    return np.median(cv2.remap(colour, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0], axis=0)


def _colour_box(colour: np.ndarray, u: float, v: float, reach: float):
    """The float colour of the box reaching ``reach`` px about (u, v), and the box's corner (u0, v0)."""
    H, W = colour.shape[:2]
    m = int(np.ceil(reach)) + 2
    u0, v0 = min(max(int(u) - m, 0), W - 1), min(max(int(v) - m, 0), H - 1)
    box = (u0, v0, min(int(u) + m + 2, W), min(int(v) + m + 2, H))
    return float_colour(colour, box), u0, v0


def ring_weights(colour: np.ndarray, u: float, v: float, radii, blur: float = 1.0) -> tuple:
    """Per ring boundary, the colour direction (BGR weights, unit length) across it where its colour step beats
    luma's contrast over the noise by RING_COLOUR_GAIN, else None (the boundary is fitted in luma).

    ``colour``: the colour frame (any dtype). With equal noise in the channels, luma's noise is |LUMA| times
    a channel's and a unit projection's is a channel's, so the gain is |step| |LUMA| / |luma step|."""
    d = max(2.0, 2.5 * blur)
    box, u0, v0 = _colour_box(colour, u, v, max(radii) + d + 2)
    out = []
    for r in radii:
        step = (_circle_colour(box, u - u0, v - v0, max(r - d, 1.0))
                - _circle_colour(box, u - u0, v - v0, r + d))
        size = float(np.linalg.norm(step))
        luma = abs(float(LUMA_BGR @ step))
        gain = size * float(np.linalg.norm(LUMA_BGR)) / max(luma, 1e-6)
        out.append((step / size).astype(np.float32) if size > 1e-6 and gain > RING_COLOUR_GAIN else None)
    return tuple(out)


def _ring_sources(img, colour, weights, cu, cv_, radii, half):
    """Per ring, (image, u0, v0): luma, or the ring's colour projection over a box about the rings."""
    if colour is None or weights is None or all(w is None for w in weights):
        return [(img, 0, 0)] * len(radii)
    H, W = img.shape
    m = int(np.ceil(max(radii) + half + 8))
    u0, v0 = max(int(cu) - m, 0), max(int(cv_) - m, 0)
    u1, v1 = min(int(cu) + m + 2, W), min(int(cv_) + m + 2, H)
    roi = float_colour(colour, (u0, v0, u1, v1))
    out = []
    for k in range(len(radii)):
        w = weights[k] if k < len(weights) else None
        out.append((img, 0, 0) if w is None else (roi @ w, u0, v0))
    return out


def refine_roundel(img: np.ndarray, u: float, v: float, radius: float, fractions: tuple[float, ...], *,
                   half: int = 5, step: int | None = None, origin: tuple[float, float] = (0.0, 0.0),
                   iterations: int = 3, combine_rings: bool = False, colour: np.ndarray | None = None,
                   weights: tuple | None = None):
    """Subpixel centre and ring radii by a robust concentric-circle fit.

    ``img``: float grey region; ``u, v`` the centre guess in region pixels;
    ``origin`` is added to the returned centre (the region's offset in the frame);
    ``step``: every step-th row/column of each ring (default from the radius).
    ``combine_rings``: ``fractions`` are the ring ratios measured in an earlier frame, and
    the outer diameter is estimated from every ring (r_k / f_k, weighted by precision):
    the zoom ratio then rests on the sharpest ring, not only on the outer one.
    ``colour`` (the frame in colour, any dtype) and ``weights`` (:func:`ring_weights`): the rings whose
    weight is not None are fitted in that colour projection of the frame, the others in ``img``.
    Returns a :class:`RoundelFit` or a :class:`RoundelFailure` (``no-roundel``).
    """
    cu, cv_ = float(u), float(v)
    radii = [f * radius for f in fractions]
    if step is None:   # every row/column up to R = 25 px, then about 140 points on the outer ring
        step = max(1, int(round(radius / 25.0)))
    x = np.arange(2 * half + 1, dtype=float)
    for it in range(iterations):
        parts = []
        sources = _ring_sources(img, colour, weights, cu, cv_, radii, half)
        for kr, rk in enumerate(radii):
            if rk >= 4.0:
                src, u0, v0 = sources[kr]
                prof_k, fix_k, start_k, au_k, sg_k = _circle_points(src, cu - u0, cv_ - v0, rk, half, step)
                if u0 or v0:     # back to frame coordinates: along u the fixed coordinate is a row
                    fix_k = fix_k + np.where(au_k, v0, u0)
                    start_k = start_k + np.where(au_k, u0, v0)
                parts.append((kr, prof_k, fix_k, start_k, au_k, sg_k))
        if not parts or sum(len(p[1]) for p in parts) < 20:
            return RoundelFailure("no-roundel")
        prof = np.concatenate([p[1] for p in parts])
        fix = np.concatenate([p[2] for p in parts])
        start = np.concatenate([p[3] for p in parts])
        along_u = np.concatenate([p[4] for p in parts])
        sgn = np.concatenate([p[5] for p in parts])
        ring_all = np.concatenate([np.full(len(p[1]), p[0]) for p in parts])
        fit = fit_erf_edges(prof, x)               # all rings' edges in one batched fit
        pos = np.where(sgn < 0, start + 2 * half - fit.x0, start + fit.x0)
        ok = fit.ok
        P = np.stack([np.where(along_u, pos, fix)[ok], np.where(along_u, fix, pos)[ok]], axis=1)
        if len(P) < 20:
            return RoundelFailure("no-roundel")
        res = _fit_concentric(P, fit.sigma_x0[ok], ring_all[ok], cu, cv_, radii)
        if res is None:
            return RoundelFailure("no-roundel")
        moved = np.hypot(res[0] - cu, res[1] - cv_)
        cu, cv_, radii, cov, inl, chi = res
        if moved < 0.3:
            break
    snr = np.abs(fit.contrast[ok]) / np.maximum(fit.noise[ok], 1e-6)
    blur = fit.s[ok]
    n_expected = sum(5.66 * r / step for r in radii if r >= 4.0)
    frac_in = float(np.count_nonzero(inl)) / max(n_expected, 1.0)
    if frac_in < 0.5:
        return RoundelFailure("no-roundel")
    snr_all = float(median(snr))
    blur_px = float(median(blur))
    # a blurred disc's half-contrast contour lies sigma_e^2 / (2 R) inside its edge
    radii = [r + blur_px**2 / (2.0 * r) for r in radii]
    sigma = float(np.sqrt(0.5 * (cov[0, 0] + cov[1, 1])))
    quality = float(np.clip(frac_in, 0, 1) * np.clip(snr_all / 10.0, 0, 1))
    diameter, sigma_d = 2.0 * radii[0], 2.0 * float(np.sqrt(cov[2, 2]))
    outer, sigma_outer, ring_chi2 = diameter, sigma_d, float("nan")
    if combine_rings:
        var = np.array([cov[2 + k, 2 + k] for k in range(len(radii))]) / np.square(fractions)
        est = np.array(radii) / np.array(fractions)
        good = np.isfinite(var) & (var > 0)
        if np.any(good):
            w = 1.0 / var[good]
            diameter = 2.0 * float(np.sum(w * est[good]) / np.sum(w))
            sigma_d = 2.0 / float(np.sqrt(np.sum(w)))
            n_good = int(np.count_nonzero(good))
            if n_good >= 2:
                ring_chi2 = float(np.sum(w * (est[good] - diameter / 2.0) ** 2)) / (n_good - 1)
    return RoundelFit(u=cu + origin[0], v=cv_ + origin[1], diameter=diameter, weights=tuple(weights or ()),
                      sigma=sigma, sigma_diameter=sigma_d, quality=quality, outer_diameter=outer,
                      sigma_outer=sigma_outer, ring_chi2=ring_chi2,
                      radii=tuple(radii), n_points=int(np.count_nonzero(inl)),
                      blur=blur_px, snr=snr_all)


def _fit_concentric(P, S, ring, cu, cv_, radii, iterations: int = 8, huber: float = 2.0, reject: float = 5.0):
    """Gauss-Newton fit of circles sharing one centre: params (cu, cv, r_0, ..., r_K)."""
    K = len(radii)
    theta = np.array([cu, cv_] + list(radii), float)
    # a point measured along u has error S along u; its radial error is S |n_u|
    w = np.ones(len(P))
    for _ in range(iterations):
        d = P - theta[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        n = d / np.maximum(dist, 1e-9)[:, None]
        sr = np.maximum(S * np.maximum(np.abs(n[:, 0]), np.abs(n[:, 1])), 1e-4)
        r = dist - theta[2 + ring]
        z = r / sr
        scale = max(1.4826 * float(median(np.abs(z))), 1.0)
        keep = np.abs(z) < reject * scale
        w = keep * np.where(np.abs(z) <= huber * scale, 1.0, huber * scale / np.maximum(np.abs(z), 1e-12)) / sr**2
        Jm = np.zeros((len(P), 2 + K))
        Jm[:, 0] = -n[:, 0]
        Jm[:, 1] = -n[:, 1]
        Jm[np.arange(len(P)), 2 + ring] = -1.0
        present = np.zeros(2 + K, bool)
        present[:2] = True
        present[2 + np.unique(ring[keep])] = True
        A = (Jm * w[:, None]).T @ Jm
        A = A[np.ix_(present, present)]
        g = (Jm * w[:, None]).T @ r
        try:
            step = np.linalg.solve(A, -g[present])
        except np.linalg.LinAlgError:
            return None
        full = np.zeros(2 + K)
        full[present] = step
        theta += full
        if np.max(np.abs(full[:2])) < 1e-5:
            break
    chi2 = float(np.sum(w * r**2) / max(np.count_nonzero(keep) - 2 - K, 1))
    cov_p = np.linalg.inv(A) * max(chi2, 1.0)
    cov = np.zeros((2 + K, 2 + K))
    cov[np.ix_(present, present)] = cov_p
    return theta[0], theta[1], list(theta[2:]), cov, keep, chi2


def cut_template(gray: np.ndarray, fit: RoundelFit, *, margin: float = 1.0) -> np.ndarray | None:
    """A roundel template cut from a frame where the roundel was found (e.g. the film's first).

    The square of side ``margin`` x the fitted outer diameter (rounded to an odd number of
    pixels), centred on the subpixel centre (bilinear), in the user-template convention of
    :func:`search_roundel` (cropped to the outer ring: its outer radius is half its width).
    Such a template carries the roundel as this film shows it (ring contrasts, blur, any
    paint or print detail) into the later searches. None when the square leaves the frame.
    """
    size = 2 * int(round((margin * fit.diameter - 1) / 2)) + 1      # the nearest odd width
    H, W = gray.shape
    h = size / 2.0
    if fit.u - h < 0 or fit.v - h < 0 or fit.u + h > W - 1 or fit.v + h > H - 1 or size < 9:
        return None
    patch = cv2.getRectSubPix(np.ascontiguousarray(gray, np.float32), (size, size), (float(fit.u), float(fit.v)))
    if margin != 1.0:                 # back to the convention: the width is the outer diameter
        side = 2 * int(round((fit.diameter - 1) / 2)) + 1
        patch = cv2.resize(patch, (side, side), interpolation=cv2.INTER_AREA)
    return patch


def _evidence_at(gray, colour, u, v, r):
    """:func:`ring_evidence` about (u, v), in colour where the frame is."""
    if colour is not None:
        box, u0, v0 = _colour_box(colour, u, v, EVIDENCE_REACH * r + 4)
        return ring_evidence(box, u - u0, v - v0, r)
    return ring_evidence(gray, u, v, r)


def _most_like_a_roundel(gray, colour, places):
    """Of the search's places (best match first), the one with the most ring evidence (:func:`ring_evidence`):
    of those with at least two concentric boundaries; where none has two, of those with one (a marking whose
    outer ring matches the fuselage shows its inner disc only, a stencil's letter shows no circle); where none
    has one, the best match (evidence -1). Returns the place and its evidence."""
    best, best_key = places[0], (0, -1.0)
    for place in places:
        u, v, r, _ = place
        ev, n = _evidence_at(gray, colour, u, v, r)
        key = (min(n, 2), ev)
        if n >= 1 and key > best_key:
            best, best_key = place, key
    return best, best_key[1]


def locate_roundel(gray: np.ndarray, *, model: RoundelModel = RoundelModel(), radius_range=(10.0, 200.0),
                   template: np.ndarray | None = None, colour: np.ndarray | None = None):
    """Whole-frame search, then refinement with the ring edges seen about the found centre.

    ``colour``: the frame in colour (any dtype), where the ring boundaries are found by their colour step
    as well as their luma step, and each is fitted in luma or its colour projection (:func:`ring_weights`).
    Returns (RoundelFit, fractions) or (RoundelFailure, None).
    """
    pyramid: dict = {}
    places = search_roundel(gray, model=model, radius_range=radius_range, template=template, keep_others=True,
                            pyramid=pyramid, colour=colour)
    if not places:
        return places, None
    best, ev = _most_like_a_roundel(gray, colour, places)
    u, v, r, _ = best
    first = refine_roundel(gray, u, v, r, model.ring_fractions)
    if template is None and ev < CLEAR_EVIDENCE and first:
        # the search's centre is known to its reduction's pixel, which smears the rings' azimuthal mean:
        # the place is judged again about its refined centre
        ev = max(ev, _evidence_at(gray, colour, first.u, first.v, first.diameter / 2.0)[0])
    if template is None and ev < CLEAR_EVIDENCE:
        # a marking of other rings than the model's (two rings, four, an inner disc only where the outer ring
        # matches the fuselage) is not the model's best match: its circles are found by one circle's template
        more = search_roundel(gray, model=ONE_CIRCLE, radius_range=radius_range, keep_others=True,
                              pyramid=pyramid, colour=colour)
        if more:
            chosen, ev = _most_like_a_roundel(gray, colour, places + more)
            if chosen is not best:
                best = chosen
                u, v, r, _ = best
                first = refine_roundel(gray, u, v, r, model.ring_fractions)
    if first:
        u, v, r = first.u, first.v, first.diameter / 2.0
    weights = None
    fractions, outer = ring_fractions_from_profile(gray, u, v, r)
    if colour is not None:
        # the rings in colour too: where colour sees a ring luma does not (an outer ring of the fuselage's
        # luma), its boundaries are the marking's; each boundary is then fitted in luma or in colour
        box, u0, v0 = _colour_box(colour, u, v, PROFILE_REACH * r + 4)
        fr_c, outer_c = ring_fractions_from_profile(box, u - u0, v - v0, r)
        if len(fr_c) > len(fractions) or outer_c > outer * 1.05:
            fractions, outer = fr_c, outer_c
        weights = ring_weights(colour, u, v, [f * outer for f in fractions], first.blur if first else 1.0)
    fit = refine_roundel(gray, u, v, outer, fractions, colour=colour, weights=weights)
    if not fit and first:
        return first, model.ring_fractions
    return fit, (fractions if fit else None)
