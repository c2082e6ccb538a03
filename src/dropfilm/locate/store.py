"""The store: its silhouette's two straight edges give the axis, its end caps the tail and nose.

The store is a body of revolution: a tail cap, a cylinder, a nose cap, each cap an ellipsoid or
a tangent ogive (:func:`_cap_vertex`).
In the image its silhouette is a capsule whose two long edges are parallel lines.

1. Long edges: in every column over the cylinder, erf-step fits of the raw pixels
   across the predicted top and bottom edges give subpixel edge points; each edge is a
   Huber/rejection line fit (robust to the pylon, a fin, scratches). Only columns where
   the silhouette's width equals the cylinder's are used, so that the caps do not bend
   the lines. The axis is the mid-line; its slope gives the axis angle.
2. Caps: lines parallel to the axis at offsets n across it (out to 0.55 b at the tail, short
   of where a fin rooted on the cone is met; 0.9 b at the nose) are sampled (bicubic) and the
   silhouette's end located on each by an erf fit whose width (and window) is stretched by
   1 / cos(beta) where the outline meets the line obliquely; the end positions s(n) are fitted
   by the ellipse s(n) = s_c -+ a sqrt(1 - n^2 / b^2) (b the cylinder radius; - at the tail),
   and the vertex s_c -+ a is the aftmost (tail) or foremost (nose) point. A blurred convex
   outline's half-contrast contour lies sigma_e^2 kappa / 2 inside the true one (kappa its
   curvature), which is added back. The sky behind a cap need not be flat (a drifting cloud):
   its slope along the lines, measured beyond the crossings (:func:`_sky_terms`), enters each
   line's erf fit as a known ramp on the sky side; once the film is read, each frame's slope is
   pooled over its neighbours behind the same sky (:func:`pool_sky_slopes`) and the crossings
   refitted; where the neighbouring frames saw the sky behind the outline open, the crossings are
   refitted with that sky's structure known (:func:`background_crossings`, :mod:`.background`).
   One frame's lines see the semi-axis a only weakly and the vertex is correlated with
   it: once the film is read, every frame's crossings are
   refitted with a fixed at the film's median fraction of the length (the store is rigid;
   :func:`refit_caps`), which is what brings the tail point and the length near the
   Cramer-Rao bound of a known cap shape.
3. Apparent length: nose vertex minus tail vertex along the axis.

Search: the reader searches the frame with :mod:`dropfilm.locate.search` and verifies its
candidates with :func:`locate_store`; :func:`search_store` here (an outline template of the
capsule at one size correlated with the reduced frame's gradient magnitude over a fan of
angles) is the simple single-size search kept for tests and scripts.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.special import ndtr

from dropfilm.locate.edges import EdgeFit, column_profiles, fit_edges_shared_shape, fit_erf_edges, median, robust_line
from dropfilm.locate import roundel as _roundel
from dropfilm.locate.limbs import Limbs, find_limbs
from dropfilm.locate.uncertainty import integrated_time, residual_acf, sandwich_variance


# below this cylinder radius (px; measured: it helps at 8.4 px, the 640 x 480 fixtures, not at 10.5 px) the limb's shading curves appreciably within the edge fit's
# few body-side pixels (its curvature in px^-2 goes as 1 / b^2), and each edge's shading is
# fitted as a shared parabola (fit_edges_shared_shape); above it the straight ramp is kept
SHARED_SHAPE_MAX_RADIUS_PX = 10.0
TAIL_EXTENT, NOSE_EXTENT = 0.55, 0.9    # cap lines out to |n| <= extent b (see _cap_vertex)


@dataclass(frozen=True)
class StorePose:
    """The store in the image: tail point (u, v) px, axis image angle phi (tail to nose,
    degrees from +u toward +v), apparent length and radius px, cap semi-axes px."""

    tail_u: float
    tail_v: float
    phi_deg: float
    length: float
    radius: float
    tail_a: float
    nose_a: float

    @property
    def e(self) -> np.ndarray:
        p = np.radians(self.phi_deg)
        return np.array([np.cos(p), np.sin(p)])

    def point(self, s: float, n: float = 0.0) -> np.ndarray:
        e = self.e
        return np.array([self.tail_u, self.tail_v]) + s * e + n * np.array([-e[1], e[0]])


@dataclass(frozen=True)
class StoreFit:
    pose: StorePose
    sigma_tail: float        # px, per coordinate
    sigma_phi_deg: float
    sigma_length: float
    quality: float
    blur: float
    snr: float
    n_edge_points: int
    axis_pose: StorePose | None = None       # the fitted axis (s measured from its tail point)
    tail_lines: CapLines | None = None
    nose_lines: CapLines | None = None
    var_across: float = float("nan")        # px^2: the mid-line's variance across the axis at the tail
    cov_across_phi: float = float("nan")    # px rad: its covariance with the axis angle (the line's slope)
    sigma_tail_along: float = float("nan")  # px: the tail vertex along the axis
    sigma_nose_along: float = float("nan")  # px: the nose vertex along the axis
    edge_rho: np.ndarray | None = None       # the long edges' residual autocorrelation (lags in columns)
    edge_tau: float = 1.0                    # the variance inflation applied for it (integrated time)
    edge_profiles: EdgeProfiles | None = None  # the long edges' profiles, for the film's refit (refit_edges)
    opposite_limbs: bool = False             # the limbs contrast with opposite signs (measure_store)
    from_limbs: bool = False                 # fitted from the limbs found as lines (measure_store's retry)


@dataclass(frozen=True)
class StoreFailure:
    reason: str

    def __bool__(self) -> bool:
        return False


def _silhouette_edges(gray, cols, centre_rows, sides, search: int, out: int = 6, inn: int = 4, edge_sign=None):
    """Subpixel silhouette edge rows in the given columns, scanning from the sky inward.

    The edge is first placed at the strongest gradient of the right sign within
    +-``search`` px, then fitted (erf step) on a window reaching ``out`` px into the sky
    and only ``inn`` px into the body, with a linear ramp on the body side: a metal body
    of revolution darkens (or brightens) steeply toward its limb, and a flat step model
    would pull the edge toward the shading. ``sides`` (E,): -1 where the sky is above
    (smaller v), +1 where it is below. ``edge_sign`` (E,): the sign of the step scanning from the sky
    where it is known (the limbs found as lines, :mod:`.limbs`), else None: the body's side darker or
    lighter than the sky in each profile (and where it is 0). All edges are fitted in one batch.
    """
    prof, first, inside = column_profiles(gray, cols, centre_rows, search)
    below = sides > 0
    prof[below] = prof[below, ::-1]                  # scan from the sky side
    d = np.diff(prof, axis=1)
    sky = np.median(prof[:, :3], axis=1)
    body_darker = np.median(prof[:, -3:], axis=1) < sky
    sign = np.where(body_darker, -1.0, 1.0)
    if edge_sign is not None:
        # the limb's sign where the profiles' own ends mostly say otherwise (a stripe or a highlight
        # inside the limb); where they mostly agree, each profile's own (a pylon behind a part of the
        # limb changes its sign there, and the column is then not the silhouette's)
        for sd in (-1.0, 1.0):
            m = (sides == sd) & (np.asarray(edge_sign) != 0)
            if np.any(m) and np.mean(sign[m] == np.asarray(edge_sign)[m]) < LIMB_SIGN_AGREEMENT:
                sign[m] = np.asarray(edge_sign)[m]
    score = sign[:, None] * d
    # a highlight stripe inside the body can step more strongly than the silhouette (whose
    # limb may be nearly as bright as the sky): take the local gradient maximum of the right
    # sign, at least a quarter of the strongest, nearest to the predicted edge
    strong = score >= 0.25 * np.max(score, axis=1, keepdims=True)
    peak = np.ones_like(strong)
    peak[:, 1:] &= score[:, 1:] >= score[:, :-1]
    peak[:, :-1] &= score[:, :-1] >= score[:, 1:]
    dist = np.abs(np.arange(score.shape[1]) + 0.5 - search)[None, :]
    k = np.argmin(np.where(strong & peak, dist, np.inf), axis=1)   # edge between samples k and k+1
    lo = np.clip(k + 1 - out, 0, prof.shape[1] - out - inn)
    idx = lo[:, None] + np.arange(out + inn)[None, :]
    win = np.take_along_axis(prof, idx, axis=1)
    x = np.arange(out + inn, dtype=float)
    fit = fit_erf_edges(win, x, ramp=True)
    # the shading is the same all along the cylinder: each side's median slope, with which the edges
    # are refitted below (that restores the precision of a 4-parameter fit)
    ramp = np.zeros(len(cols))
    for sd in (-1.0, 1.0):
        m = (sides == sd) & fit.ok
        if np.count_nonzero(m) >= 10:
            ramp[sides == sd] = median(fit.ramp[m])
    # the sky is not flat across the edge where a cloud is behind it: its slope, measured beyond the
    # window, is taken out of the profile (the blurred sky-side ramp about the fitted edge; the edge's
    # error of at most a tenth of a pixel moves that ramp by a second-order amount, so once is enough)
    g = _sky_gradient(gray, cols, first, lo, below, search, sides, fit.contrast)
    if np.any(g != 0.0):
        fine = np.isfinite(fit.x0) & np.isfinite(fit.s)             # (a failed fit: nothing to correct)
        ramp_sky = _sky_ramp(x[None, :] - np.where(fine, fit.x0, 0.0)[:, None],
                             np.where(fine, fit.s, 1.0)[:, None])
        win = win - np.where(fine, g, 0.0)[:, None] * ramp_sky
    fit = fit_erf_edges(win, x, ramp=ramp)      # (cold: a start from the free-ramp fit can keep a pylon's edge)

    def rows_of(f):
        pos_scan = lo + f.x0                           # along the scan from the sky
        return np.where(below, first + 2 * search - pos_scan, first + pos_scan), f, f.ok & inside

    def refit(usable):
        """The same edges with each side's far-side shape (slope and curvature) estimated
        jointly over the ``usable`` profiles (the cylinder's: :func:`fit_edges_shared_shape`)."""
        return rows_of(fit_edges_shared_shape(win, x, sides, ramp0=ramp, usable=fit.ok & usable))

    profiles = EdgeProfiles(win=win, x=x, lo=lo, first=first, below=below, inside=inside, sides=sides,
                            search=search, ramp=ramp, fit=fit)
    return (*rows_of(fit), refit, profiles)


SKY_SAMPLES = 9      # sky pixels beyond an edge's fit window (with its first three) that give the sky's slope
SKY_SMOOTH = 15      # ... as the running median over this many neighbouring profiles of a side


def _sky_gradient(gray, cols, first, lo, below, search: int, sides, contrast) -> np.ndarray:
    """The sky's slope (grey levels per px along each profile's scan, from the sky into the body)
    across each long-edge profile, or 0 where it cannot be measured.

    A cloud behind the store makes the sky brighter or darker toward the edge (1-2 % of the edge's
    contrast per px, over the 6 px of sky in a fit window): the flat sky level of the erf model
    then sits where the sky is at the window's middle, and the edge moves by up to 0.1 px where the
    cloud's gradient is, which tilts the axis by tens of mdeg while the cloud drifts past. The slope
    is the least-squares line through the SKY_SAMPLES px beyond the window and its first three
    (all sky: at least 3 blur widths from the edge); a profile whose sky samples are not a line
    within max(2 x their noise, 2 % of the edge's contrast) (the pylon, the wing, a dust speck) gives
    none, and each side's slopes are the running median over SKY_SMOOTH profiles (the gradient of a
    cloud changes slowly along the edge; at least half of them measured, else 0).
    """
    H, W = gray.shape
    p = lo[:, None] + np.arange(-SKY_SAMPLES, 3)[None, :]          # scan positions (the window starts at 0)
    rows = np.where(below[:, None], first[:, None] + 2 * search - p, first[:, None] + p)
    inside = np.all((rows >= 0) & (rows < H), axis=1) & (cols >= 0) & (cols < W)
    vals = gray[np.clip(rows, 0, H - 1), np.clip(cols, 0, W - 1)[:, None]].astype(float)
    pc = p - p.mean(axis=1, keepdims=True)
    vc = vals - vals.mean(axis=1, keepdims=True)
    g = np.sum(pc * vc, axis=1) / np.sum(pc * pc, axis=1)
    rms = np.sqrt(np.mean((vc - g[:, None] * pc) ** 2, axis=1))
    noise = np.median(np.abs(np.diff(vals, axis=1)), axis=1) / (0.6745 * np.sqrt(2.0))
    ref = float(median(noise[inside])) if np.any(inside) else 0.0
    good = inside & np.isfinite(contrast) & (rms < np.maximum(2.0 * ref, 0.02 * np.abs(contrast)))
    out = np.zeros(len(g))
    h = SKY_SMOOTH // 2
    for sd in (-1.0, 1.0):
        m = np.flatnonzero(sides == sd)
        if len(m) == 0:
            continue
        gs = np.pad(np.where(good[m], g[m], np.nan), h, constant_values=np.nan)
        wv = np.lib.stride_tricks.sliding_window_view(gs, SKY_SMOOTH)
        cnt = np.count_nonzero(np.isfinite(wv), axis=1)
        srt = np.sort(wv, axis=1)                                  # NaN sorts last
        lo_i = np.maximum((cnt - 1) // 2, 0)
        hi_i = np.maximum(cnt // 2, 0)
        med = 0.5 * (np.take_along_axis(srt, lo_i[:, None], 1)[:, 0] + np.take_along_axis(srt, hi_i[:, None], 1)[:, 0])
        out[m] = np.where(cnt >= (SKY_SMOOTH + 1) // 2, med, 0.0)
    return out


def _sky_ramp(y, s):
    """A unit slope on the sky side (y < 0, y the distance past the edge into the body) blurred by s:
    E[Y 1(Y < 0)] for Y ~ N(y, s^2)."""
    z = y / s
    return y * ndtr(-z) - s * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class EdgeProfiles:
    """One frame's long-edge profiles (the few pixels across each edge, E x J, not the frame), kept so
    that the film's edges can be refitted with the film's limb shape (:func:`refit_edges`)."""

    win: np.ndarray
    x: np.ndarray
    lo: np.ndarray
    first: np.ndarray
    below: np.ndarray
    inside: np.ndarray
    sides: np.ndarray
    search: int
    cols: np.ndarray | None = None      # (n,) the columns (u) of each side's edge points
    step: int = 1
    shape: tuple | None = None          # (d_top, q_top, d_bottom, q_bottom): the frame's own shared shape
    ramp: np.ndarray | None = None      # (E,) the far-side slopes of the frame's own fit (each side's median)
    fit: EdgeFit | None = None          # the frame's own last fit of ``win`` (straight ramps ``ramp``)

    def rows(self, d, q=None):
        """Edge rows and fits with the far-side shape known: d, q per edge profile (E,) (q None: a
        straight ramp, as the frame's own fit without a shared shape, which is then reused)."""
        d = np.asarray(d, float)
        if q is None and self.fit is not None and self.ramp is not None and np.array_equal(d, self.ramp):
            f = self.fit
        else:
            f = fit_erf_edges(self.win, self.x, ramp=d, curve=None if q is None else np.asarray(q, float),
                              start=self.fit)
        pos_scan = self.lo + f.x0
        rows = np.where(self.below, self.first + 2 * self.search - pos_scan, self.first + pos_scan)
        return rows, f, f.ok & self.inside


def _take(fit: EdgeFit, m) -> EdgeFit:
    return EdgeFit(**{k: (getattr(fit, k)[m] if getattr(fit, k) is not None else None)
                      for k in ("x0", "sigma_x0", "s", "contrast", "noise", "ok", "ramp", "curve", "level")})


def _edges_of_store(gray, pose: StorePose, half: int, s_lo: float, s_hi: float, step: int, blur: float = 1.0,
                    limbs: Limbs | None = None):
    """Top/bottom edge points over the columns of s in [s_lo, s_hi] (axis nearly horizontal), each column's
    window centred on the pose's radius either side of its axis, or on the limbs found as lines (both
    found: :func:`dropfilm.locate.limbs.find_limbs`), with the sign of each limb's step."""
    e = pose.e
    t0 = np.array([pose.tail_u, pose.tail_v])
    ua = t0[0] + s_lo * e[0]
    ub = t0[0] + s_hi * e[0]
    cols = np.arange(int(np.ceil(min(ua, ub))), int(np.floor(max(ua, ub))) + 1, step)
    slope = e[1] / e[0]
    v_axis = t0[1] + (cols - t0[0]) * slope
    n = len(cols)
    sides = np.concatenate([np.full(n, -1.0), np.full(n, 1.0)])
    edge_sign = None
    off = pose.radius * np.sqrt(1 + slope * slope)
    centre = np.concatenate([v_axis - off, v_axis + off])
    if limbs is not None and (limbs.found or limbs.one_sided):
        # a limb at offset o along n = (-e_v, e_u) lies o / e_u below the axis in a column; scanning from
        # the sky, the upper limb's step is dI/dv = e_u dI/dn, the lower's -dI/dv. A limb not found is
        # looked for a diameter from the one found, its sign decided column by column
        neg = limbs.neg if limbs.neg is not None else limbs.pos - 2.0 * pose.radius
        pos = limbs.pos if limbs.pos is not None else limbs.neg + 2.0 * pose.radius
        (o_up, s_up), (o_lo, s_lo_) = sorted([(neg / e[0], limbs.neg_sign), (pos / e[0], limbs.pos_sign)])
        # (a limb within LIMB_SNAP_PX of where the pose puts it is looked for there: the window's centre
        # then picks the edges it picked without the lines)
        o_up = -off if abs(o_up + off) < LIMB_SNAP_PX else o_up
        o_lo = off if abs(o_lo - off) < LIMB_SNAP_PX else o_lo
        centre = np.concatenate([v_axis + o_up, v_axis + o_lo])
        sg = np.sign(e[0])
        edge_sign = np.concatenate([np.full(n, sg * s_up), np.full(n, -sg * s_lo_)])
    rows, fit, ok, refit, profiles = _silhouette_edges(gray, np.concatenate([cols, cols]), centre, sides,
                                             max(half, int(np.ceil(3 * blur)) + 2),
                                             out=max(6, int(np.ceil(3 * blur))), inn=max(4, int(np.ceil(2 * blur))),
                                             edge_sign=edge_sign)
    top, bot = slice(0, n), slice(n, 2 * n)

    def split(rows, fit, ok):
        return [(cols.astype(float), rows[top], _take(fit, top), ok[top]),
                (cols.astype(float), rows[bot], _take(fit, bot), ok[bot])]

    def refit_sides(use_top, use_bottom):
        return split(*refit(np.concatenate([use_top, use_bottom])))

    return split(rows, fit, ok), refit_sides, replace(profiles, cols=cols.astype(float), step=int(step))


LIMB_SEARCH_RANGE = (0.8, 1.25)   # a searched pose's radius (from the reference area) is the body's to about 25 %
USE_LIMBS = False                 # measure_store retries a failed fit with the limbs found as lines (off: docs/decisions/limb-lines.md)
LIMB_SNAP_PX = 2.0                # a limb found this near where the pose puts it is looked for there
LIMB_SIGN_AGREEMENT = 0.8         # a limb's sign overrides the profiles' own where fewer than this fraction agree
LIMB_TRACK_TOLERANCE = 0.1        # a tracked pose's radius is the store's to a few per cent


def _find_limbs(gray, pose: StorePose, radius_known: bool) -> Limbs:
    """The limbs as lines parallel to the pose's axis (:func:`dropfilm.locate.limbs.find_limbs`), looked for
    about the pose's radius, and about its axis within the error a tracked or searched pose has."""
    r = pose.radius
    if radius_known:
        return find_limbs(gray, pose, r * (1 - LIMB_TRACK_TOLERANCE), r * (1 + LIMB_TRACK_TOLERANCE),
                          max(2.0, LIMB_TRACK_TOLERANCE * r))
    lo, hi = LIMB_SEARCH_RANGE
    return find_limbs(gray, pose, lo * r, hi * r, 0.15 * r + 1.0)


MIN_EDGE_CONTRAST = 0.4   # an edge point's contrast, at least this fraction of the stronger side's median


def cylinder_width(widths: np.ndarray, tol: float, expected: float, min_count: int = 15) -> float:
    """The silhouette's width over its cylinder, from the widths measured column by column.

    The widths cluster where both edges are the cylinder's; the caps give a spread of
    smaller widths, a fin a few larger ones, and where the store still touches the pylon
    at release the top edge found is a shading step inside the body, a second cluster
    (as well populated as the cylinder's when the pylon covers half the store). The
    clusters (+-``tol``, at least ``min_count`` columns) are weighed by their size and by
    a prior on the width (``expected``, from the store's size seen so far or from the
    roundel, trusted to about 10 %); the median of the best cluster is returned.
    Without any such cluster the median of all widths (the previous rule) is returned.
    """
    w = np.sort(np.asarray(widths, float))
    if len(w) == 0:
        return float("nan")
    left = np.searchsorted(w, w - tol, side="left")
    right = np.searchsorted(w, w + tol, side="right")
    count = right - left
    best, best_score = float(median(w)), -1.0
    taken = np.zeros(len(w), bool)
    for i in np.argsort(-count, kind="stable"):
        if taken[i] or count[i] < min_count:
            continue
        members = w[left[i]:right[i]]
        c = float(median(members))
        taken[left[i]:right[i]] = True
        prior = np.exp(-0.5 * ((c - expected) / (0.1 * expected)) ** 2) if np.isfinite(expected) else 1.0
        score = count[i] * prior
        if score > best_score:
            best, best_score = c, score
    return best


def measure_store(gray: np.ndarray, pose: StorePose, *, flying_left: bool, half: int = 5, step: int | None = None,
                  fixed_caps: bool = False, blur: float = 1.0, coarse_ends: bool = False,
                  opposite_limbs: bool | None = False, cap_kinds: tuple[str, str] | None = None,
                  radius_known: bool | None = None):
    """Refine a store pose (predicted or found) in a grey frame region: StoreFit or StoreFailure.

    ``fixed_caps``: the pose's cap semi-axes are known (a rigid body seen in earlier frames);
    only the vertices are fitted. ``blur``: the effective blur seen so far (px), which
    sets the fit windows (about 3 blur on the sky side). ``coarse_ends``: the length is
    only roughly known (a search result): find each end along the axis first. ``step``: every step-th column
    (default: about 400 columns along the store, which is where the axis error stops
    mattering against the 0.02 deg target and the cost stays below the frame's decode).
    ``opposite_limbs``: the store's limbs contrast with opposite signs (lighter than the sky along one,
    darker along the other: lit so); None: decide from the frame (a searched store), kept in the fit.
    ``cap_kinds``: the (tail, nose) cap shapes the film has decided (:func:`_cap_vertex`), or None.
    ``radius_known``: the pose's radius is the store's (measured in earlier frames: the limbs are looked
    for within LIMB_TRACK_TOLERANCE of it), not a search's guess (within LIMB_SEARCH_RANGE); default: known
    unless ``coarse_ends``.
    """
    kw = dict(flying_left=flying_left, half=half, step=step, fixed_caps=fixed_caps, blur=blur,
              coarse_ends=coarse_ends, opposite_limbs=opposite_limbs, cap_kinds=cap_kinds)
    fit = _measure_store(gray, pose, limbs=None, **kw)
    if fit or fit.reason != "no-store" or not USE_LIMBS:
        return fit
    # no fit: the edges looked for where the limbs lie as lines along the body (stripes,
    # highlights and a radius the reference area misstates mislead the window centred on the pose's)
    limbs = _find_limbs(gray, pose, not coarse_ends if radius_known is None else radius_known)
    if not (limbs.found or limbs.one_sided):
        return fit
    fit2 = _measure_store(gray, pose, limbs=limbs, **kw)
    return replace(fit2, from_limbs=True) if fit2 else fit


def _measure_store(gray: np.ndarray, pose: StorePose, *, flying_left: bool, half: int, step: int | None,
                   fixed_caps: bool, blur: float, coarse_ends: bool, opposite_limbs: bool | None,
                   cap_kinds: tuple[str, str] | None, limbs: Limbs | None):
    """:func:`measure_store` with the limbs' lines given (or None: each side's window centred on the
    pose's radius, the step's sign decided column by column)."""
    H, W = gray.shape
    if abs(pose.e[0]) < 0.7:
        return StoreFailure("store-too-steep")
    ends = [pose.point(0.0), pose.point(pose.length)]
    for p in ends:
        if not (2 <= p[0] <= W - 3 and 2 <= p[1] <= H - 3):
            return StoreFailure("store-out-of-frame")
    L = pose.length
    if step is None:
        step = max(1, int(round(L * abs(pose.e[0]) / 400.0)))
    sides, refit, profiles = _edges_of_store(gray, pose, half, 0.04 * L, 0.96 * L, step, blur, limbs)
    (u_t, v_t, f_t, ok_t), (u_b, v_b, f_b, ok_b) = sides
    shape = None
    if pose.radius < SHARED_SHAPE_MAX_RADIUS_PX:
        # each edge's limb shading (slope and curvature) estimated jointly over its columns,
        # then the edges refitted with it: a straight ramp fitted to a limb of a few px radius
        # leaves a bias of up to a third of a pixel on the steeply shaded (lit) side
        # (kept only if it keeps the edges: a store leaving the pylon can mislead the shape;
        # FilmReader.finish refits every frame's edges with the film's shape, :func:`refit_edges`)
        new = refit(ok_t, ok_b)
        if (np.count_nonzero(new[0][3] & new[1][3]) >= 0.9 * np.count_nonzero(ok_t & ok_b)
                and np.all(np.isfinite(new[0][2].curve)) and np.all(np.isfinite(new[1][2].curve))):
            (u_t, v_t, f_t, ok_t), (u_b, v_b, f_b, ok_b) = new
            shape = (float(f_t.ramp[0]), float(f_t.curve[0]), float(f_b.ramp[0]), float(f_b.curve[0]))
    ax = _axis_from_edges((u_t, v_t, f_t, ok_t), (u_b, v_b, f_b, ok_b), pose, flying_left, step,
                          opposite=opposite_limbs,
                          own_contrast=limbs.image_sides(pose.e) if limbs is not None else (False, False))
    if isinstance(ax, StoreFailure):
        return ax
    lt, lb, cyl, m, var_m, uref, e, axis_pose, edge_rho, edge_tau, _, _, used_opposite = ax
    phi, radius = axis_pose.phi_deg, axis_pose.radius
    blur = float(median(np.concatenate([f_t.s[cyl], f_b.s[cyl]])))
    half_cap = max(half, int(np.ceil(3 * blur)))
    s_tail0, s_nose0 = 0.0, pose.length
    if coarse_ends:
        s_tail0 = _coarse_end(gray, axis_pose, s_tail0, -1.0, 0.08 * L)
        s_nose0 = _coarse_end(gray, axis_pose, s_nose0, +1.0, 0.08 * L)
    kt, kn = cap_kinds if cap_kinds is not None else (None, None)
    tail = _cap_vertex(gray, axis_pose, s_tail0, pose.tail_a, -1.0, half_cap, blur, fixed_caps, kind=kt)
    nose = _cap_vertex(gray, axis_pose, s_nose0, pose.nose_a, +1.0, half_cap, blur, fixed_caps, kind=kn)
    if tail is None or nose is None:
        return StoreFailure("no-store")
    s_tail, sig_st, a_t, tail_lines = tail
    s_nose, sig_sn, a_n, nose_lines = nose
    tail_pt = axis_pose.point(s_tail)
    new = StorePose(tail_u=float(tail_pt[0]), tail_v=float(tail_pt[1]), phi_deg=float(phi),
                    length=float(s_nose - s_tail), radius=float(radius), tail_a=float(a_t), nose_a=float(a_n))
    # errors: the tail's along-axis error, and across the axis the mid-line's error at the tail
    du = tail_pt[0] - uref
    var_across = 0.25 * (lt.cov[0, 0] + lb.cov[0, 0]) + du * du * var_m
    cov_across_phi = _across_phi_cov(du, var_m, m, e)
    sigma_tail = float(np.sqrt(0.5 * (sig_st**2 + var_across)))
    snr = float(median(np.abs(np.concatenate([f_t.contrast[cyl], f_b.contrast[cyl]]))
                          / np.maximum(np.concatenate([f_t.noise[cyl], f_b.noise[cyl]]), 1e-6)))
    n_pts = int(np.count_nonzero(lt.inliers) + np.count_nonzero(lb.inliers))
    expected = 2.0 * max(abs(e[0]) * (L - a_t - a_n), 1.0) / step
    quality = float(np.clip(n_pts / expected, 0, 1) * np.clip(snr / 10.0, 0, 1))
    return StoreFit(pose=new, sigma_tail=sigma_tail,
                    sigma_phi_deg=float(np.degrees(np.sqrt(var_m) / (1 + m * m))),
                    sigma_length=float(np.hypot(sig_st, sig_sn)), quality=quality, blur=blur, snr=snr,
                    n_edge_points=n_pts, axis_pose=axis_pose, tail_lines=tail_lines, nose_lines=nose_lines,
                    var_across=float(var_across), cov_across_phi=cov_across_phi,
                    sigma_tail_along=float(sig_st), sigma_nose_along=float(sig_sn),
                    edge_rho=edge_rho, edge_tau=float(edge_tau), edge_profiles=replace(profiles, shape=shape),
                    opposite_limbs=bool(used_opposite))


def _axis_from_edges(top, bottom, pose: StorePose, flying_left: bool, step: int, span=None,
                     opposite: bool | None = False, own_contrast: tuple[bool, bool] = (False, False)):
    """The axis from the two long edges' points: the cylinder's columns, a robust line per edge,
    their mid-line. Returns (lt, lb, cyl, slope, var_slope, uref, e, axis_pose, edge_rho, edge_tau,
    cyl_bottom, lb_full) or a StoreFailure; ``axis_pose``'s origin is the foot of ``pose``'s tail point.

    ``cyl``: the columns where both edges are the cylinder's (the top edge's line is fitted on
    them). ``span``: the columns that lie on the cylinder by the film's cap shape
    (:func:`cylinder_span`), or None; with it the bottom edge's line is fitted on every such
    column where the bottom edge is the silhouette's, also where the top edge is not (the store
    under the pylon, whose outline hides the middle of the top edge: requiring both edges left
    the bottom edge only its two ends, near the caps' tangent points, and its slope a short lever).
    ``cyl_bottom``, ``lb_full``: the bottom line's columns and the line over them, which enters the
    axis's slope; ``lb`` is the bottom edge's line over ``cyl``, which with ``lt`` places the axis."""
    (u_t, v_t, f_t, ok_t), (u_b, v_b, f_b, ok_b) = top, bottom
    # each limb's edge of its limb's sign along the store: a store darker (or lighter) than its background
    # all round has both of one sign; one lit from above can be lighter than the sky along its upper limb
    # and darker along its lower one, each limb's sign its own
    pair = ok_t & ok_b
    if np.count_nonzero(pair) < 20:
        return StoreFailure("no-store")
    both = pair & (np.sign(f_t.contrast) == np.sign(f_b.contrast))
    used_opposite = False
    if opposite or (opposite is None and np.count_nonzero(both) < 0.5 * np.count_nonzero(pair)):
        # the limbs of opposite signs (``opposite``: the film's store is known to be so; None: a searched
        # store whose columns mostly are): each limb's sign its own
        s_t, s_b = np.sign(median(f_t.contrast[pair])), np.sign(median(f_b.contrast[pair]))
        if s_t != s_b:
            both = pair & (np.sign(f_t.contrast) == s_t) & (np.sign(f_b.contrast) == s_b)
            used_opposite = True
    if np.count_nonzero(both) < 20:
        return StoreFailure("no-store")
    # an edge of a small fraction of the silhouette's contrast is not the silhouette's: where the
    # store still hangs under the pylon, the top edge's background is the pylon, of nearly the
    # store's colour (in a colour projection that separates the store from the sky, nearly its level).
    # A limb found as a line along the body (``own_contrast``: top, bottom) is judged against its own
    # contrast: one limb of a store lit from one side can have a fifth of the other's
    ct, cb = np.abs(f_t.contrast), np.abs(f_b.contrast)
    ref_t, ref_b = float(median(ct[both])), float(median(cb[both]))
    own_t, own_b = own_contrast
    ref_t, ref_b = (ref_t if own_t else max(ref_t, ref_b)), (ref_b if own_b else max(ref_t, ref_b))
    both &= (ct >= MIN_EDGE_CONTRAST * ref_t) & (cb >= MIN_EDGE_CONTRAST * ref_b)
    if np.count_nonzero(both) < 20:
        return StoreFailure("no-store")
    width = v_b - v_t
    # the cylinder: columns whose width is the cylinder's (caps are narrower; where the store
    # still touches the pylon the top edge found is a shading step inside the body)
    tol = max(0.35, 4.0 * float(median(np.hypot(f_t.sigma_x0[both], f_b.sigma_x0[both]))))
    wm = cylinder_width(width[both], tol, 2.0 * pose.radius / abs(pose.e[0]))
    cyl = both & (np.abs(width - wm) < tol)
    if np.count_nonzero(cyl) < 15:
        return StoreFailure("no-store")
    cyl_b = cyl
    if span is not None:
        # the top edge where it is the silhouette's against the sky only: not within a fit window of
        # a long gap in the cylinder's columns (the pylon, whose outline enters the sky side of the
        # neighbouring columns' profiles and pulls their top edge down by 0.05-0.3 px: the mid-line,
        # and the tail across the axis, with it)
        idx = np.flatnonzero(cyl)
        gaps = np.zeros(len(cyl), bool)
        gaps[idx[0]:idx[-1] + 1] = ~cyl[idx[0]:idx[-1] + 1]
        gaps = _long_runs(gaps, int(np.ceil(GAP_MIN_PX / step)))   # the pylon's, not a speck's or one noisy width
        k = int(np.ceil(GAP_MARGIN_PX / step))
        near = np.convolve(gaps.astype(float), np.ones(2 * k + 1), mode="same") > 0
        clean = cyl & ~near
        if np.count_nonzero(clean) >= MIN_CLEAN_COLUMNS:
            cyl = clean
        ref_b = float(median(cb[cyl]))
        cyl_b = cyl | (span & ok_b & (cb >= MIN_EDGE_CONTRAST * ref_b)
                       & (np.sign(f_b.contrast) == np.sign(median(f_b.contrast[cyl]))))
    lt = robust_line(u_t[cyl], v_t[cyl], f_t.sigma_x0[cyl])
    lb = robust_line(u_b[cyl_b], v_b[cyl_b], f_b.sigma_x0[cyl_b])
    if lt is None or lb is None:
        return StoreFailure("no-store")
    # neighbouring columns see the same (spatially correlated) grain: the line fits' formal
    # covariances are inflated by their residuals' integrated autocorrelation along the edge
    # (both edges' residual autocorrelations averaged: one factor for the frame, which leaves the
    # two edges' relative weights as they were; FilmReader.finish pools it over the film)
    edge_rho = 0.5 * (_edge_acf(lt, u_t[cyl], v_t[cyl], f_t.sigma_x0[cyl], step)
                      + _edge_acf(lb, u_b[cyl_b], v_b[cyl_b], f_b.sigma_x0[cyl_b], step))
    edge_tau = integrated_time(edge_rho)
    lt, lb = replace(lt, cov=lt.cov * edge_tau), replace(lb, cov=lb.cov * edge_tau)
    wt, wb = 1.0 / lt.cov[1, 1], 1.0 / lb.cov[1, 1]
    m = (lt.slope * wt + lb.slope * wb) / (wt + wb)
    var_m = 1.0 / (wt + wb)
    # the mid-line's position from the two edges over the same columns: the caps' narrowing near
    # their tangent points (inside the width test's tolerance) pulls the edges inward alike and
    # cancels in their mean, which a bottom line over other columns would not do
    lb_full, lb = lb, lb
    if cyl_b is not cyl and np.any(cyl_b != cyl):
        lb = robust_line(u_b[cyl], v_b[cyl], f_b.sigma_x0[cyl])
        if lb is None:
            return StoreFailure("no-store")
        lb = replace(lb, cov=lb.cov * edge_tau)
    uref = 0.5 * (lt.u_ref + lb.u_ref)      # the two lines over the same columns: about the same
    c_mid = 0.5 * (lt.at(uref) + lb.at(uref))
    radius = 0.5 * abs(lb.at(uref) - lt.at(uref)) / np.sqrt(1 + m * m)
    phi = np.degrees(np.arctan(m)) + (180.0 if flying_left else 0.0)
    # the axis through (uref, c_mid); put the new origin at the foot of the old tail point
    e = np.array([np.cos(np.radians(phi)), np.sin(np.radians(phi))])
    a0 = np.array([uref, c_mid])
    t_old = np.array([pose.tail_u, pose.tail_v])
    t_foot = a0 + np.dot(t_old - a0, e) * e
    axis_pose = replace(pose, tail_u=float(t_foot[0]), tail_v=float(t_foot[1]), phi_deg=float(phi),
                        radius=float(radius))
    return lt, lb, cyl, m, var_m, uref, e, axis_pose, edge_rho, edge_tau, cyl_b, lb_full, used_opposite


def _across_phi_cov(du: float, var_m: float, m: float, e: np.ndarray) -> float:
    """The covariance (px rad) of the tail's error across the axis (along n = (-e_v, e_u), as
    StorePose.point) with the axis angle's: the mid-line v = c + m (u - u_ref) has independent
    errors in c and m, so its offset at the tail, du from u_ref, moves with the slope by du dm
    (in v; n's v component is e_u), and the angle by dm / (1 + m^2). The tail's across-axis error
    is thus strongly tied to the angle's (the line pivots about u_ref, not about the tail), and so
    is the c.g.'s, which the reduction resolves (reduce.cg_covariance)."""
    return float(np.sign(e[0]) * du * var_m / (1.0 + m * m))


def film_edge_shape(fits) -> tuple | None:
    """The film's limb shape (d, q of the top and the bottom edge): the median over the frames of
    each frame's own shared shape. The store is rigid and the lighting the film's, so the shape is
    one for the film; a frame's own estimate is misled where the pylon's outline is in its columns
    (the first frames, the store hanging under the pylon), and the median leaves those out."""
    shapes = [f.edge_profiles.shape for f in fits if f.edge_profiles is not None and f.edge_profiles.shape is not None]
    if len(shapes) < 3:
        return None
    return tuple(float(v) for v in np.median(np.array(shapes), axis=0))


PHASE_HARMONICS = 2            # Fourier terms of the edge locator's pixel-phase bias
MIN_PHASE_TRAVEL_PX = 2.0      # an edge's rows must sweep this many px along it to calibrate the bias
MIN_PHASE_POINTS = 400         # edge points (per side, over the film) for a calibration


@dataclass(frozen=True)
class PhaseBias:
    """The edge locator's bias as a function of where the edge falls between pixel centres.

    Every column's edge position comes from a model profile (an erf step onto the limb's
    shading) fitted to the pixels across it; where the model and the profile that the optics
    and the pixel grid make differ, the fitted position is pulled toward or away from the pixel
    boundaries, by an amount periodic in the edge's subpixel phase (peak locking, in PIV's
    terms): about +-0.02 px at 0.6 px blur. A tilted edge sweeps the phases along its length
    and its line fit averages the bias out; a store flying level keeps one phase along its
    whole edge, and the bias of the two edges becomes a slope error of the axis (30-50 mdeg
    on a 210 px store, at the frames where the axis crosses the pixel rows).

    ``coef[side]`` (side -1: the top edge, +1: the bottom edge): the cosine and sine
    coefficients (px) of harmonics 1..PHASE_HARMONICS of the bias as a function of the row's
    fractional part; ``sigma``: their standard errors.
    """

    coef: dict
    sigma: dict
    n_points: dict

    def __call__(self, sides: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The bias (px) at each edge point's row (``sides`` -1/+1 per point)."""
        out = np.zeros(len(rows))
        for side, c in self.coef.items():
            m = np.asarray(sides) == side
            out[m] = _phase_basis(np.asarray(rows, float)[m]) @ c
        return out


def _phase_basis(rows: np.ndarray) -> np.ndarray:
    w = 2.0 * np.pi * np.mod(rows, 1.0)
    return np.column_stack([f(k * w) for k in range(1, PHASE_HARMONICS + 1) for f in (np.cos, np.sin)])


def film_rows(fit: StoreFit, shape: tuple | None):
    """One frame's long-edge rows and fits, from its kept profiles, with the film's limb shape (or the
    frame's own straight ramps without one): (rows, fits, ok), or None without kept profiles. One
    batched erf fit: FilmReader.finish computes it once a frame for :func:`edge_phase_bias` and
    :func:`refit_edges` (``rows``)."""
    pr = fit.edge_profiles
    if pr is None or pr.cols is None:
        return None
    if shape is None:
        if pr.ramp is None:
            return None
        return pr.rows(pr.ramp)
    top = pr.sides < 0
    return pr.rows(np.where(top, shape[0], shape[2]), np.where(top, shape[1], shape[3]))


CYLINDER_MARGIN_PX = 1.0       # columns this close to a cap's tangent point are not the cylinder's
GAP_MARGIN_PX = 6.0            # top-edge columns this close to a gap in the cylinder's (the pylon) are left out
GAP_MIN_PX = 12.0              # ... a gap at least this long
MIN_CLEAN_COLUMNS = 10         # ... where at least this many columns are left


def _long_runs(mask: np.ndarray, min_len: int) -> np.ndarray:
    """``mask`` with its runs of True shorter than ``min_len`` cleared."""
    out = np.zeros_like(mask)
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        if b - a >= min_len:
            out[a:b] = True
    return out


def cylinder_span(fit: StoreFit, caps: tuple[float, float] | None):
    """The columns of a frame's kept edge profiles that lie on the cylinder by the film's cap shape
    (semi-axes as fractions of the length, :meth:`FilmReader.cap_ratios`), or None without it."""
    if caps is None:
        return None
    pr, pose = fit.edge_profiles, fit.pose
    s = (pr.cols - pose.tail_u) / pose.e[0]          # along the axis from the tail (axis nearly horizontal)
    return (s >= caps[0] * pose.length + CYLINDER_MARGIN_PX) & (s <= (1.0 - caps[1]) * pose.length
                                                                 - CYLINDER_MARGIN_PX)


def _refit_axis(fit: StoreFit, rows, f, ok, caps=None):
    pr = fit.edge_profiles
    n = len(pr.cols)
    t, b = slice(0, n), slice(n, 2 * n)
    flying_left = float(np.cos(np.radians(fit.pose.phi_deg))) < 0
    return _axis_from_edges((pr.cols, rows[t], _take(f, t), ok[t]), (pr.cols, rows[b], _take(f, b), ok[b]),
                            fit.axis_pose, flying_left, pr.step, span=cylinder_span(fit, caps),
                            opposite=fit.opposite_limbs)


def phase_parts(fit: StoreFit, got, caps: tuple[float, float] | None = None) -> dict:
    """One frame's share of :func:`edge_phase_bias`: side -> (Fourier terms, rows, weights) of its
    long edge's inlier points with the frame's weighted line projected out (Frisch-Waugh), for each
    side whose edge sweeps at least MIN_PHASE_TRAVEL_PX of rows; ``got``: the frame's
    :func:`film_rows`. Empty where the frame says nothing about the bias."""
    out: dict = {}
    pr = fit.edge_profiles
    if got is None or fit.axis_pose is None:
        return out
    rows, f, ok = got
    if not np.all(np.isfinite(rows[ok])):
        return out
    ax = _refit_axis(fit, rows, f, ok, caps)
    if isinstance(ax, StoreFailure):
        return out
    lt = ax[0]
    n = len(pr.cols)
    for side, line, sl, cyl in ((-1, lt, slice(0, n), ax[2]), (1, ax[11], slice(n, 2 * n), ax[10])):
        u, v, sg = pr.cols[cyl], rows[sl][cyl], f.sigma_x0[sl][cyl]
        if len(line.inliers) != len(u) or abs(line.slope) * (u.max() - u.min()) < MIN_PHASE_TRAVEL_PX:
            continue
        k = line.inliers
        u, v, w = u[k], v[k], 1.0 / np.maximum(sg[k], 1e-4) ** 2
        # the frame's weighted line projected out of the rows and of the Fourier terms
        L = np.column_stack([np.ones(len(u)), u - np.average(u, weights=w)])
        X = _phase_basis(v)
        G = L.T @ (L * w[:, None])
        proj = lambda y: y - L @ np.linalg.solve(G, L.T @ (w[:, None] * y if y.ndim == 2 else w * y))  # noqa: E731
        out[side] = (proj(X), proj(v), w)
    return out


def edge_phase_bias(fits, shape: tuple | None, caps: tuple[float, float] | None = None,
                    rows=None, parts=None) -> PhaseBias | None:
    """The film's pixel-phase bias of the long edges (:class:`PhaseBias`), calibrated on its own frames.

    Each side's bias is fitted to the edge points of every frame at once (each side on its own:
    the two edges' profiles differ, the limb's shading and the scan direction): the points' rows
    are one line per frame plus the bias's Fourier terms in the point's subpixel phase, shared by
    the film, by weighted least squares (weights from the points' own standard errors, the inliers
    of the frame's robust line). The lines are projected out frame by frame (Frisch-Waugh), so
    the bias is not attenuated by what a frame's line absorbs of it; a frame whose edge sweeps
    less than MIN_PHASE_TRAVEL_PX of rows along its columns says little about it and is left out.
    None where the film offers too few points (a store level in every frame cannot calibrate it).
    ``rows``: the frames' :func:`film_rows` (in the order of ``fits``), if already computed;
    ``parts``: their :func:`phase_parts`, if already computed (then ``fits`` and ``rows`` are unused).
    """
    if parts is None:
        fits = list(fits)
        if rows is None:
            rows = [film_rows(fit, shape) for fit in fits]
        parts = [phase_parts(fit, got, caps) for fit, got in zip(fits, rows)]
    acc = {-1: [p[-1] for p in parts if -1 in p], 1: [p[1] for p in parts if 1 in p]}
    coef, sigma, count = {}, {}, {}
    for side, parts in acc.items():
        if not parts:
            continue
        X = np.concatenate([p[0] for p in parts])
        r = np.concatenate([p[1] for p in parts])
        w = np.concatenate([p[2] for p in parts])
        if len(r) < MIN_PHASE_POINTS:
            continue
        A = X.T @ (X * w[:, None])
        c = np.linalg.solve(A, X.T @ (w * r))
        dof = max(len(r) - X.shape[1] - 2 * len(parts), 1)
        chi2 = float(np.sum(w * (r - X @ c) ** 2)) / dof
        coef[side] = c
        sigma[side] = np.sqrt(np.diag(np.linalg.inv(A)) * max(chi2, 1.0))
        count[side] = len(r)
    if not coef:
        return None
    return PhaseBias(coef=coef, sigma=sigma, n_points=count)


def refit_edges(fit: StoreFit, shape: tuple | None, bias: PhaseBias | None = None,
                caps: tuple[float, float] | None = None, rows=None) -> StoreFit:
    """The same frame's long edges refitted with a known limb shape (the film's: :func:`film_edge_shape`)
    and corrected for the film's pixel-phase bias (:func:`edge_phase_bias`), and the axis, the tail
    point across it (at the same distance along it) and their errors with them.
    Uses the kept edge profiles (no image); the caps' crossings are left as they were (the axis moves
    by a fraction of a pixel, which moves a vertex fitted over symmetric lines only to second order).
    The frame's fit is returned unchanged where the refit loses edge points or the axis.
    ``rows``: the frame's :func:`film_rows` with ``shape``, if already computed."""
    pr = fit.edge_profiles
    if pr is None or pr.cols is None or fit.axis_pose is None or (shape is None and bias is None and caps is None):
        return fit
    got = film_rows(fit, shape) if rows is None else rows
    if got is None:
        return fit
    rows, f, ok = got
    if not (np.all(np.isfinite(rows[ok]))):
        return fit
    if bias is not None:
        rows = rows - bias(pr.sides, rows)
    # the refit with the film's shape must keep the frame's edge points (over the columns the frame's own
    # fit chose; without a film shape the rows are the frame's own, moved by the phase bias only) ...
    if shape is not None or caps is None:
        ax = _refit_axis(fit, rows, f, ok)
        if isinstance(ax, StoreFailure):
            return fit
        n_pts = int(np.count_nonzero(ax[0].inliers) + np.count_nonzero(ax[1].inliers))
        if n_pts < 0.9 * fit.n_edge_points:
            return fit
    if caps is not None:
        # ... and the axis is then taken from the columns the film's cap shape says are the cylinder's
        ax = _refit_axis(fit, rows, f, ok, caps)
        if isinstance(ax, StoreFailure):
            return fit
        n_pts = int(np.count_nonzero(ax[0].inliers) + np.count_nonzero(ax[11].inliers))
    lt, lb, cyl, m, var_m, uref, e, axis_pose, edge_rho, edge_tau, _, _, _ = ax
    old = fit.axis_pose
    s_tail = float(np.dot(np.array([fit.pose.tail_u, fit.pose.tail_v]) - old.point(0.0), old.e))
    tail_pt = axis_pose.point(s_tail)
    du = tail_pt[0] - uref
    var_across = 0.25 * (lt.cov[0, 0] + lb.cov[0, 0]) + du * du * var_m
    cov_across_phi = _across_phi_cov(du, var_m, m, e)
    pose = replace(fit.pose, tail_u=float(tail_pt[0]), tail_v=float(tail_pt[1]), phi_deg=axis_pose.phi_deg,
                   radius=axis_pose.radius)
    sig_st = fit.sigma_tail_along if np.isfinite(fit.sigma_tail_along) else fit.sigma_tail
    return replace(fit, pose=pose, axis_pose=axis_pose, var_across=float(var_across), cov_across_phi=cov_across_phi,
                   sigma_tail=float(np.sqrt(0.5 * (sig_st**2 + var_across))),
                   sigma_phi_deg=float(np.degrees(np.sqrt(var_m) / (1 + m * m))), n_edge_points=n_pts,
                   edge_rho=edge_rho, edge_tau=float(edge_tau))


EDGE_ACF_SPAN_PX = 8.0     # lags (px along the edge) over which the edge residuals' autocorrelation is summed


def _edge_acf(line, u, v, sig, step: int) -> np.ndarray:
    """The autocorrelation of a line fit's normalised residuals along its edge (columns ``step``
    px apart) at lags up to EDGE_ACF_SPAN_PX: its integrated time is the factor by which
    correlated edge errors inflate the variance of the line's parameters over the formal
    (independent-points) covariance."""
    lags = max(1, int(np.ceil(EDGE_ACF_SPAN_PX / step)))
    inl = line.inliers
    if np.count_nonzero(inl) < 10:
        out = np.zeros(lags + 1)
        out[0] = 1.0
        return out
    u, v, sig = u[inl], v[inl], np.maximum(sig[inl], 1e-4)
    idx = np.round((u - u.min()) / step).astype(int)
    return residual_acf([(idx, (v - line.at(u)) / sig)], lags)


def caps_core(fit: StoreFit, tail_ratio: float, nose_ratio: float):
    """The known-shape cap fits of :func:`refit_caps` (before their standard errors), to pass to it
    as ``core`` when the same frame is refitted twice (residuals first, then with their correlation):
    (tail, nose, info, length), or None where the frame keeps its fit."""
    if fit.tail_lines is None or fit.nose_lines is None or fit.axis_pose is None:
        return None
    s_t0 = float(np.dot(np.array([fit.pose.tail_u, fit.pose.tail_v]) - fit.axis_pose.point(0.0), fit.axis_pose.e))
    L = fit.pose.length
    info = {"tail": {}, "nose": {}}
    for _ in range(2):
        tail = _fit_cap(fit.tail_lines, tail_ratio * L, fixed_a=True, out=info["tail"])
        nose = _fit_cap(fit.nose_lines, nose_ratio * L, fixed_a=True, out=info["nose"])
        if tail is None or nose is None:
            return None
        L = nose[0] - tail[0]
    if abs(tail[0] - s_t0) > 3.0 * max(fit.sigma_tail, 0.1) + 0.5:
        return None                                # the free fit is far off: keep it
    return tail, nose, info, L


def refit_cap_kind(fit: StoreFit, end: str, kind: str) -> StoreFit:
    """The frame's fit with one cap (``end``: "tail_lines" or "nose_lines") read as ``kind`` (the film's:
    ellipse or ogive), its vertex and semi-axis refitted free from the kept crossings (no image needed);
    the fit as it was where the refit fails."""
    lines = replace(getattr(fit, end), kind=kind)
    a_old = fit.pose.tail_a if end == "tail_lines" else fit.pose.nose_a
    got = _fit_cap(lines, a_old, fixed_a=False)
    if got is None or fit.axis_pose is None:
        return fit
    s_v, sig, a = got
    s_tail = float(np.dot(np.array([fit.pose.tail_u, fit.pose.tail_v]) - fit.axis_pose.point(0.0), fit.axis_pose.e))
    s_nose = s_tail + fit.pose.length
    if end == "tail_lines":
        tail_pt = fit.axis_pose.point(s_v)
        pose = replace(fit.pose, tail_u=float(tail_pt[0]), tail_v=float(tail_pt[1]), length=float(s_nose - s_v),
                       tail_a=float(a))
        return replace(fit, pose=pose, tail_lines=lines, sigma_tail_along=float(sig))
    pose = replace(fit.pose, length=float(s_v - s_tail), nose_a=float(a))
    return replace(fit, pose=pose, nose_lines=lines, sigma_nose_along=float(sig))


def refit_caps(fit: StoreFit, tail_ratio: float, nose_ratio: float, *, residuals: dict | None = None,
               rho: dict | None = None, core=None) -> StoreFit:
    """The same frame's fit with the caps' semi-axes known: a = ratio x apparent length.

    The store is rigid, so its caps' semi-axes are a fixed fraction of its length (both
    foreshortened alike by out-of-plane yaw, both scaled alike by zoom); from the film's
    frames together (:meth:`dropfilm.locate.track.FilmReader.finish`) that fraction is
    known far better than one frame's near-vertex lines see it, and with a known the
    vertex is no longer correlated with it. Refits the stored crossings; no image needed.

    ``residuals`` (a dict), if given, receives each cap's normalised residuals on its line
    grid ("tail", "nose": (line index, residual) of the lines used), from which the film's
    line-to-line autocorrelation is estimated (:func:`dropfilm.locate.uncertainty.residual_acf`).
    ``rho`` ({"tail": acf, "nose": acf}), if given: the vertices' standard errors are the
    sandwich estimate with that correlation between the crossings of neighbouring lines
    (:func:`dropfilm.locate.uncertainty.sandwich_variance`) instead of the formal ones,
    which assume independent lines (they are 1 px apart; the grain is correlated over ~2 px).
    ``core``: this frame's :func:`caps_core` with the same ratios, if already computed.
    """
    if core is None:
        core = caps_core(fit, tail_ratio, nose_ratio)
    if core is None:
        return fit
    tail, nose, info, L = core
    (s_tail, sig_st, a_t), (s_nose, sig_sn, a_n) = tail, nose
    sigmas = []
    for key, lines, sig0 in (("tail", fit.tail_lines, sig_st), ("nose", fit.nose_lines, sig_sn)):
        d = info[key]
        idx = np.round(lines.n - lines.n.min()).astype(int)
        use = d["w"] > 0
        if residuals is not None:
            residuals[key] = (idx[use], d["r"][use])
        if rho is not None and rho.get(key) is not None and np.count_nonzero(use) >= 2:
            var = sandwich_variance(d["A"], d["w"] / lines.sig**2, lines.sig, idx, rho[key], d["scale2"])
            sig0 = float(np.sqrt(max(var[0, 0], 0.0)))
        sigmas.append(sig0)
    sig_st, sig_sn = sigmas
    tail_pt = fit.axis_pose.point(s_tail)
    pose = replace(fit.pose, tail_u=float(tail_pt[0]), tail_v=float(tail_pt[1]), length=float(L),
                   tail_a=float(a_t), nose_a=float(a_n))
    return replace(fit, pose=pose, sigma_tail=float(np.sqrt(0.5 * (sig_st**2 + fit.var_across))),
                   sigma_length=float(np.hypot(sig_st, sig_sn)), sigma_tail_along=sig_st, sigma_nose_along=sig_sn)


def _axis_points(pose: StorePose, S: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image positions (u, v px, float32) of the points S px along ``pose``'s axis from its tail point
    and n px across it (S and n broadcast against each other)."""
    e = pose.e
    nv = np.array([-e[1], e[0]])
    return ((pose.tail_u + S * e[0] + n * nv[0]).astype(np.float32),
            (pose.tail_v + S * e[1] + n * nv[1]).astype(np.float32))


def _coarse_end(gray, pose: StorePose, s_end: float, direction: float, span: float) -> float:
    """Where the body ends along its axis, to a pixel or so: the strongest step of the body's
    sign (body level inside, sky level beyond) in the mean profile of the lines within 0.3 b
    of the axis.

    A step detector (the difference of the means of STEP_HALF_PX samples on either side)
    rather than the outermost half-way crossing: on a low-contrast, grainy film the crossing
    rule is carried outward by every dip of the sky's noise (harsh film: 33 px too long).
    """
    s = s_end + np.arange(-span, span + 1.0, 1.0)
    n = np.linspace(-0.3, 0.3, 7) * pose.radius
    mu, mv = _axis_points(pose, s[None, :], n[:, None])
    prof = cv2.remap(gray, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).mean(axis=0)
    if direction < 0:
        prof, s = prof[::-1], s[::-1]               # from inside the body outward
    k = max(3, len(prof) // 8)
    body, sky = float(median(prof[:k])), float(median(prof[-k:]))
    if abs(body - sky) < 1e-3 or len(prof) < 2 * STEP_HALF_PX + 2:
        return s_end
    c = np.concatenate([[0.0], np.cumsum(prof)])
    w = STEP_HALF_PX
    j = np.arange(w, len(prof) - w + 1)              # a step between samples j-1 and j
    step = ((c[j + w] - c[j]) - (c[j] - c[j - w])) / w * np.sign(sky - body)
    i = int(j[np.argmax(step)])
    return float(0.5 * (s[i - 1] + s[i]))


STEP_HALF_PX = 5         # samples on each side of the coarse end's step detector


@dataclass(frozen=True)
class CapLines:
    """One cap's outline crossings: lines at offsets n (px) across the axis, crossing s (px along
    the axis, curvature correction not yet applied), their standard errors and use mask."""

    direction: float
    n: np.ndarray
    s_obs: np.ndarray
    sig: np.ndarray
    ok: np.ndarray
    radius: float
    blur: float
    sky: SkyTerms | None = None     # what the crossings were fitted from, to refit them with a pooled sky slope
    kind: str = "ellipse"           # the cap's outline: "ellipse" (an ellipsoid) or "ogive" (a tangent ogive)


@dataclass(frozen=True)
class SkyTerms:
    """One cap's line profiles and its sky's slope terms (unshrunk), kept so that the film's reader
    can refit the crossings with the slope pooled over neighbouring frames (:func:`pool_sky_slopes`)."""

    prof: np.ndarray        # (lines, samples) the lines' samples
    ds: np.ndarray          # (lines, samples) px along the line from the predicted crossing
    width: np.ndarray       # (lines,) the erf's known width along each line (blur / cos beta)
    s_pred: np.ndarray      # (lines,) the predicted crossings (s px)
    flat: EdgeFit           # the flat-sky fit (the start of the test on the sloped one)
    beta: np.ndarray        # (2,) the slope's terms beta0 + beta1 n / b, grey per px of +s
    var: np.ndarray         # (2,) their variances (inflated for the grain's correlation)
    pose: StorePose | None = None  # the pose the lines were sampled about (their image positions: :func:`line_points`)


def line_points(st: SkyTerms, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image positions (u, v px; (lines, samples) float32) of a cap's line samples: the lines at
    offsets ``n`` across the axis of the pose they were sampled about."""
    return _axis_points(st.pose, st.s_pred[:, None] + st.ds, np.asarray(n, float)[:, None])


def _cap_lines(gray, pose: StorePose, s_end: float, a_guess: float, direction: float, half: int, blur: float,
               extent: float | None = None) -> CapLines | None:
    """Sample one cap's outline (see :func:`_cap_vertex`): the crossings of lines parallel to the axis."""
    b = pose.radius
    if extent is None:
        extent = TAIL_EXTENT if direction < 0 else NOSE_EXTENT
    n = np.arange(-np.floor(extent * b), np.floor(extent * b) + 1)
    g = np.sqrt(np.clip(1 - (n / b) ** 2, 1e-6, 1))
    a = float(np.clip(a_guess, 0.3 * b, 6 * b)) if np.isfinite(a_guess) else b
    cosb = 1.0 / np.sqrt(1.0 + (a * n / (b * b * g)) ** 2)
    stretch = 1.0 / np.maximum(cosb, 0.25)
    s_pred = s_end - direction * a * (1 - g)
    k = np.arange(-half - 2, half + 3, dtype=float)
    ds = k[None, :] * stretch[:, None]                      # (lines, samples), scanning in +s
    prof = cv2.remap(gray, *_axis_points(pose, s_pred[:, None] + ds, n[:, None]), cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REPLICATE)
    # the blur is known from the cylinder's edges: fit position and levels only
    prof = prof.astype(float)
    fit = fit_erf_edges(prof, ds, s0=blur * stretch, fix_s=True)
    ok = fit.ok.copy()
    if np.count_nonzero(ok) < 5:
        return None
    # the sky beyond each line's crossing, sampled farther out than the fit's window (more samples
    # over a longer span make its slope precise), from 2.5 blurs beyond the outline on: 2.5 blur /
    # cos(beta) along the line, unclipped (a near-tangent line leaves the blurred outline slowly)
    sky_d = direction * (2.5 * blur / np.maximum(cosb, 0.1)[:, None] + np.arange(SKY_SPAN_PX + 1.0)[None, :])
    sky = cv2.remap(gray, *_axis_points(pose, s_pred[:, None] + fit.x0[:, None] + sky_d, n[:, None]),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    terms = _sky_terms(sky.astype(float), sky_d, ok & np.isfinite(fit.x0), n / b)
    st = None if terms is None else SkyTerms(prof=prof, ds=ds, width=blur * stretch, s_pred=s_pred, flat=fit,
                                             beta=terms[0], var=terms[1], pose=pose)
    s_obs, sig, ok = _crossings(st, direction, fit, None if terms is None else _shrunk_slope(*terms, n / b))
    return CapLines(direction=float(direction), n=n, s_obs=s_pred + s_obs, sig=sig, ok=ok, radius=float(b),
                    blur=float(blur), sky=st)


def _crossings(st: SkyTerms | None, direction: float, flat: EdgeFit, slope):
    """The lines' crossings (px from the predicted ones), their standard errors and use mask: the
    flat-sky fit's, or where a sky slope (per line) is given, the fit with it as a known ramp on the
    sky side. The body's side is flat (its shading depends on n only); the ramp model puts the
    slope on the far side (x > x0), so the tail's lines (sky at smaller s) are fitted reversed.
    (each from a cold start: started from the flat-sky fit, a line whose crossing the sky's slope moves
    stays near it and passes the test below, which on the harsh film made the tail 0.77 -> 1.13 px)"""
    x0, sig, ok = flat.x0, flat.sigma_x0, flat.ok.copy()
    if slope is not None and st is not None:
        if direction > 0:
            fit2 = fit_erf_edges(st.prof, st.ds, s0=st.width, fix_s=True, ramp=slope)
            x2 = fit2.x0
        else:
            fit2 = fit_erf_edges(st.prof[:, ::-1], -st.ds[:, ::-1], s0=st.width, fix_s=True, ramp=-slope)
            x2 = -fit2.x0
        ok2 = ok & fit2.ok & (np.abs(x2 - flat.x0) < 1.0)
        if np.count_nonzero(ok2) >= 5:
            x0, sig, ok = x2, fit2.sigma_x0, ok2
    return x0, np.maximum(sig, 1e-3), ok


SKY_SPAN_PX = 12         # px along a cap line over which the sky's slope beyond the crossing is measured
SKY_LINE_CORR = 2.0      # variance inflation of the sky slope: neighbouring lines (1 px apart) see the same grains
SKY_SHRINK_K = 4.0       # a sky slope term is used only beyond this many of its standard errors (and shrunk;
                         # 4: the vertex with 3-6 % grain is then as precise as with a flat-sky model)


def _sky_terms(sky, d, use, nb):
    """The sky's intensity slope along a cap's lines (per px of +s): its two terms and their
    variances, (beta, var), from the sky samples ``sky`` (lines, K) at offsets ``d`` (lines, K; px
    of s from each line's crossing) of the ``use`` lines; None when too few lines are usable.

    A flat-sky step model fitted across a sky gradient g puts the step's middle off by about
    g W / c (W the sky side's span in the fit, c the contrast): a cloud's edge behind a cap moves
    its vertex by a tenth of a pixel, and as the clouds drift (a pixel or two a frame) the error
    wanders from frame to frame. The samples are fitted jointly by a level per line and a slope
    beta0 + beta1 n / b (the sky behind a cap is smooth on the cap's scale). The terms' standard
    errors come from the residuals (inflated by their autocorrelation along the lines and by
    SKY_LINE_CORR across them: grain). Before use each term is shrunk toward zero
    (:func:`_shrunk_slope`): a clear sky's slope estimate is grain, and correcting for it would
    only add that noise to the vertex.
    """
    if np.count_nonzero(use) < 5:
        return None
    y, x, q = sky[use], d[use], nb[use]
    yc = y - y.mean(axis=1, keepdims=True)
    xc = x - x.mean(axis=1, keepdims=True)
    X = np.stack([xc, xc * q[:, None]], axis=-1).reshape(-1, 2)
    N = X.T @ X
    if not np.all(np.isfinite(N)) or np.linalg.cond(N) > 1e8:
        return None
    M = np.linalg.inv(N)
    beta = M @ (X.T @ yc.reshape(-1))
    r = yc - (X @ beta).reshape(yc.shape)
    den = float(np.sum(r * r))
    tau = 1.0
    if den > 0:
        rho = [float(np.sum(r[:, k:] * r[:, :-k])) / den for k in (1, 2)]
        tau = max(1.0, 1.0 + 2.0 * sum(max(v, 0.0) for v in rho))
    dof = max(r.size - len(q) - 2, 1)
    return beta, np.maximum(np.diag(M) * den / dof * tau * SKY_LINE_CORR, 1e-30)


def _shrunk_slope(beta, var, nb):
    """The slope per line from its terms, each shrunk by max(0, 1 - (k se / beta)^2), k = SKY_SHRINK_K."""
    se = np.sqrt(var)
    beta = beta * np.clip(1.0 - (SKY_SHRINK_K * se / np.maximum(np.abs(beta), 1e-30)) ** 2, 0.0, 1.0)
    return beta[0] + beta[1] * nb



SKY_POOL_FRAMES = 5      # a cap's sky slope pooled over up to this many frames either side (the film's refit) ...
SKY_POOL_PX = 8.0        # ... whose cap lies within this many px of the frame's: the same sky behind it


def pool_sky_slopes(fits: dict) -> dict:
    """Every frame's cap crossings refitted with the sky's slope pooled over its neighbouring frames.

    The slope behind a cap (:func:`_sky_terms`) is a cloud's, which changes slowly from frame to
    frame as the cloud drifts and the store moves, while its estimate's error is the frame's own
    grain. One frame's estimate is used only where it stands out of that grain
    (SKY_SHRINK_K standard errors, shrunk), so a gentle cloud gradient goes uncorrected, and its
    bias on the vertex wanders with the cloud: an error the identification takes for motion. Here
    the terms of the frames within SKY_POOL_FRAMES whose cap lies within SKY_POOL_PX of this
    frame's (the same sky behind it) are averaged by their variances, and the average, shrunk by
    its own smaller standard error, is the ramp of this frame's crossings. ``fits``: frame ->
    StoreFit; returns the same with the caps' lines refitted (a cap without sky terms unchanged).
    """
    out = dict(fits)
    frames = sorted(fits)
    for key in ("tail_lines", "nose_lines"):
        terms, where = {}, {}
        for f in frames:
            lines = getattr(fits[f], key)
            if lines is not None and lines.sky is not None:
                p = fits[f].pose
                terms[f] = lines.sky
                where[f] = p.point(0.0) if key == "tail_lines" else p.point(p.length)
        for f, st in terms.items():
            near = [g for g in range(f - SKY_POOL_FRAMES, f + SKY_POOL_FRAMES + 1)
                    if g in terms and np.hypot(*(where[g] - where[f])) <= SKY_POOL_PX]
            w = np.array([1.0 / terms[g].var for g in near])                 # (frames, 2)
            beta = np.sum(w * np.array([terms[g].beta for g in near]), axis=0) / np.sum(w, axis=0)
            lines = getattr(fits[f], key)
            nb = lines.n / lines.radius
            slope = _shrunk_slope(beta, 1.0 / np.sum(w, axis=0), nb)
            if np.array_equal(slope, _shrunk_slope(st.beta, st.var, nb)):
                continue                                  # (a clear sky: both shrunk to nothing) as fitted
            x0, sig, ok = _crossings(st, lines.direction, st.flat, slope)
            out[f] = replace(out[f], **{key: replace(lines, s_obs=st.s_pred + x0, sig=sig, ok=ok)})
    return out


def background_crossings(st: SkyTerms, direction: float, x0, bg: np.ndarray, iterations: int = 2,
                         bg_var: np.ndarray | None = None):
    """The lines' crossings (px from the predicted ones) fitted with the sky behind them known: ``bg``
    (lines, samples) the sky's level at the profile's samples as seen in other frames (only its shape
    along each line matters: a constant is the step's level). The profile is
    I = a + c Phi_sky + T, T the blurred sky structure on the sky side: b(x) Phi_sky(z) + b'(x) w phi(z)
    (exact for a linear b: the ramp model's term), Phi_sky = Phi(direction (x - x0) / w). Fitted by
    a fixed point: T at the last x0 is taken out and the flat-sky step refitted (T's dependence on x0
    is a fraction b' w / c of the step's). ``x0`` the start (px from the predicted crossings).
    Returns (x0, sigma, ok) and, given ``bg_var`` (the sky's variance at each sample), also the
    crossings' variance from the sky's error (linearised: the erf fit's x0 row of its pseudo-inverse
    applied to the sky's error on the sky side)."""
    w = st.width[:, None]
    step = np.maximum(st.ds[:, 1] - st.ds[:, 0], 1e-9)             # the lines' samples are evenly spaced
    db = np.gradient(bg, axis=1) / step[:, None]
    rows = np.arange(len(bg))
    x = np.asarray(x0, float).copy()
    fit = None
    for _ in range(iterations):
        xs = np.where(np.isfinite(x), x, 0.0)
        z = (st.ds - xs[:, None]) / w
        phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
        # the sky relative to its level at the crossing: the step's own level and contrast stay the fit's
        k = np.clip((xs - st.ds[:, 0]) / step, 0.0, bg.shape[1] - 1.000001)
        i = k.astype(int)
        at = bg[rows, i] + (k - i) * (bg[rows, i + 1] - bg[rows, i])
        T = (bg - at[:, None]) * ndtr(direction * z) + direction * db * w * phi
        fit = fit_erf_edges(st.prof - T, st.ds, s0=st.width, fix_s=True, start=fit)
        x = fit.x0
    out = (fit.x0, np.maximum(fit.sigma_x0, 1e-3), fit.ok)
    if bg_var is None:
        return out
    xs = np.where(np.isfinite(fit.x0), fit.x0, 0.0)
    z = (st.ds - xs[:, None]) / w
    phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
    J = np.stack([np.ones_like(z), ndtr(z), -fit.contrast[:, None] * phi / w], axis=-1)      # (lines, samples, 3)
    with np.errstate(invalid="ignore"):
        N = np.einsum("lsi,lsj->lij", J, J)
        ok = np.isfinite(N).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.where(np.isfinite(N), N, 0.0))) > 1e-12)
        Ninv = np.linalg.inv(np.where(ok[:, None, None], N, np.eye(3)))
        g = np.einsum("lj,lsj->ls", Ninv[:, 2, :], J)                      # d x0 / d sample
        var = np.sum((g * ndtr(direction * z)) ** 2 * bg_var, axis=1)
    return out + (np.where(ok, var, np.inf),)


OGIVES = True           # caps may be read as tangent ogives (_cap_vertex)
OGIVE_GAIN = 0.6        # a cap is read as an ogive where that fit's chi-square is under this fraction of the
                        # ellipse's (a pointed tip, which the ellipse's rounded vertex overshoots)
OGIVE_TIP_BLURS = 1.5   # the ogive's lines within this many blurs of its tip are left out (the blur rounds the
                        # point, which no curvature correction describes)


def _ogive_h(n, a: float, b: float):
    """A tangent ogive's outline behind its tip: h(n) = a - x(n) along the axis at |n| across it, x measured
    from the cylinder's end (the ogive's arc has radius rho = (a^2 + b^2) / (2 b)), with x(n)."""
    rho = (a * a + b * b) / (2.0 * b)
    x = np.sqrt(np.maximum(rho * rho - (np.abs(n) + rho - b) ** 2, 0.0))
    return a - x, x, rho


def _fit_ogive_at(lines: CapLines, a: float, w0):
    """The tangent ogive of length ``a`` fitted to a cap's crossings: (s_v, chi-square per dof, weights,
    residuals, y) with Huber weights, its blurred outline's offset sigma^2 / (2 rho cos beta) added back."""
    b, blur, direction, n = lines.radius, lines.blur, lines.direction, lines.n
    h, x, rho = _ogive_h(n, a, b)
    corr = direction * blur ** 2 / (2.0 * np.maximum(x, 0.25 * rho))
    y = lines.s_obs + corr + direction * h
    sig2 = lines.sig ** 2
    w = w0.copy()
    s_v = np.nan
    for _ in range(3):
        if not np.any(w > 0):
            return None
        s_v = float(np.sum(w * y) / np.sum(w))
        ar = np.abs((y - s_v) / lines.sig)
        scale = max(1.4826 * float(median(ar[w0 > 0])), 1.0)
        w = _huber_weights(ar, scale, w0 > 0, sig2)
    chi2 = float(np.sum(w * (y - s_v) ** 2) / max(np.count_nonzero(w) - 2, 1))
    return s_v, chi2, w, (y - s_v) / lines.sig, y


def _fit_cap_ogive(lines: CapLines, a_guess: float, fixed_a: bool = False, out: dict | None = None):
    """Fit a tangent ogive s(n) = s_v - direction h(n; a) (:func:`_ogive_h`) to a cap's crossings: its
    length a over a grid (or ``a_guess`` with ``fixed_a``), the vertex linear for each. As :func:`_fit_cap`."""
    b = lines.radius
    w0 = (lines.ok & (np.abs(lines.n) >= OGIVE_TIP_BLURS * lines.blur)) / lines.sig ** 2
    if np.count_nonzero(w0) < 5:
        return None
    if fixed_a:
        grid = [float(a_guess)]
    else:     # a coarse grid of lengths, then a finer one about the best
        grid = list(b * np.exp(np.linspace(np.log(0.5), np.log(7.0), 12)))
    best = None
    for a in grid:
        got = _fit_ogive_at(lines, a, w0)
        if got is not None and (best is None or got[1] < best[1][1]):
            best = (a, got)
    if best is None:
        return None
    if not fixed_a:
        step = (7.0 / 0.5) ** (1.0 / 11)
        for a in best[0] * step ** np.linspace(-1.0, 1.0, 9):
            got = _fit_ogive_at(lines, a, w0)
            if got is not None and got[1] < best[1][1]:
                best = (a, got)
    a, (s_v, chi2, w, r, y) = best
    # the vertex's variance with the length free: from the two-parameter design at the best length
    da = 1e-3 * a
    dh = (_ogive_h(lines.n, a + da, b)[0] - _ogive_h(lines.n, a - da, b)[0]) / (2 * da)
    A = np.stack([np.ones_like(dh), -lines.direction * dh], axis=1)
    if fixed_a:
        A = A[:, :1]
    N = (A * w[:, None]).T @ A
    try:
        cov = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return None
    var_v = cov[0, 0] * max(chi2, 1.0)
    if out is not None:
        out.update(A=A, w=w * lines.sig ** 2, r=r, scale2=max(chi2, 1.0), chi2=chi2)
    return float(s_v), float(np.sqrt(max(var_v, 0.0))), float(a)


def _fit_cap(lines: CapLines, a_guess: float, fixed_a: bool = False, out: dict | None = None):
    """Fit the ellipse s(n) = s_v - direction a (1 - sqrt(1 - n^2 / b^2)) to a cap's crossings (or, for
    ``lines.kind`` "ogive", the tangent ogive: :func:`_fit_cap_ogive`).

    Returns (s_vertex, sigma_s, semi-axis a) or None. ``out`` (a dict), if given, receives the
    final design matrix, weights and normalised residuals (for :func:`refit_caps`'s sandwich errors).
    """
    if lines.kind == "ogive":
        return _fit_cap_ogive(lines, a_guess, fixed_a, out)
    b, blur, direction, n = lines.radius, lines.blur, lines.direction, lines.n
    ok, sig, s_obs = lines.ok, lines.sig, lines.s_obs
    g = np.sqrt(np.clip(1 - (n / b) ** 2, 1e-6, 1))
    a = float(np.clip(a_guess, 0.3 * b, 6 * b)) if np.isfinite(a_guess) else b
    A = np.stack([np.ones_like(g), direction * (g - 1.0)], axis=1)
    if fixed_a:
        A = A[:, :1]
    sig2 = sig**2
    w = ok / sig2
    corr = np.zeros_like(g)
    p = cov = y = None
    t = np.arcsin(np.clip(n / b, -1, 1))
    sin2, cos_t = np.sin(t) ** 2, np.cos(t)
    cos2 = cos_t ** 2
    for it in range(3):
        if it:
            # the blurred outline lies sigma^2 kappa / 2 inside, along its normal; along s that is
            # sigma^2 kappa / (2 cos beta), with the ellipse's curvature kappa and normal angle beta
            q = a**2 * sin2 + b**2 * cos2
            kappa = a * b / q**1.5
            cb = np.abs(b * cos_t) / np.sqrt(q)
            corr = direction * blur**2 * kappa / (2.0 * np.maximum(cb, 0.25))
        known = 0.0 if not fixed_a else direction * a * (g - 1.0)
        y = s_obs + corr - known
        if fixed_a and it == 0:
            w = _robust_start(y, sig, ok, w)
        for _ in range(3):
            Aw = A * w[:, None]
            N = Aw.T @ A
            if fixed_a:                      # 1 x 1: the inverse is the reciprocal
                if N[0, 0] == 0.0:
                    return None
                cov = 1.0 / N
            else:
                try:
                    cov = np.linalg.inv(N)
                except np.linalg.LinAlgError:
                    return None
            p = cov @ (Aw.T @ y)
            ar = np.abs((y - A @ p) / sig)
            scale = max(1.4826 * float(median(ar[ok])), 1.0)
            w = _huber_weights(ar, scale, ok, sig2)
        if not fixed_a:
            # near the vertex the lines barely see the cap's length: keep it in a sane range
            a = float(np.clip(p[1], 0.3 * b, 6 * b)) if np.isfinite(p[1]) else np.nan
        if not (np.isfinite(a) and np.isfinite(p[0])):
            return None
    s_v = float(p[0])
    chi2 = float(np.sum(w * (y - A @ p) ** 2) / max(np.count_nonzero(w) - A.shape[1], 1))
    var_v = cov[0, 0] * max(chi2, 1.0)
    if out is not None:
        out.update(A=A, w=w * sig**2, r=(y - A @ p) / sig, scale2=max(chi2, 1.0), chi2=chi2)
    return s_v, float(np.sqrt(max(var_v, 0.0))), a


def _huber_weights(ar, scale, ok, sig2):
    """A cap fit's line weights: Huber's (full within 2 robust scales, then falling as 1/r), none
    beyond 4 scales (gross outliers), over the lines' variances ``sig2``; ``ar`` the |normalised residuals|."""
    return ok * (ar < 4.0 * scale) * np.where(ar < 2 * scale, 1.0, 2 * scale / np.maximum(ar, 1e-12)) / sig2


CAP_CONTAMINATED_SCALE = 4.0   # a cap's lines are contaminated when, about the weighted mean, their normalised
                               # residuals' robust scale exceeds this (clean caps: 1-3.5; a dust speck on the tip: ~11)


def _robust_start(y, sig, ok, w):
    """The weights to start a known-shape cap fit from: the usual (1 / sigma^2) unless the lines
    about the weighted mean are contaminated (robust scale over CAP_CONTAMINATED_SCALE), in
    which case the Huber weights about the lines' median. A dust speck on the vertex moves a few
    of the best-determined lines (those nearest the axis) by its size; they outweigh the rest,
    the weighted mean follows them, every residual is then large and none is rejected (the
    bundled clean-c film's frame 29: +1.7 px of length, gated although it passes)."""
    from dropfilm.locate.edges import median
    if np.count_nonzero(ok) < 5:
        return w
    p = float(np.sum(w * y) / max(np.sum(w), 1e-30))
    ar = np.abs((y - p) / sig)
    scale = 1.4826 * float(median(ar[ok]))
    if scale <= CAP_CONTAMINATED_SCALE:
        return w
    p = float(median(y[ok]))
    ar = np.abs((y - p) / sig)
    scale = max(1.4826 * float(median(ar[ok])), 1.0)
    return _huber_weights(ar, scale, ok, sig**2)


def _cap_vertex(gray, pose: StorePose, s_end: float, a_guess: float, direction: float, half: int, blur: float,
                fixed_a: bool = False, extent: float | None = None, kind: str | None = None):
    """The cap's vertex along the axis (s, px from the pose's tail) by an ellipse fit of its outline.

    Lines parallel to the axis at offsets n (1 px apart) are sampled (bicubic) across the
    predicted outline (vertex ``s_end``, semi-axes ``a_guess`` along the axis and the
    cylinder's radius b across). Along such a line the body's shading is constant (it
    depends on n only), so each crossing is a clean step; where the outline meets the
    line at an angle beta from its normal, the step is blurred to sigma / cos(beta) along
    the line, and the window and the erf fit's (known) width are stretched to match.
    The crossings s(n) are fitted by s(n) = s_v - direction a (1 - sqrt(1 - n^2 / b^2)),
    linear in (s_v, a), with Huber weights and rejection of gross outliers. A blurred
    convex outline's half-contrast contour lies sigma^2 kappa / 2 inside the true one
    along its normal (kappa its curvature), sigma^2 kappa / (2 cos beta) along the line,
    which is added back.

    ``direction`` -1 for the tail (the outline is at s > s_v), +1 for the nose.
    ``extent``: lines out to |n| <= extent b (default TAIL_EXTENT: farther out a fin
    rooted on the cone would be met before the body's outline; NOSE_EXTENT at the nose).
    The far lines fix the cap's semi-axis a, which the near ones see only weakly.
    ``fixed_a``: take ``a_guess`` as the cap's known semi-axis and fit the vertex only.
    ``kind``: the cap's shape ("ellipse" or "ogive") where the film has decided it; None: both are fitted
    and the ogive taken where it holds clearly better (OGIVE_GAIN).
    Returns (s_vertex, sigma_s, semi-axis a, CapLines) or None.
    """
    lines = _cap_lines(gray, pose, s_end, a_guess, direction, half, blur, extent)
    if lines is None:
        return None
    if kind is not None:        # the film's cap shape is known: that fit only
        lines = replace(lines, kind=kind)
        out = _fit_cap(lines, a_guess, fixed_a)
        return None if out is None else (*out, lines)
    info: dict = {}
    out = _fit_cap(lines, a_guess, fixed_a, out=info)
    if OGIVES and out is not None:
        # a pointed cap (an ogive's tip) is overshot by the ellipse's rounded vertex: where the ogive holds
        # the crossings clearly better, the cap is read as one
        og_info: dict = {}
        ogive = replace(lines, kind="ogive")
        og = _fit_cap(ogive, a_guess, fixed_a, out=og_info)
        if og is not None and og_info["chi2"] < OGIVE_GAIN * info["chi2"]:
            return (*og, ogive)
    return None if out is None else (*out, lines)


def capsule_outline(length: float, radius: float, phi_deg: float, cap_a: float) -> np.ndarray:
    """A thin-line outline of a capsule (elliptic caps of semi-axis cap_a), float32, centred."""
    half = int(np.ceil(0.5 * length + radius)) + 3
    t = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    s = np.linspace(0, length, max(int(length * 2), 8))
    hw = np.full_like(s, radius)
    st = s < cap_a
    hw[st] = radius * np.sqrt(np.clip(1 - ((cap_a - s[st]) / cap_a) ** 2, 0, 1))
    sn = s > length - cap_a
    hw[sn] = radius * np.sqrt(np.clip(1 - ((s[sn] - (length - cap_a)) / cap_a) ** 2, 0, 1))
    p = np.radians(phi_deg)
    e = np.array([np.cos(p), np.sin(p)])
    nv = np.array([-e[1], e[0]])
    for sgn in (-1, 1):
        pts = (half + (s - length / 2)[:, None] * e + (sgn * hw)[:, None] * nv)
        cv2.polylines(t, [np.round(pts * 16).astype(np.int32)], False, 1.0, 1, cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(t, (0, 0), 0.7)


def search_store(gray: np.ndarray, *, length_px: float, radius_px: float, flying_left: bool,
                 max_theta_deg: float = 35.0, exclude_above=None, factor: int = 4):
    """Whole-frame search for the store at a known apparent size: a StorePose or StoreFailure."""
    H, W = gray.shape
    small = cv2.resize(gray, (W // factor, H // factor), interpolation=cv2.INTER_AREA)
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
    edges = cv2.magnitude(gx, gy)
    if exclude_above is not None:
        # above the fuselage reference edge there is only aircraft
        v_mid, slope = exclude_above
        vv = (v_mid + slope * (np.arange(W // factor) * factor - W / 2.0)) / factor
        rows = np.arange(H // factor)[:, None]
        edges = edges * (rows > vv[None, :] + 1)
    base = 180.0 if flying_left else 0.0

    def match(phi):
        tmpl = capsule_outline(length_px / factor, radius_px / factor, phi, 1.5 * radius_px / factor)
        if tmpl.shape[0] >= edges.shape[0] or tmpl.shape[1] >= edges.shape[1]:
            return None
        mx, loc, _ = _roundel.weighted_match(edges, tmpl)
        return mx, loc, tmpl.shape

    # the angles of a 2 deg grid, coarse to fine, matched in threads (OpenCV releases the GIL) and taken
    # in order: the same best as one by one over the angles matched
    phis = [base + d for d in np.arange(-max_theta_deg, max_theta_deg + 1e-9, 2.0)]
    found = _roundel.coarse_to_fine(lambda k: match(phis[k]), len(phis))
    best = (0.0, None)
    for phi, got in ((phis[k], found[k]) for k in sorted(found)):
        if got is None:
            continue
        mx, loc, shape = got
        if mx > best[0]:
            c = np.array([loc[0] + (shape[1] - 1) / 2.0, loc[1] + (shape[0] - 1) / 2.0]) * factor
            c += (factor - 1) / 2.0
            best = (mx, (c, phi))
    if best[1] is None:
        return StoreFailure("no-store")
    c, phi = best[1]
    e = np.array([np.cos(np.radians(phi)), np.sin(np.radians(phi))])
    tail = c - 0.5 * length_px * e
    return StorePose(tail_u=float(tail[0]), tail_v=float(tail[1]), phi_deg=float(phi), length=float(length_px),
                     radius=float(radius_px), tail_a=1.5 * radius_px, nose_a=1.5 * radius_px)


def locate_store(gray: np.ndarray, guess: StorePose, *, flying_left: bool, rounds: int = 3,
                 opposite_limbs: bool | None = False):
    """Refine from a rough pose (search result) until it settles: StoreFit or StoreFailure."""
    pose = guess
    fit: StoreFit | StoreFailure = StoreFailure("no-store")
    from_limbs = False        # (a round started from a fit that needed the limbs' lines inherits its doubt)
    for k in range(rounds):
        fit = measure_store(gray, pose, flying_left=flying_left, half=8 if k == 0 else 5,
                            opposite_limbs=opposite_limbs,
                            blur=fit.blur if fit else 1.0, coarse_ends=k == 0)
        if not fit:
            return fit
        from_limbs |= fit.from_limbs
        moved = np.hypot(fit.pose.tail_u - pose.tail_u, fit.pose.tail_v - pose.tail_v)
        pose = fit.pose
        if moved < 0.05 and k > 0:
            break
    return replace(fit, from_limbs=from_limbs) if from_limbs else fit
