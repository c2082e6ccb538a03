"""The sky behind the store's caps, seen in the neighbouring frames.

A cap's outline crossings (:func:`dropfilm.locate.store._cap_lines`) are fitted on lines
whose sky side shows the sky right behind the store. A cloud there bends the sky's level
across the step, and the step model takes part of the bend for the edge: the vertex moves
by hundredths of a pixel, slowly, as the cloud drifts by, which the identification takes for
motion. The sky's slope measured beyond the crossings (``store._sky_terms``, pooled over
frames by ``store.pool_sky_slopes``) takes out the bend's linear part only; the clouds'
structure on the scale of the fit's window (a few px) stays.

In the neighbouring frames the store has moved and the clouds have drifted: the sky that lay
under and beside a cap's outline in one frame is open in another. So each frame's cap samples
are looked up, moved with the sky, in the frames within BG_FRAMES of it, wherever that frame's
store does not cover them (:func:`covered`, with a margin of a few blurs). The film is never
held: the store regions of the last 2 BG_FRAMES + 1 frames are kept (:class:`SkyBackground`),
and a frame is looked in once the frames within BG_FRAMES after it have arrived, for all the
kept frames' samples at once. The looks at one frame's samples are each offset to that frame's
own level (exposure flicker) from its sky beyond the crossings, averaged with gross outliers
dropped, and the crossings refitted with the sky's structure known
(:func:`dropfilm.locate.store.background_crossings`) on the lines whose sky side has been
seen at least BG_MIN_LOOKS times. The looks carry their own grain, a few looks a sample: a
cap's change is shrunk by its significance over that noise (BG_SHRINK_K, as the sky's slope is
by ``store._shrunk_slope``), so a clear sky's crossings stay as they were
(:func:`refit_with_background`). A colour film's store is read in its projection
(:mod:`dropfilm.locate.colour`): the looks go through the looking frame's own.

Measured on the cloudy 800 x 600 campaigns of ``benchmarks/bench_reader_identify.py``: over 65
seeds C_L's error went from 1.58x its bound to 1.48x (C_M 1.21x -> 1.26x). Unshrunk it was 1.45x,
but the looks' noise took the 16-frame mild 1600 x 1200 film's tail from 0.090 to 0.101 px RMS;
shrunk, 0.083 px. The looks are used sample by sample, not through a smooth sky model: a
quadratic surface fitted to them gave back almost nothing (seeds 0-35: 1.51x against 1.35x for the
looks as they are): the structure that matters is finer than the fit's window.

The sky's motion (:class:`SkyMotion`): Lucas-Kanade translation of a smoothed sky band below
the store, matched every SKY_EVERY frames. A misregistration by d moves the looked-up sky by
b' d, nearly a constant over a fit's window (the step's level takes it): a pixel's precision
is enough (with the true motion instead of the matched one C_L's figure was the same).
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import cv2
import numpy as np

from dropfilm.locate import store as store_mod
from dropfilm.locate.colour import store_region
from dropfilm.locate.edges import median

BG_FRAMES = 5            # frames either side whose sky is looked up (3, 5, 8 measured: docs/decisions/measurement-log.md)
BG_MARGIN_BLURS = 3.0    # a look is taken only this many blurs (plus BG_MARGIN_PX) outside that frame's store
BG_MARGIN_PX = 2.0
BG_MIN_LOOKS = 2         # looks a line's sky side needs (from its crossing out to BG_SIDE_BLURS blurs)
BG_SIDE_BLURS = 3.0
BG_REJECT = 4.0          # a look at a sample this many robust sigmas off the looks' mean is dropped
BG_KEEP_PX = 40          # the region kept of each frame reaches this far beyond its store
BG_GRAIN_CORR = 2.0      # the looked-up sky's variance inflated for the grain's correlation between samples ...
BG_LINE_CORR = 2.0       # ... and a cap's mean change's for that between its lines (1 px apart)
BG_SHRINK_K = 2.0        # a cap's change is shrunk by max(0, 1 - (k se / change)^2)
BG_BATCH = 16            # caps refitted together (the erf fits are batched; what waits is a few frames' looks)


def covered(pose, u, v, margin: float) -> np.ndarray:
    """Whether image points (u, v) lie within about ``margin`` px of the store's capsule at ``pose``
    (the cylinder and its two elliptic caps, each grown by the margin)."""
    e = pose.e
    du, dv = u - pose.tail_u, v - pose.tail_v
    s = du * e[0] + dv * e[1]
    n = dv * e[0] - du * e[1]
    at, bn = pose.tail_a, pose.length - pose.nose_a      # the cylinder's ends
    ds = s - np.clip(s, at, bn)                          # along the axis beyond them (0 on the cylinder)
    ax = np.where(ds < 0, at + margin, pose.nose_a + margin)
    bm = pose.radius + margin
    return (ds / ax) ** 2 + (n / bm) ** 2 < 1.0


class _Kept:
    """One frame as the neighbours need it: the pixels of its store's region (as decoded for a colour
    film, read through the frame's own projection ``proj``; grey as float16) and their origin, the
    store's pose and blur, the sky's displacement and the frame's cap lines."""

    __slots__ = ("frame", "pix", "u0", "v0", "proj", "pose", "blur", "disp", "caps", "pts", "looked_in")

    def __init__(self, frame, pix, u0, v0, proj, pose, blur, disp, caps):
        self.frame, self.pix, self.u0, self.v0, self.proj = frame, pix, u0, v0, proj
        self.pose, self.blur, self.disp, self.caps = pose, blur, disp, caps
        # the caps' sample positions, once (up to 2 BG_FRAMES frames look at them)
        self.pts = {k: store_mod.line_points(lines.sky, lines.n) for k, lines in caps.items()}
        self.looked_in = False

    def look(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """This frame's pixels at image points (u, v) (1-D; bicubic), NaN where its store covers them
        or off the kept region."""
        h, w = self.pix.shape[:2]
        uu, vv = (u - self.u0).astype(np.float32)[None], (v - self.v0).astype(np.float32)[None]
        out = cv2.remap(self.pix.astype(np.float32), uu, vv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)[0]
        bad = (uu[0] < 1) | (uu[0] > w - 2) | (vv[0] < 1) | (vv[0] > h - 2)
        bad |= covered(self.pose, u, v, BG_MARGIN_BLURS * self.blur + BG_MARGIN_PX)
        out[bad] = np.nan
        return out


def _projected(vals: np.ndarray, proj) -> np.ndarray:
    """Looked-up samples as the looking frame reads its store: grey as they are, or colour channels
    through its projection (linear, so the same as interpolating the projected frame)."""
    if proj is None:
        return vals.astype(float)
    off = proj.sky_level - float(proj.weights @ proj.sky_bgr)
    return vals[..., :3].astype(float) @ proj.weights + off


class SkyBackground:
    """Collects, frame by frame, its neighbours' looks at each frame's cap samples, and refits each
    frame's crossings with them once they are all in (module doc). What is kept of a frame once it
    leaves the ring is its caps' refitted crossings (:meth:`crossings`)."""

    def __init__(self, frames: int = BG_FRAMES):
        self.frames = int(frames)
        self.ring: deque = deque(maxlen=2 * max(self.frames, 1) + 1)
        self.looks: dict[tuple[int, str], list[np.ndarray]] = {}
        self.pending: list = []          # caps whose looks are in, to be refitted (in batches)
        self.result: dict[tuple[int, str], tuple] = {}   # (frame, cap) -> (x0, sigma, used, variance) per line

    @staticmethod
    def _caps(fit) -> dict:
        out = {}
        for key in ("tail_lines", "nose_lines"):
            lines = getattr(fit, key)
            if lines is not None and lines.sky is not None and lines.sky.pose is not None:
                out[key] = lines
        return out

    def add(self, frame: int, gray: np.ndarray, colour: np.ndarray | None, proj, fit, disp: dict) -> None:
        """Keep frame ``frame`` (its store fit ``fit``, read in ``gray`` or, with ``proj``, in the colour
        projection of ``colour``) and look in the kept frames whose neighbours are all here. ``disp``:
        frame -> the sky's displacement (px), this frame's and any revised (:meth:`SkyMotion.update`)."""
        if self.frames <= 0:
            return
        for k in self.ring:
            if k.frame in disp:
                k.disp = np.asarray(disp[k.frame], float)
        v0, v1, u0, u1 = store_region(fit.pose, gray.shape, BG_KEEP_PX)
        pix = colour[v0:v1, u0:u1, :3].copy() if proj is not None else gray[v0:v1, u0:u1].astype(np.float16)
        me = _Kept(frame, pix, u0, v0, proj, fit.pose, fit.blur, np.asarray(disp[frame], float), self._caps(fit))
        if len(self.ring) == self.ring.maxlen:
            self._look_in(self.ring[0])        # (it leaves the ring: looked in before, see below)
            self._combine(self.ring[0])
        self.ring.append(me)
        # a frame is looked in once the frames within BG_FRAMES after it are here: all that want it
        for b in self.ring:
            if not b.looked_in and b.frame <= frame - self.frames:
                self._look_in(b)
        # and a frame's looks are complete once the frames within BG_FRAMES after it have been looked in
        for a in self.ring:
            if a.frame <= frame - 2 * self.frames:
                self._combine(a)
        if len(self.pending) >= BG_BATCH:
            self._refit()

    def _look_in(self, b: _Kept) -> None:
        """Frame b's looks at the cap samples of the kept frames within BG_FRAMES of it (one lookup);
        only between frames read alike (grey, or colour)."""
        if b.looked_in:
            return
        b.looked_in = True
        colour = b.pix.ndim == 3
        wants = [(a, k) for a in self.ring if a is not b and abs(a.frame - b.frame) <= self.frames
                 and (a.proj is not None) == colour for k in a.caps]
        if not wants:
            return
        pts = [a.pts[k] for a, k in wants]
        # a sky point at p in frame a is at p + d in frame b
        mu = np.concatenate([p[0].ravel() + np.float32(b.disp[0] - a.disp[0]) for p, (a, _) in zip(pts, wants)])
        mv = np.concatenate([p[1].ravel() + np.float32(b.disp[1] - a.disp[1]) for p, (a, _) in zip(pts, wants)])
        got = b.look(mu, mv)
        i = 0
        for p, (a, k) in zip(pts, wants):
            m = p[0].size
            part = got[i:i + m].reshape(p[0].shape + got.shape[1:])
            i += m
            if np.isfinite(part).any():
                self.looks.setdefault((a.frame, k), []).append(_projected(part, a.proj))

    def flush(self) -> None:
        """The frames not yet looked in (the film's last) looked in and refitted, and the kept pixels
        dropped."""
        for b in list(self.ring):
            self._look_in(b)
        for a in list(self.ring):
            self._combine(a)
        self.ring.clear()
        self._refit()

    def _combine(self, a: _Kept) -> None:
        """Frame a's looks combined (:meth:`_sky`) and its caps queued for the refit."""
        for key, lines in a.caps.items():
            looks = self.looks.pop((a.frame, key), None)
            if not looks:
                continue
            st = lines.sky
            x0 = lines.s_obs - st.s_pred
            rel = lines.direction * (st.ds - x0[:, None]) / st.width[:, None]     # blurs into the sky
            got = self._sky(looks, st.prof, (rel > 2.5) & np.isfinite(x0)[:, None])
            if got is None:
                continue
            b, cnt, scale = got
            side = (rel > -1.0) & (rel < BG_SIDE_BLURS)
            seen = cnt >= BG_MIN_LOOKS
            good = np.all(seen | ~side, axis=1) & lines.ok & np.isfinite(x0)
            if np.count_nonzero(good) < 3:
                continue
            b = _fill_nearest(np.where(seen, b, np.nan))     # unseen samples (under the store in every look)
            b[~good] = 0.0
            # the sky's variance at each sample: the looks' grain over their number (x2: the grain's
            # grains span neighbouring samples)
            var = BG_GRAIN_CORR * scale ** 2 / np.maximum(cnt, 1)
            self.pending.append((a.frame, key, lines, x0, b, good, var))

    def _refit(self) -> None:
        """The queued caps' crossings refitted with their sky (one batch per direction and profile shape)."""
        groups: dict = {}
        for item in self.pending:
            groups.setdefault((item[2].direction, item[2].sky.prof.shape[1]), []).append(item)
        self.pending = []
        for (direction, _), items in groups.items():
            cat = lambda name: np.concatenate([getattr(it[2].sky, name) for it in items])   # noqa: E731
            st = store_mod.SkyTerms(prof=cat("prof"), ds=cat("ds"), width=cat("width"), s_pred=cat("s_pred"),
                                    flat=items[0][2].sky.flat, beta=np.zeros(2), var=np.ones(2))
            x0 = np.concatenate([it[3] for it in items])
            x2, s2, ok2, v2 = store_mod.background_crossings(st, direction, x0, np.concatenate([it[4] for it in items]),
                                                             bg_var=np.concatenate([it[6] for it in items]))
            k = 0
            for f, key, lines, x0i, _, good, _ in items:
                m = len(x0i)
                use = good & ok2[k:k + m] & (np.abs(x2[k:k + m] - x0i) < 1.0) & np.isfinite(v2[k:k + m])
                if use.any():
                    self.result[(f, key)] = (x2[k:k + m].copy(), s2[k:k + m].copy(), use, v2[k:k + m].copy())
                k += m

    def crossings(self, frame: int, key: str):
        """A cap's crossings refitted with the sky its neighbours saw, (x0 px from the predicted
        crossings, sigma, used) per line; None where none was (after :meth:`flush`)."""
        return self.result.get((frame, key))

    @staticmethod
    def _sky(looks: list, prof: np.ndarray, own: np.ndarray):
        """The looks at one cap's samples combined: each offset to the frame's own level (its profile
        ``prof`` at the samples ``own``, 2.5 blurs and more into the sky), then averaged robustly;
        (sky, looks per sample, the looks' robust sigma) or None."""
        A = np.stack(looks)                                    # (looks, lines, samples)
        # each look to this frame's level (flicker): its mean difference from the frame's own sky
        fin = np.isfinite(A)
        m = own[None] & fin
        n = m.sum(axis=(1, 2))
        keep = n >= 10
        if not keep.any():
            return None
        off = np.sum(np.where(m, A - prof[None], 0.0), axis=(1, 2)) / np.maximum(n, 1)
        A, fin = A[keep] - off[keep][:, None, None], fin[keep]
        # the looks averaged, without those beyond BG_REJECT robust sigmas of the first average
        # (an aircraft's part, a fin the margin missed)
        if not fin.any():
            return None
        cnt = fin.sum(axis=0)
        mean = np.where(fin, A, 0.0).sum(axis=0) / np.maximum(cnt, 1)
        dev = np.abs(A - mean[None])
        scale = 1.4826 * float(median(dev[fin]))
        use = fin & (dev <= BG_REJECT * max(scale, 1e-6))
        cnt = use.sum(axis=0)
        bg = np.where(cnt > 0, np.sum(np.where(use, A, 0.0), axis=0) / np.maximum(cnt, 1), np.nan)
        return bg, cnt, scale


def _fill_nearest(b: np.ndarray) -> np.ndarray:
    """Each row's NaN samples set to the nearest finite one along the row (rows of all NaN: 0)."""
    fin = np.isfinite(b)
    k = np.arange(b.shape[1])[None, :]
    last = np.maximum.accumulate(np.where(fin, k, -1), axis=1)                 # the nearest before
    nxt = np.minimum.accumulate(np.where(fin, k, b.shape[1])[:, ::-1], axis=1)[:, ::-1]   # ... after
    use_next = (last < 0) | ((nxt < b.shape[1]) & (nxt - k < k - last))
    idx = np.clip(np.where(use_next, nxt, last), 0, b.shape[1] - 1)
    out = np.take_along_axis(b, idx, axis=1)
    return np.where(np.isfinite(out), out, 0.0)


def refit_with_background(fits: dict, bg: SkyBackground) -> dict:
    """Every frame's cap crossings as refitted with the sky behind them as its neighbours saw it
    (:meth:`SkyBackground.crossings`, after its :meth:`~SkyBackground.flush`), on the lines whose
    sky side was seen BG_MIN_LOOKS times; the other lines, and a cap with fewer than three such
    lines, keep their crossings (as ``fits`` has them: the pooled sky slope's). ``fits``: frame ->
    StoreFit; returns the same with the caps' lines replaced."""
    out = dict(fits)
    for f in fits:
        for key in ("tail_lines", "nose_lines"):
            lines = getattr(out[f], key)
            got = bg.crossings(f, key) if lines is not None and lines.sky is not None else None
            if got is None:
                continue
            x2, s2, use, var = got
            x0 = lines.s_obs - lines.sky.s_pred
            # the change, shrunk by its significance over the sky's error (as the sky's slope is)
            w = use / np.maximum(lines.sig, 1e-3) ** 2
            d = np.where(use, x2 - x0, 0.0)
            mean = float(np.sum(w * d) / np.sum(w))
            var_mean = BG_LINE_CORR * float(np.sum(w * w * np.where(use, var, 0.0)) / np.sum(w) ** 2)
            lam = float(np.clip(1.0 - BG_SHRINK_K ** 2 * var_mean / max(mean * mean, 1e-30), 0.0, 1.0))
            new = replace(lines, s_obs=lines.sky.s_pred + x0 + lam * d, sig=np.where(use, s2, lines.sig))
            out[f] = replace(out[f], **{key: new})
    return out


SKY_BAND_GAP_PX = 10.0     # the band that registers the sky's motion starts this far (plus two radii) below the store
SKY_BAND_HEIGHT = 0.12     # ... is this fraction of the frame's height tall (or what is left of the frame)
SKY_BAND_CELL = 400        # ... and is registered at about this many pixels across the frame (the sky has no detail)
SKY_SMOOTH = 1.0           # ... after a Gaussian of this sigma (reduced pixels): the grain out
SKY_EVERY = 4              # a keyframe's band is matched into the frame this many frames later (those between
                           # interpolated): a fourth of the cost, and the same error over four frames as over one
SEARCH = 4                 # the match reaches this many reduced pixels (more than the keyframes' motion) ...
SKY_STEP = 1.5             # ... and this many a frame from the last motion's extrapolation
SKY_DAMP = 0.05            # a direction with less than this fraction of the band's strongest structure keeps it


class SkyMotion:
    """The sky's displacement over the film: Lucas-Kanade translation of a sky band.

    The band lies under the store (clear of it, and of the aircraft and pylon above it) and spans
    the store's length and more; it is reduced (area average) to about SKY_BAND_CELL pixels across
    the frame and smoothed. Every SKY_EVERY frames the last keyframe's band is matched into the
    frame by Gauss-Newton on the translation, from the last rate's extrapolation; the frames between
    are interpolated (they are looked in only BG_FRAMES later, by when their keyframe has come).
    Along a direction in which the band has little structure (a clear sky's gradient is vertical)
    the step is damped, which leaves the motion at the extrapolation: the background is as flat
    along it. :meth:`update` returns the cumulative displacements (px).
    """

    def __init__(self, every: int = SKY_EVERY):
        self.every = max(int(every), 1)
        self.key = None           # the last keyframe: (frame, its displacement, its band's template)
        self.rate = np.zeros(2)   # px a frame
        self.frames: list[int] = []   # the frames since the keyframe
        self.known = False            # whether the rate has been measured

    @staticmethod
    def _band(shape, pose):
        """The band's box (v0, v1, u0, u1), kept the search's reach inside the frame, and its reduction."""
        H, W = shape[:2]
        q = max(1, int(round(W / SKY_BAND_CELL)))
        m = SEARCH * q
        L, b = float(pose.length), float(pose.radius)
        p0, p1 = pose.point(0.0), pose.point(L)
        u0 = int(max(m, min(p0[0], p1[0]) - 0.6 * L))
        u1 = int(min(W - m, max(p0[0], p1[0]) + 0.6 * L))
        v0 = int(max(m, max(p0[1], p1[1]) + 2 * b + SKY_BAND_GAP_PX))
        v1 = int(min(H - m, v0 + SKY_BAND_HEIGHT * H))
        u1 = u0 + max(u1 - u0, 0) // q * q
        v1 = v0 + max(v1 - v0, 0) // q * q
        if (v1 - v0) < 12 * q or (u1 - u0) < 24 * q:
            return None, q
        return (v0, v1, u0, u1), q

    @staticmethod
    def _reduce(gray, box, q):
        v0, v1, u0, u1 = box
        roi = np.ascontiguousarray(gray[v0:v1, u0:u1], np.float32)
        if q > 1:
            roi = cv2.resize(roi, ((u1 - u0) // q, (v1 - v0) // q), interpolation=cv2.INTER_AREA)
        return cv2.GaussianBlur(roi, (0, 0), SKY_SMOOTH)

    def _template(self, gray, pose):
        """The frame's band as the next frame is matched to it: its reduced pixels (an edge of two cut
        off), their gradient, the Gauss-Newton normal matrix's (damped) inverse, the sample grid."""
        box, q = self._band(gray.shape, pose)
        if box is None:
            return None
        img = self._reduce(gray, box, q)
        gy, gx = np.gradient(img)
        c = 2
        P, gx, gy = img[c:-c, c:-c], gx[c:-c, c:-c], gy[c:-c, c:-c]
        N = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]], float)
        top = float(np.max(np.linalg.eigvalsh(N)))
        if not top > 0:
            return None
        yy, xx = np.mgrid[c:img.shape[0] - c, c:img.shape[1] - c].astype(np.float32) + np.float32(SEARCH)
        return dict(box=box, q=q, P=P, gx=gx, gy=gy, Ninv=np.linalg.inv(N + np.eye(2) * SKY_DAMP * top), xx=xx, yy=yy)

    def update(self, frame: int, gray: np.ndarray, pose) -> dict:
        """Frame ``frame`` (its store at ``pose``): the cumulative displacements (px, (u, v)) of its
        sky and, where it is a keyframe, of the frames since the last one (revised: interpolated
        between the two keyframes' matched displacements); a frame between keyframes is given the
        last rate's extrapolation first."""
        if self.key is None:
            self.key = (frame, np.zeros(2), self._template(gray, pose))
            self.frames = []
            return {frame: np.zeros(2)}
        k_frame, k_disp, k_tmpl = self.key
        gap = max(frame - k_frame, 1)
        pred = self.rate * gap
        if gap < self.every and k_tmpl is not None:
            self.frames.append(frame)
            return {frame: k_disp + pred}
        d = self._match(k_tmpl, gray, pred, gap) if k_tmpl is not None else pred
        self.rate = d / gap
        self.known = k_tmpl is not None
        out = {f: k_disp + d * (f - k_frame) / gap for f in self.frames}
        out[frame] = k_disp + d
        self.key = (frame, out[frame], self._template(gray, pose))
        self.frames = []
        return out

    def _match(self, t, gray, d0, gap: int = 1):
        """The translation d (px) with I_now(p + d) = I_key(p) over the keyframe's band ``t``, ``gap``
        frames after it, from the prediction ``d0``."""
        v0, v1, u0, u1 = t["box"]
        q = t["q"]
        m = SEARCH * q
        big = self._reduce(gray, (v0 - m, v1 + m, u0 - m, u1 + m), q)
        lim = SEARCH - 1.0
        pred = np.clip(np.asarray(d0, float) / q, -lim, lim)
        step = SKY_STEP * gap if self.known else lim
        lo, hi = np.maximum(pred - step, -lim), np.minimum(pred + step, lim)
        d = pred.copy()
        for _ in range(5):
            cur = cv2.remap(big, t["xx"] + np.float32(d[0]), t["yy"] + np.float32(d[1]), cv2.INTER_LINEAR)
            r = t["P"] - cur
            dd = t["Ninv"] @ np.array([np.sum(t["gx"] * r), np.sum(t["gy"] * r)], float)
            d = np.clip(d + dd, lo, hi)
            if np.max(np.abs(dd)) < 0.02:
                break
        return d * q
