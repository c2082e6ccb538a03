"""Frame-to-frame tracking: each frame's search predicted from the last, recovery when it fails.

The roundel and the fuselage edge are fixed on the parent aircraft, so the
roundel's shift between frames is the view's jitter; it is applied to the
predictions of the fuselage edge and of the store (whose own motion relative to the
roundel is extrapolated from the last measured frames: a quadratic through three, a line
through two, the last position after a gap of more than four frames). Only
regions of interest around the predictions are examined; the whole frame is
searched at the first frame and whenever a prediction fails (recovery).
"""

from __future__ import annotations

import logging
from contextlib import nullcontext
from dataclasses import dataclass, fields, replace

import cv2
import numpy as np

from dropfilm import frames as frames_mod
from dropfilm.config import FilmConfig
from dropfilm.locate import axis as axis_mod
from dropfilm.locate import background as background_mod
from dropfilm.locate import colour as colour_mod
from dropfilm.locate import roundel as roundel_mod
from dropfilm.locate import search as search_mod
from dropfilm.locate import store as store_mod
from dropfilm.locate import uncertainty
from dropfilm.locate.candidates import Candidate
from dropfilm.smooth import local_line
from dropfilm.trajectory import FrameMeasurement
from dropfilm.workers import fork_map

log = logging.getLogger(__name__)


MIN_FRAMES_FOR_CAPS = 4      # frames measured before the film's cap shape is trusted over one frame's
CAP_ACF_LAGS = 6             # cap lines (1 px apart) over which their residuals' autocorrelation is estimated
FUSE_GATE = 2.5              # a frame's length agrees with the film's within this many standard errors
FUSE_LINE_POINTS = 5         # ... by a local weighted line (zoom drift and yaw are slow) from this many frames
TRACK_GATE_PX = 6.0                # a tracked store fit is accepted within this many px of the prediction,
TRACK_GATE_LENGTHS = 0.04          # ... or this fraction of the store's length if larger
PHASE_MIN_RESPONSE = 0.3           # the roundel patch's phase correlation peak, at least, to be trusted as the shift
ROUNDEL_RECOVERY_DIAMETERS = 3.0   # a lost roundel is searched for within this many diameters of the last one first
RING_AGREEMENT_CHI2 = 25.0         # the rings' diameters (radius / ratio) agree on the first tracked frame within
                                   # this chi-square per dof (5 sigma), or the film's diameter is the outer ring's
FUSE_HALF_FRAMES = 12        # the film's length at a frame is predicted from the frames within +- this many
MIN_STORE_PX = 8.0           # a store expected shorter than this (from the roundel's true size) is a unit slip
MIN_SEARCH_VALUE = 0.1       # a searched store is accepted at this fit quality times proportion agreement, at least
VERIFY_LENGTHS = (1.0, 1.12, 1.25, 0.88)   # a searched pose's length is tried at these factors (_verify)
GOOD_FIT_QUALITY = 0.3       # ... until a fit of this quality holds
LIMB_FIT_DISCOUNT = 0.5      # a searched fit from the limbs' lines (store.measure_store's retry) counts for this
VERIFY_ROUNDS = 3            # a candidate is judged on its fit refined to rest (one round took a part of a store)
CONFIDENT_VALUE = 0.3        # a search at the prior's size is trusted at this value ...
PRIOR_LENGTH_TOLERANCE = 0.1  # ... with its fitted length within this fraction of the prior's
PRIOR_PREFERENCE = 1.5       # a store of another size is taken over the prior's only if it holds this much better
CAP_KINDS_AFTER = 5          # the film's cap shapes decided by its first this many measured frames (then fitted alone)
FULL_SEARCHES, FULL_SEARCH_EVERY = 2, 10   # frames searched at every size: the first two, then frame numbers divisible by 10
HINT_GATE_PX, HINT_GATE_LENGTHS = 10.0, 0.03   # a hinted store's fitted tail within this of the hint's
HINT_RADII = (0.025, 0.035, 0.05, 0.07, 0.1, 0.14)   # a hinted store's radius tried at these fractions of its length
RING_RATIO_TOLERANCE = 0.03  # a measured ring ratio agrees with film.toml's roundel_rings_m within this
HINT_ROUNDEL_PX = 150        # the roundel searched first within this many px of the hint's roundel_px
# The film-level refit (finish) runs after the last frame, when the decoders have left their core idle: its
# per-frame steps go half to a forked child there (dropfilm.workers.fork_map; the same results). Only where
# the reader decodes ahead (frames.DECODE_AHEAD): a batch worker, one of several films, has no core to spare.
REFIT_ON_SPARE_CORE = True


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class FrameResult:
    """One frame's measurement plus the detections (for overlays)."""

    measurement: FrameMeasurement
    roundel: roundel_mod.RoundelFit | None
    edge: axis_mod.EdgeLine | None
    store: store_mod.StoreFit | None
    candidates: tuple[Candidate, ...] = ()    # what the searches considered (locate.candidates)


class FilmReader:
    """Measures the frames of one film in order, carrying the tracking state.

    Parameters
    ----------
    cfg : FilmConfig
        The film's configuration (flight direction, store size, roundel size).
    template : ndarray, optional
        A grey roundel template (cropped to the outer ring).
    template_from_first_frame : bool
        Cut the roundel template from the first frame where the roundel is found
        (:func:`dropfilm.locate.roundel.cut_template`) and search the later frames
        (recovery) with it; the first search uses ``template`` or the ring model.
    """

    def __init__(self, cfg: FilmConfig, *, template: np.ndarray | None = None,
                 template_from_first_frame: bool = False):
        self.cfg = cfg
        self.flying_left = cfg.film.flight_direction == "left"
        self.template = template
        self.cut_template = bool(template_from_first_frame)
        self.fractions: tuple[float, ...] | None = None
        self.ring_weights: tuple | None = None    # per ring, its colour projection's weights or None (luma)
        self.roundel: roundel_mod.RoundelFit | None = None
        self.edge: axis_mod.EdgeLine | None = None
        self.history: list[tuple[int, store_mod.StorePose, tuple[float, float]]] = []
        self.store_size: tuple[float, float] | None = None    # (length, radius) px at the reference zoom
        self.roundel_ref: float | None = None                # roundel diameter px when store_size was taken
        self.roundel_patch = None
        self._hann = None
        self.store_fits: dict[int, store_mod.StoreFit] = {}   # frame -> fit, for finish() (small: no pixels)
        # the store read in colour (locate.colour): None until decided on the first frame whose store is
        # found in a colour frame, then True or False (colour.use_colour), for the film
        self.store_in_colour: bool | None = None
        self.colour_gain: float | None = None
        self.luma_cnr: float | None = None
        self.colour_declined: str | None = None   # why luma although colour would gain (colour.colour_declined)
        self.phase_bias: store_mod.PhaseBias | None = None   # the long edges' pixel-phase bias (finish)
        self.edge_shape: tuple | None = None                  # the film's limb shape (finish)
        self.refit_poses: dict[int, store_mod.StorePose] = {}  # the store as finish refitted it, before fusion
        # the roundel's diameter from all its rings (None: not decided until the first tracked frame)
        self.combine_rings: bool | None = None
        # the sky behind the caps as the neighbouring frames see it (locate.background), and its motion
        self.background = background_mod.SkyBackground()
        self.sky_motion = background_mod.SkyMotion()
        self._proj = None           # the colour projection the last store fit was read in (None: luma)
        self._size_warned = False   # the roundel's true size gave an impossible store size (warned once)
        self.prior_disagreement: str | None = None   # a size prior the store found disagreed with (said once)
        self.candidates: list = []  # the last store search's candidates (locate.candidates.Candidate)
        self._hint_frame = False    # this frame is the hint's, and the hint gives the roundel
        self._full_searches = 0     # frames searched at every size so far
        self.opposite_limbs = False  # the store's limbs contrast with opposite signs (decided on its first fit)
        self.cap_kinds: tuple[str, str] | None = None   # (tail, nose) ellipse or ogive, once CAP_KINDS_AFTER frames say
        self.rings_disagreement: str | None = None   # film.toml's rings against the film's ("" agreeing)
        self._roundel_rows: int | None = None   # the roundel is searched in the frame's rows above this (measure)
        self.roundel_under_store = 0   # frames whose first roundel lay on or below the store (searched again above it)

    def lose_track(self) -> None:
        """Forget the last frame's roundel and fuselage edge: the next frame's are searched afresh. The
        store's history stays (the frames in it were measured; its prediction extrapolates across the gap,
        as across a dropped frame), and so do the film's decisions (ring ratios, colour, sizes)."""
        self.roundel = None
        self.roundel_patch = None
        self.edge = None

    # ------------------------------------------------------------------ roundel
    def _roundel(self, gray: np.ndarray, colour: np.ndarray | None = None):
        r = self.roundel
        rings = dict(colour=colour, weights=self.ring_weights) if colour is not None else {}
        if self._roundel_rows is not None:
            # the roundel searched afresh above the store (the one found lay on or below it: measure)
            rows = self._roundel_rows
            fit, fractions = roundel_mod.locate_roundel(gray[:rows], template=self.template,
                                                        colour=None if colour is None else colour[:rows])
            return self._keep_found_roundel(gray, colour, fit, fractions)
        if r is not None and self.roundel_patch is not None:
            # the view's jitter from phase correlation of the roundel's neighbourhood, then the fit
            (u0, v0, u1, v1), prev = self.roundel_patch
            cur = gray[v0:v1, u0:u1]
            # (a weak correlation peak is no shift: a jolt, flicker or dust across the patch; on the harsh
            # film two frames' peaks of 0.03-0.12 were 10-40 px off, where good ones are 0.55-1.0)
            resp = 0.0
            if cur.shape == prev.shape:
                (du, dv), resp = cv2.phaseCorrelate(prev, cur, self._hann)
            if resp >= PHASE_MIN_RESPONSE:
                half = int(np.clip(np.ceil(3 * r.blur), 5, 10))     # the fit window spans +-3 blur
                fit = roundel_mod.refine_roundel(gray, r.u + du, r.v + dv, r.diameter / 2.0, self.fractions,
                                                 half=half, combine_rings=True, **rings)
                if fit and abs(fit.diameter / r.diameter - 1) < 0.1 and np.hypot(fit.u - r.u - du, fit.v - r.v - dv) < 2:
                    return fit
        if r is not None:
            fit = self._roundel_nearby(gray, r, rings)
            if fit:
                return fit
        fit, fractions = self._hinted_roundel(gray, colour) if self._hint_frame else (None, None)
        if not fit:
            fit, fractions = roundel_mod.locate_roundel(gray, template=self.template, colour=colour)
        return self._keep_found_roundel(gray, colour, fit, fractions)

    def _keep_found_roundel(self, gray, colour, fit, fractions):
        """A roundel found by a search: refitted, its ring ratios and colours kept for the film."""
        if fit:
            # refit with a window matched to the blur, then keep the measured ring ratios and how each ring
            # is seen (luma or its colour projection)
            half = int(np.clip(np.ceil(3 * fit.blur), 5, 10))
            found = dict(colour=colour, weights=fit.weights) if colour is not None else {}
            fit2 = roundel_mod.refine_roundel(gray, fit.u, fit.v, fit.diameter / 2.0, fractions, half=half,
                                              **found)
            fit = fit2 if fit2 else fit
            self.fractions = tuple(r / fit.radii[0] for r in fit.radii)
            self.ring_weights = fit.weights or None
            self._check_rings(fit)
            if self.cut_template:
                cut = roundel_mod.cut_template(gray, fit)
                if cut is not None:
                    self.template, self.cut_template = cut, False
        return fit

    def _check_rings(self, fit) -> None:
        """Say once when the rings measured disagree with film.toml's roundel_rings_m (their number, or a ratio
        to the outer one by more than RING_RATIO_TOLERANCE): the film's own rings are measured and used."""
        rings = self.cfg.film.roundel_rings_m
        if rings is None or self.rings_disagreement is not None:
            return
        want = np.array(rings) / rings[0]
        got = np.array(self.fractions)
        if len(want) != len(got) or np.max(np.abs(want - got)) > RING_RATIO_TOLERANCE:
            self.rings_disagreement = (
                f"roundel_rings_m = {list(rings)} gives ring ratios {np.round(want, 3).tolist()}; the film shows "
                f"{len(got)} ring edges at ratios {np.round(got, 3).tolist()} (outer {fit.diameter:.1f} px): "
                "the film's rings are used")
            log.warning("%s", self.rings_disagreement)
        else:
            self.rings_disagreement = ""

    def _hinted_roundel(self, gray, colour):
        """The roundel searched first about a person's hint (within HINT_ROUNDEL_PX, at any size)."""
        u, v = self.cfg.hint.roundel_px
        H, W = gray.shape
        m = HINT_ROUNDEL_PX
        u0, v0 = max(int(u) - m, 0), max(int(v) - m, 0)
        u1, v1 = min(int(u) + m + 1, W), min(int(v) + m + 1, H)
        if u1 - u0 < 24 or v1 - v0 < 24:
            return None, None
        fit, fractions = roundel_mod.locate_roundel(
            gray[v0:v1, u0:u1], template=self.template, radius_range=(4.0, 0.45 * min(u1 - u0, v1 - v0)),
            colour=None if colour is None else colour[v0:v1, u0:u1])
        if not fit:
            return None, None
        return replace(fit, u=fit.u + u0, v=fit.v + v0), fractions

    def _roundel_nearby(self, gray: np.ndarray, r, rings: dict):
        """Recovery near the last roundel before the whole frame: the roundel is painted on the parent
        aircraft, which the chase camera keeps in view, so a frame where the tracked refit fails (a
        scratch or a dust speck across the rings, a jolt of the camera) still has it within a few
        diameters of where it was, at about its size. A whole-frame search there can latch onto
        another ring-like blob (the harsh film: 40 px off for three frames, and the store with it)."""
        m = int(np.ceil(ROUNDEL_RECOVERY_DIAMETERS * r.diameter))
        H, W = gray.shape
        u0, v0 = max(int(r.u) - m, 0), max(int(r.v) - m, 0)
        u1, v1 = min(int(r.u) + m + 1, W), min(int(r.v) + m + 1, H)
        if u1 - u0 < r.diameter * 1.5 or v1 - v0 < r.diameter * 1.5:
            return roundel_mod.RoundelFailure("roundel-out-of-frame")
        rad = r.diameter / 2.0
        found, _ = roundel_mod.locate_roundel(gray[v0:v1, u0:u1], template=self.template,
                                              radius_range=(0.85 * rad, 1.2 * rad))
        if not found:
            return found
        half = int(np.clip(np.ceil(3 * r.blur), 5, 10))
        fit = roundel_mod.refine_roundel(gray, found.u + u0, found.v + v0, found.diameter / 2.0, self.fractions,
                                         half=half, combine_rings=True, **rings)
        if fit and abs(fit.diameter / r.diameter - 1) < 0.1:
            return fit
        return roundel_mod.RoundelFailure("no-roundel")

    def _keep_roundel_patch(self, gray: np.ndarray, fit) -> None:
        H, W = gray.shape
        m = int(np.ceil(fit.diameter * 0.75 + 16))
        u0, v0 = int(round(fit.u)) - m, int(round(fit.v)) - m
        if u0 < 0 or v0 < 0 or u0 + 2 * m >= W or v0 + 2 * m >= H:
            self.roundel_patch = None
            return
        box = (u0, v0, u0 + 2 * m, v0 + 2 * m)
        self.roundel_patch = (box, gray[v0:v0 + 2 * m, u0:u0 + 2 * m].copy())
        if self._hann is None or self._hann.shape != (2 * m, 2 * m):
            self._hann = cv2.createHanningWindow((2 * m, 2 * m), cv2.CV_32F)

    # ------------------------------------------------------------------ aircraft edge
    def _edge(self, gray: np.ndarray, shift: np.ndarray, exclude):
        e = self.edge
        if e is not None:
            v_pred = e.v_mid + shift[1] - e.slope * shift[0]
            fit = axis_mod.refine_reference_edge(gray, v_pred, e.slope, sign=e.sign,
                                                 half=min(int(np.clip(np.ceil(3 * e.blur), 6, 10)), e.half))
            if fit and abs(fit.v_mid - v_pred) < 4.0:
                return fit
        return axis_mod.locate_reference_edge(gray, exclude=exclude)

    # ------------------------------------------------------------------ store
    def _expected_store_size(self, roundel_diam: float | None, width: int):
        s = self.cfg.store
        d_over_l = np.sqrt(4.0 * s.reference_area_m2 / np.pi) / s.length_m
        if self.store_size is not None:
            L, b = self.store_size
            k = roundel_diam / self.roundel_ref if (roundel_diam and self.roundel_ref) else 1.0
            return [(L * k, b * k)]
        D_m = self.cfg.film.roundel_diameter_m
        if D_m and roundel_diam:
            L = s.length_m * roundel_diam / D_m
            if MIN_STORE_PX <= L <= 2.0 * width:
                return [(L, 0.5 * d_over_l * L)]
            if not self._size_warned:       # (a unit slip in film.toml: the roundel's diameter in mm, say)
                log.warning("film.toml: roundel_diameter_m = %g would make the %g m store %.3g px long beside the "
                            "roundel's %.1f px; check its units: the store is searched at every size instead",
                            D_m, s.length_m, L, roundel_diam)
                self._size_warned = True
        return self._all_sizes(width)

    def _predict_store(self, frame: int, roundel_uv: np.ndarray) -> store_mod.StorePose | None:
        """Extrapolate the store relative to the roundel (which removes the view's jitter):
        constant acceleration from the last three measured frames, else constant velocity."""
        if not self.history:
            return None
        fr = np.array([h[0] for h in self.history], float)
        rel = np.array([[p.tail_u - r[0], p.tail_v - r[1], p.phi_deg] for _, p, r in self.history])
        last = self.history[-1][1]
        if frame - fr[-1] > 4:
            fr, rel = fr[-1:], rel[-1:]
        deg = min(len(fr) - 1, 2)
        if deg == 0:
            q = rel[-1]
        else:
            t = fr - fr[-1]
            V = np.vander(t[-(deg + 1):], deg + 1)
            coef = np.linalg.solve(V, rel[-(deg + 1):])
            q = np.vander(np.array([frame - fr[-1]]), deg + 1) @ coef
            q = q[0]
        return replace(last, tail_u=float(q[0] + roundel_uv[0]), tail_v=float(q[1] + roundel_uv[1]),
                       phi_deg=float(q[2]))

    def _store_image(self, gray, colour, pose, blur):
        """The image the store is fitted in near ``pose`` (a context: ``with ... as img``): luma, or (a
        colour film whose store reads better in colour: :func:`dropfilm.locate.colour.use_colour`) the
        frame with the store's region replaced by the colour projection while the fit runs
        (:func:`dropfilm.locate.colour.projected_in_place`)."""
        if colour is None or self.store_in_colour is False or pose is None:
            self._proj = None
            return nullcontext(gray)
        proj = colour_mod.store_projection(colour, pose, blur=blur)
        self._proj = proj
        if proj is None:
            return nullcontext(gray)
        if self.store_in_colour is None:
            self.store_in_colour = colour_mod.use_colour(proj, pose.radius)
            self.colour_gain, self.luma_cnr = proj.gain, proj.luma_cnr
            self.colour_declined = colour_mod.colour_declined(proj, pose.radius)
            log.info("store read in %s (luma's edge contrast-to-noise %.0f per pixel, the colour projection's "
                     "%.2fx that; store radius %.1f px)", "colour" if self.store_in_colour else "luma",
                     proj.luma_cnr, proj.gain, pose.radius)
            if not self.store_in_colour:
                return nullcontext(gray)
        return colour_mod.projected_in_place(gray, colour, proj, colour_mod.store_region(pose, gray.shape))

    def _hinted_store(self, gray, colour, blur):
        """The store where a person's hint puts it (film.toml [hint], ``extract --hint``): the precise fit
        from the pose the tail and nose points give, kept if its tail lies within HINT_GATE_LENGTHS of the
        store's length (or HINT_GATE_PX) of the hint's, else None (the search runs as without it)."""
        h = self.cfg.hint
        tail, nose = np.array(h.tail_px, float), np.array(h.nose_px, float)
        d = nose - tail
        L = float(np.hypot(*d))
        gate = max(HINT_GATE_PX, HINT_GATE_LENGTHS * L)

        def held(f):
            return bool(f) and np.hypot(f.pose.tail_u - tail[0], f.pose.tail_v - tail[1]) <= gate

        # started at the radius film.toml's reference area gives and at a ladder of radii (a reference area
        # need not be the body's section: a finned store's may be its fins'): the fit most starts converge
        # to is the store's; of two as well supported, the wider that fits well (a start too narrow settles
        # on one limb and a highlight or a band's edge inside the silhouette, and can hold better than the
        # limb against the pylon on the release frame)
        fits, fit = [], None
        for radius in [0.5 * self._d_over_l() * L] + [k * L for k in HINT_RADII]:
            pose = store_mod.StorePose(tail_u=float(tail[0]), tail_v=float(tail[1]),
                                       phi_deg=float(np.degrees(np.arctan2(d[1], d[0]))), length=L,
                                       radius=radius, tail_a=search_mod.CAP_FRACTION * L,
                                       nose_a=search_mod.CAP_FRACTION * L)
            got = self._verify(gray, pose, is_prior=False)
            if held(got):
                fits.append(got)
            elif fit is None:
                fit = got

        def support(f):
            return sum(np.hypot(g.pose.tail_u - f.pose.tail_u, g.pose.tail_v - f.pose.tail_v) < 1.0
                       and abs(g.pose.radius / f.pose.radius - 1.0) < 0.1 for g in fits)

        if fits:
            fit = max(fits, key=lambda f: (support(f), f.quality >= GOOD_FIT_QUALITY, f.pose.radius))
        if held(fit):
            with self._store_image(gray, colour, fit.pose, blur) as img:
                refit = store_mod.locate_store(img, fit.pose, flying_left=self.flying_left,
                                               opposite_limbs=fit.opposite_limbs)
            fit = refit if refit else fit
            self.candidates = [search_mod.candidate_of(fit.quality, fit.pose, accepted=True)]
            return fit
        log.warning("the hint's store (tail %s, nose %s) is not held by the fit there (%s); searching the frame",
                    h.tail_px, h.nose_px, fit.reason if not fit else "it moved away")
        return None

    def _store(self, gray, frame, roundel_uv, roundel_diam, exclude_above, colour=None):
        pred = self._predict_store(frame, roundel_uv)
        blur = self.store_fits[max(self.store_fits)].blur if self.store_fits else 1.0
        if self.cfg.hint is not None and frame == self.cfg.hint.frame:
            fit = self._hinted_store(gray, colour, blur)
            if fit:
                return fit
        if pred is not None:
            with self._store_image(gray, colour, pred, blur) as img:
                fit = store_mod.measure_store(img, pred, flying_left=self.flying_left,
                                              opposite_limbs=self.opposite_limbs, cap_kinds=self.cap_kinds)
                if fit and (np.hypot(fit.pose.tail_u - pred.tail_u, fit.pose.tail_v - pred.tail_v) > 1.0
                            or abs(fit.pose.phi_deg - pred.phi_deg) > 0.3):
                    fit2 = store_mod.measure_store(img, fit.pose, flying_left=self.flying_left,
                                                   opposite_limbs=self.opposite_limbs, cap_kinds=self.cap_kinds)
                    fit = fit2 if fit2 else fit
            # (the prediction extrapolates the last three frames: on a shaking camera with grainy frames
            # it is a few px off, which a fit that kept the store's length has simply corrected)
            gate = max(TRACK_GATE_PX, TRACK_GATE_LENGTHS * pred.length)
            if fit and np.hypot(fit.pose.tail_u - pred.tail_u, fit.pose.tail_v - pred.tail_v) < gate:
                return fit
            if not fit and fit.reason == "store-out-of-frame":
                return fit
            log.debug("frame %d: store prediction failed (%s); searching the whole frame", frame,
                      fit.reason if not fit else "moved")
        return self._search_store(gray, frame, roundel_uv, roundel_diam, exclude_above, colour, blur)

    def _d_over_l(self) -> float:
        s = self.cfg.store
        return float(np.sqrt(4.0 * s.reference_area_m2 / np.pi) / s.length_m)

    def _search_store(self, gray, frame, roundel_uv, roundel_diam, exclude_above, colour, blur):
        """The whole frame searched for the store by its shape (:mod:`.search`): the candidates verified by
        the precise fit in luma, the best kept (fit quality times its agreement with the store's proportions)
        and refitted in the image the film's store is read in.

        A size prior (the roundel's true size, or the film's store measured in earlier frames) narrows the
        search first. Its best is taken at once where it is confident: a fit of CONFIDENT_VALUE that keeps
        the prior's length within PRIOR_LENGTH_TOLERANCE. Otherwise, while the film's store has not been
        measured, every size is searched too (on at most FULL_SEARCHES frames, then every FULL_SEARCH_EVERY-th:
        a whole-frame search at every size costs seconds), the better of the two kept, and a prior that
        disagreed with it recorded (:attr:`prior_disagreement`)."""
        W = gray.shape[1]
        prior = self._expected_store_size(roundel_diam, W)
        has_prior = len(prior) == 1
        circle = (roundel_uv[0], roundel_uv[1], roundel_diam / 2.0) if roundel_diam else None
        found = []       # (value, fit, candidates, the best's index among them, from the prior's sizes, offset)
        every: list = []  # every stage's candidates, in order
        stages = [(prior, True)] if has_prior else []
        if not has_prior or self.store_size is None:
            stages.append((self._all_sizes(W), False))
        for sizes, is_prior in stages:
            if not is_prior:
                if found and found[0][0] >= CONFIDENT_VALUE and abs(found[0][1].pose.length / prior[0][0] - 1) \
                        < PRIOR_LENGTH_TOLERANCE:
                    break
                if self._full_searches >= FULL_SEARCHES and frame % FULL_SEARCH_EVERY:
                    break
                self._full_searches += 1
            found.append((*self._verify_candidates(gray, colour, sizes, exclude_above, circle, is_prior), is_prior,
                          len(every)))
            every += found[-1][2]
        found = [f for f in found if f[1] is not None and f[0] >= MIN_SEARCH_VALUE]
        if not found:
            self.candidates = every
            return store_mod.StoreFailure("no-store")
        # the prior's best unless a store of another size holds clearly better (a wrong prior's best is a
        # part of the store, or another body, and holds worse than the store at its own size)
        best_value, best, _, best_i, is_prior, offset = max(
            found, key=lambda f: f[0] * (PRIOR_PREFERENCE if f[4] else 1.0))
        with self._store_image(gray, colour, best.pose, blur) as img:
            fit = store_mod.locate_store(img, best.pose, flying_left=self.flying_left,
                                         opposite_limbs=best.opposite_limbs)
        fit = fit if fit else best
        every[offset + best_i] = replace(every[offset + best_i], accepted=True, reason="")
        self.candidates = every
        if has_prior and (not is_prior or abs(fit.pose.length / prior[0][0] - 1) >= PRIOR_LENGTH_TOLERANCE):
            self._note_prior(prior, fit.pose.length)
        return fit

    def _verify_candidates(self, gray, colour, sizes, exclude_above, circle, is_prior):
        """The search's candidates at ``sizes``, each verified by the precise fit: the best fit, its value
        (fit quality times the proportions' agreement), every candidate as a Candidate record, and the best's
        index among them."""
        poses = search_mod.find_candidates(gray, colour, sizes=sizes, flying_left=self.flying_left,
                                           exclude_above=exclude_above, exclude_circle=circle)
        d_over_l = self._d_over_l()
        best, best_value, cands, best_i = None, 0.0, [], -1
        # (each candidate's fit on search_map's threads: the edge fits' compiled core releases the GIL)
        fits = roundel_mod.search_map(lambda sp: self._verify(gray, sp[1], is_prior), poses)
        for (score, pose), fit in zip(poses, fits):
            if not fit:
                cands.append(search_mod.candidate_of(score, pose, reason=f"fit-failed:{fit.reason}"))
                continue
            value = _ranked(fit) * search_mod.ratio_agreement(fit.pose, d_over_l)
            cands.append(search_mod.candidate_of(value, fit.pose, reason="weaker"))
            if value > best_value:
                best, best_value, best_i = fit, value, len(cands) - 1
        return best_value, best, cands, best_i

    def _all_sizes(self, width: int):
        """Every apparent size a store can have in a frame this wide: a geometric series, 1/12 to 2/3 of it."""
        d_over_l = self._d_over_l()
        sizes, L = [], width / 12.0
        while L < width / 1.5:
            sizes.append((L, 0.5 * d_over_l * L))
            L *= 1.12
        return sizes

    def _verify(self, gray, pose, is_prior: bool):
        """The precise fit from a searched pose. A searched length is known to a step of the size series
        (the shape's score barely tells a template a tenth short from the store's), and the fit's ends are
        found within 8 % of where the pose puts them: so the fit starts from the pose and, if that fails,
        from it 12 % and 25 % longer and 12 % shorter about the same centre, the best fit kept."""
        best = None
        for k in ((1.0,) if is_prior else VERIFY_LENGTHS):
            e = pose.e
            start = replace(pose, tail_u=float(pose.tail_u - 0.5 * (k - 1) * pose.length * e[0]),
                            tail_v=float(pose.tail_v - 0.5 * (k - 1) * pose.length * e[1]),
                            length=pose.length * k, radius=pose.radius * k, tail_a=pose.tail_a * k,
                            nose_a=pose.nose_a * k)
            fit = store_mod.locate_store(gray, start, flying_left=self.flying_left, opposite_limbs=None,
                                         rounds=VERIFY_ROUNDS)
            if fit and (best is None or not best or _ranked(fit) > _ranked(best)):
                best = fit
            elif best is None:
                best = fit
            if best and best.quality >= GOOD_FIT_QUALITY and not best.from_limbs:
                break
        return best

    def _note_prior(self, prior, found_length: float) -> None:
        """Record (once) that the size prior disagreed with the store found."""
        if self.prior_disagreement is not None:
            return
        L = prior[0][0]
        D_m = self.cfg.film.roundel_diameter_m
        if self.store_size is None and D_m:
            self.prior_disagreement = (f"roundel_diameter_m = {D_m:g} implies a {L:.0f} px store; the store found "
                                       f"is {found_length:.0f} px long: is the roundel's outer ring read?")
        else:
            self.prior_disagreement = (f"the store was expected {L:.0f} px long from the earlier frames; "
                                       f"the store found is {found_length:.0f} px long")
        log.warning("%s", self.prior_disagreement)

    # ------------------------------------------------------------------ one frame
    def measure(self, frame: int, gray: np.ndarray, file: str = "", colour: np.ndarray | None = None) -> FrameResult:
        """Measure one grey float frame (H, W) in [0, 1]; ``colour``: the decoded colour frame (BGR, any
        dtype) of a colour film, in which the store is read where that beats luma (:mod:`.colour`)."""
        prev = self.roundel
        saved = {name: getattr(self, name) for name in _MEASURE_STATE}
        self.candidates = []
        self._hint_frame = (self.cfg.hint is not None and self.cfg.hint.roundel_px is not None
                            and frame == self.cfg.hint.frame)
        rfit = self._roundel(gray, colour)
        if rfit and np.isfinite(rfit.ring_chi2):
            # the ring ratios are the first frame's: on the first tracked frame they must give one diameter
            # (a first frame whose inner rings were fitted off their edges gave ratios that made every later
            # diameter 1-2 % large: the zoom ratio with it, and the length gate rejected the whole film);
            # the choice is the film's, so that the zoom ratio is one estimator's throughout
            if self.combine_rings is None:
                self.combine_rings = bool(rfit.ring_chi2 <= RING_AGREEMENT_CHI2)
            if not self.combine_rings:
                rfit = replace(rfit, diameter=rfit.outer_diameter, sigma_diameter=rfit.sigma_outer)
        if not rfit:
            return FrameResult(FrameMeasurement(frame=frame, file=file, reason="no-roundel"), None, None, None)
        shift = np.array([rfit.u - prev.u, rfit.v - prev.v]) if prev is not None else np.zeros(2)
        self.roundel = rfit
        self._keep_roundel_patch(gray, rfit)
        efit = self._edge(gray, shift, (rfit.u, rfit.v, rfit.diameter / 2.0))
        if not efit:
            self.edge = None
            return FrameResult(FrameMeasurement(frame=frame, file=file, reason="no-aircraft-edge",
                                                roundel_u_px=rfit.u, roundel_v_px=rfit.v,
                                                roundel_diam_px=rfit.diameter), rfit, None, None)
        self.edge = efit
        sfit = self._store(gray, frame, np.array([rfit.u, rfit.v]), rfit.diameter, (efit.v_mid, efit.slope),
                           colour)
        if sfit and self._roundel_rows is None and _under_store(rfit, sfit.pose):
            # the roundel is painted on the aircraft, above the store: a ring-like mark found on or below the
            # store (a stencil, a band's edge, a cloud) is not it; the frame is measured again with the roundel
            # searched above the store's upper limb, the state this attempt changed put back
            self.roundel_under_store += 1
            (log.warning if self.roundel_under_store == 1 else log.info)(
                "frame %d: the roundel found at (%.0f, %.0f) lies on or below the store; the roundel is painted "
                "on the aircraft, above the store: searching above it", frame, rfit.u, rfit.v)
            for name, value in saved.items():
                setattr(self, name, value)
            self._roundel_rows = int(max(_store_top(sfit.pose), 0))
            try:
                return self.measure(frame, gray, file, colour)
            finally:
                self._roundel_rows = None
        psi = efit.angle_deg + (180.0 if self.flying_left else 0.0)
        base = dict(frame=frame, file=file, roundel_u_px=rfit.u, roundel_v_px=rfit.v,
                    roundel_diam_px=rfit.diameter, aircraft_axis_deg=psi, sigma_roundel_px=rfit.sigma)
        if not sfit:
            return FrameResult(FrameMeasurement(reason=sfit.reason, **base), rfit, efit, None,
                               self._frame_candidates(rfit))
        p = sfit.pose
        if self.store_size is None:
            self.store_size = (p.length, p.radius)
            self.roundel_ref = rfit.diameter
            self.opposite_limbs = sfit.opposite_limbs   # the film's store is lit so (its first fit says)
        self.history = (self.history + [(frame, p, (rfit.u, rfit.v))])[-3:]
        sgn = -1.0 if self.flying_left else 1.0
        theta = sgn * _wrap_deg(p.phi_deg - psi)
        m = FrameMeasurement(tail_u_px=p.tail_u, tail_v_px=p.tail_v, axis_deg=theta, length_px=p.length,
                             sigma_tail_px=sfit.sigma_tail,
                             sigma_axis_deg=float(np.hypot(sfit.sigma_phi_deg, efit.sigma_angle_deg)),
                             sigma_length_px=sfit.sigma_length,
                             quality=float(min(rfit.quality, efit.quality, sfit.quality)),
                             **_tail_errors(sfit, sfit.sigma_tail_along, efit.sigma_angle_deg), **base)
        self.store_fits[frame] = sfit
        if self.cap_kinds is None and len(self.store_fits) >= CAP_KINDS_AFTER:
            self.cap_kinds = self._majority_cap_kinds()
        proj = self._proj if self.store_in_colour else None
        self.background.add(frame, gray, colour, proj, sfit, self.sky_motion.update(frame, gray, p))
        return FrameResult(m, rfit, efit, sfit, self._frame_candidates(rfit))

    def _frame_candidates(self, rfit) -> tuple[Candidate, ...]:
        """This frame's candidates: the roundel measured and the store search's (if the store was searched)."""
        r = (Candidate(kind="roundel", u=rfit.u, v=rfit.v, size_px=rfit.diameter, score=rfit.quality,
                       accepted=True),) if rfit else ()
        return r + tuple(self.candidates)

    # ------------------------------------------------------------------ the film's frames together
    def cap_ratios(self) -> tuple[float, float] | None:
        """The caps' semi-axes as fractions of the store's apparent length (median over the frames; over
        the frames that read each cap as the film does, :meth:`_film_cap_kinds`)."""
        fits = list(self.store_fits.values())
        if len(fits) < MIN_FRAMES_FOR_CAPS:
            return None
        out = []
        for end in ("tail", "nose"):
            kinds = [getattr(f, f"{end}_lines").kind for f in fits if getattr(f, f"{end}_lines") is not None]
            kind = max(set(kinds), key=kinds.count) if kinds else "ellipse"
            same = [f for f in fits if getattr(f, f"{end}_lines") is not None
                    and getattr(f, f"{end}_lines").kind == kind] or fits
            out.append(float(np.median([getattr(f.pose, f"{end}_a") / f.pose.length for f in same])))
        return out[0], out[1]

    def _majority_cap_kinds(self) -> tuple[str, str]:
        """The (tail, nose) cap shapes most of the film's measured frames read."""
        out = []
        for end in ("tail_lines", "nose_lines"):
            kinds = [getattr(f, end).kind for f in self.store_fits.values() if getattr(f, end) is not None]
            out.append(max(set(kinds), key=kinds.count) if kinds else "ellipse")
        return out[0], out[1]

    def _film_cap_kinds(self) -> None:
        """Each cap read as the film's frames mostly read it (ellipse or ogive: the store is rigid), in
        every frame's kept crossings, before the film's cap shape is refitted."""
        for end in ("tail_lines", "nose_lines"):
            kinds = [getattr(f, end).kind for f in self.store_fits.values() if getattr(f, end) is not None]
            if not kinds:
                continue
            kind = max(set(kinds), key=kinds.count)
            for fr, f in self.store_fits.items():
                lines = getattr(f, end)
                if lines is not None and lines.kind != kind:
                    self.store_fits[fr] = store_mod.refit_cap_kind(f, end, kind)

    def finish(self, measurements: list[FrameMeasurement]) -> list[FrameMeasurement]:
        """Refit every measured frame's tail and nose with the film's cap shape (the store is rigid),
        give them honest standard errors, and fuse the tail with the nose along the axis.

        1. One frame's near-vertex outline sees its cap's semi-axis only weakly, and the vertex
           estimate is correlated with it; with the semi-axes fixed at their median fraction of
           the length over the film (:func:`dropfilm.locate.store.refit_caps`) the tail point and
           the length are markedly more precise.
        2. The cap lines are 1 px apart and see the same grains: the autocorrelation of their
           residuals from line to line, pooled over the film's frames, gives the vertices'
           sandwich standard errors (:mod:`dropfilm.locate.uncertainty`).
        3. The store is rigid: where a frame's length agrees with the film's (its neighbours')
           length within its noise, the nose minus the film's length is a second measurement
           of the tail along the axis, and the two are combined by their variances
           (:meth:`_fuse_tails`). The apparent length and the gate stay as measured.

        Before 1, each cap's crossings are refitted with the sky's slope pooled over the neighbouring
        frames (:func:`dropfilm.locate.store.pool_sky_slopes`) and, where the neighbouring frames saw
        the sky behind the outline open, with that sky (:mod:`dropfilm.locate.background`).

        Uses the crossings kept from each frame's fit (and the neighbours' looks at the sky, gathered
        as the frames streamed; only a few frames' store regions are ever kept). Measurements of
        frames not measured by this reader pass through.
        """
        ratios = self.cap_ratios()
        if ratios is None:
            return list(measurements)
        self._film_cap_kinds()
        todo = {m.frame: self.store_fits[m.frame] for m in measurements
                if m.frame in self.store_fits and not m.reason and np.isfinite(m.tail_u_px)}
        spare = REFIT_ON_SPARE_CORE and frames_mod.DECODE_AHEAD
        keys = list(todo)
        # the film's limb shape for every frame's long edges (no frame on its own, pylon-misled shape)
        shape = self.edge_shape = store_mod.film_edge_shape(todo.values())
        # and the edge locator's pixel-phase bias, calibrated on the film's tilted frames; each frame's edges
        # refitted once with the shape (without one, the frame's own fit is reused: nothing to compute)
        if shape is None:
            rows = {f: store_mod.film_rows(todo[f], shape) for f in keys}
            parts = fork_map(lambda f: store_mod.phase_parts(todo[f], rows[f], ratios), keys, enabled=spare)
        else:
            def rows_and_parts(f):
                got = store_mod.film_rows(todo[f], shape)
                return got, store_mod.phase_parts(todo[f], got, ratios)
            both = fork_map(rows_and_parts, keys, enabled=spare)
            rows = {f: b[0] for f, b in zip(keys, both)}
            parts = [b[1] for b in both]
        self.phase_bias = store_mod.edge_phase_bias(None, shape, ratios, parts=parts)
        changed = fork_map(lambda f: _changes(todo[f], store_mod.refit_edges(todo[f], shape, self.phase_bias, ratios,
                                                                             rows=rows[f])), keys, enabled=spare)
        todo = {f: replace(todo[f], **d) if d else todo[f] for f, d in zip(keys, changed)}
        todo = self._pool_edge_correlation(todo)
        # the caps' sky slopes pooled over neighbouring frames (a cloud's gradient is slow, the grain is not)
        todo = store_mod.pool_sky_slopes(todo)
        # and where the neighbouring frames saw the sky behind a cap's outline, its structure
        self.background.flush()
        todo = background_mod.refit_with_background(todo, self.background)
        pooled: dict[str, list] = {"tail": [], "nose": []}
        keys = list(todo)
        cores = dict(zip(keys, fork_map(lambda f: store_mod.caps_core(todo[f], *ratios), keys,   # the cap fits,
                                        enabled=spare)))                                       # once a frame
        for f, fit in todo.items():
            res: dict = {}
            store_mod.refit_caps(fit, *ratios, residuals=res, core=cores[f])
            for key, seq in res.items():
                pooled[key].append(seq)
        rho = {key: uncertainty.residual_acf(seqs, CAP_ACF_LAGS) if seqs else None for key, seqs in pooled.items()}
        refit = {f: store_mod.refit_caps(fit, *ratios, rho=rho, core=cores[f]) for f, fit in todo.items()}
        self.refit_poses = {f: fit.pose for f, fit in refit.items()}     # (before the tail's fusion)
        fused = self._fuse_tails(refit)
        out = []
        for m in measurements:
            if m.frame not in refit:
                out.append(m)
                continue
            new = refit[m.frame]
            p = new.pose
            tail_u, tail_v, sigma_tail, sigma_along = p.tail_u, p.tail_v, new.sigma_tail, new.sigma_tail_along
            if m.frame in fused:
                tail_u, tail_v, sigma_tail, sigma_along = fused[m.frame]
            # the axis sigma: the store's part with the film's edge correlation, the fuselage edge's as measured
            old_phi = self.store_fits[m.frame].sigma_phi_deg
            sig_ref2 = max(m.sigma_axis_deg**2 - old_phi**2, 0.0)
            # the axis angle as refitted with the film's limb shape (the fuselage's angle as measured)
            sgn = -1.0 if self.flying_left else 1.0
            theta = m.axis_deg + sgn * _wrap_deg(p.phi_deg - self.store_fits[m.frame].pose.phi_deg)
            out.append(replace(m, tail_u_px=tail_u, tail_v_px=tail_v, length_px=p.length, axis_deg=float(theta),
                               sigma_tail_px=sigma_tail, sigma_length_px=new.sigma_length,
                               sigma_axis_deg=float(np.sqrt(new.sigma_phi_deg**2 + sig_ref2)),
                               **_tail_errors(new, sigma_along, float(np.sqrt(sig_ref2)))))
        return out

    @staticmethod
    def _pool_edge_correlation(fits: dict[int, store_mod.StoreFit]) -> dict[int, store_mod.StoreFit]:
        """Each frame's long-edge variances (axis angle, the mid-line across the axis) inflated by the
        film's edge-residual autocorrelation (the mean of the frames') instead of the frame's own: the
        grain's correlation is the film's, and one frame's estimate of it would add noise to the
        frames' relative weights."""
        rhos = [f.edge_rho for f in fits.values() if f.edge_rho is not None]
        if not rhos or len({len(r) for r in rhos}) != 1:
            return fits
        tau = uncertainty.integrated_time(np.mean(rhos, axis=0))
        out = {}
        for k, f in fits.items():
            r = tau / f.edge_tau if f.edge_rho is not None else 1.0
            out[k] = replace(f, sigma_phi_deg=f.sigma_phi_deg * np.sqrt(r), var_across=f.var_across * r,
                             cov_across_phi=f.cov_across_phi * r, edge_tau=tau)
        return out

    @staticmethod
    def _fuse_tails(fits: dict[int, store_mod.StoreFit]) -> dict[int, tuple]:
        """The tail along the axis combined with the nose minus the film's length: frame -> (u, v, sigma,
        sigma along the axis).

        The store is rigid, so its apparent length changes only smoothly from frame to frame
        (zoom drift, out-of-plane yaw, both slow). The film's length at a frame, L_i, is
        predicted from the other frames' lengths by a weighted local line in the frame
        number (+- FUSE_HALF_FRAMES; leave-one-out, so that the frame's own error is not in
        it), frames disagreeing with their neighbours by more than FUSE_GATE of their noise
        left out. (The roundel's diameter is not used for the zoom: its error drifts by
        ~5e-4 over a film, 0.2 px of a 400 px store.) A frame whose length agrees with L_i
        within FUSE_GATE of the noise of their difference has its tail moved along the axis
        by the variance-weighted share of the difference: tail + f (length - L_i) e,
        f = var_tail / (var_tail + var_nose + var_L_i), and its along-axis variance becomes
        the combination's. Frames that do not agree (a yaw setting in, a bad fit) keep their
        measured tail. Tail-nose correlation is neglected (measured -0.15..+0.1).
        """
        frames = [f for f in sorted(fits) if np.isfinite(fits[f].sigma_tail_along)
                  and np.isfinite(fits[f].sigma_nose_along)]
        if len(frames) < MIN_FRAMES_FOR_CAPS + 1:
            return {}
        fr = np.array(frames, float)
        ell = np.array([fits[f].pose.length for f in frames])
        st = np.array([fits[f].sigma_tail_along for f in frames])
        sn = np.array([fits[f].sigma_nose_along for f in frames])
        sl2 = st**2 + sn**2
        keep = np.ones(len(frames), bool)
        for _ in range(3):
            pred, var_pred = local_line(fr, ell, 1.0 / sl2, keep, FUSE_HALF_FRAMES, leave_out=True,
                                        min_points=MIN_FRAMES_FOR_CAPS, min_line=FUSE_LINE_POINTS)
            agree = np.isfinite(pred) & (np.abs(ell - pred) < FUSE_GATE * np.sqrt(sl2 + var_pred))
            if np.array_equal(agree, keep):
                break
            keep = agree
        out = {}
        for i, f in enumerate(frames):
            if not agree[i]:
                continue
            fit = fits[f]
            var_n = sn[i] ** 2 + var_pred[i]
            share = st[i] ** 2 / (st[i] ** 2 + var_n)
            t = np.array([fit.pose.tail_u, fit.pose.tail_v]) + share * (ell[i] - pred[i]) * fit.pose.e
            var_along = st[i] ** 2 * var_n / (st[i] ** 2 + var_n)
            out[f] = (float(t[0]), float(t[1]), float(np.sqrt(0.5 * (var_along + fit.var_across))),
                      float(np.sqrt(var_along)))
        return out


# what one attempt at a frame changes before its store is found (measure puts it back to search the roundel again)
_MEASURE_STATE = ("roundel", "roundel_patch", "edge", "fractions", "ring_weights", "template", "cut_template",
                  "prior_disagreement", "_full_searches", "rings_disagreement")


def _store_top(pose: store_mod.StorePose) -> float:
    """The image row of the store's upper limb where it is highest (at its tail or its nose)."""
    e = pose.e
    off = pose.radius / max(abs(e[0]), 1e-6)
    return float(min(pose.tail_v, pose.tail_v + pose.length * e[1]) - off)


def _under_store(rfit, pose: store_mod.StorePose) -> bool:
    """Whether the roundel's centre lies below the store's upper limb (the limb's line extended)."""
    e = pose.e
    v_axis = pose.tail_v + (rfit.u - pose.tail_u) * e[1] / e[0] if abs(e[0]) > 1e-6 else pose.tail_v
    return bool(rfit.v > v_axis - pose.radius / max(abs(e[0]), 1e-6))


def _ranked(fit: store_mod.StoreFit) -> float:
    """A fit's quality as the search ranks and accepts it: a fit that needed the limbs found as lines (the
    fit from the pose's radius failed) at LIMB_FIT_DISCOUNT of its own: at release the pylon hides the
    upper limb and a line inside the body can pass for it, and a reference area that misstates the body's
    section by half lets a part of the store pass for it (accepted on its own value, such fits were
    18 px off on test_hint_reads_every_frame_where_the_automatic_search_fails's film)."""
    return fit.quality * (LIMB_FIT_DISCOUNT if fit.from_limbs else 1.0)


def _changes(old, new) -> dict:
    """The fields of dataclass ``new`` that are not ``old``'s own objects (``dataclasses.replace`` keeps the
    others): ``replace(old, **_changes(old, new))`` equals ``new``; small to send back from a fork_map child."""
    if new is old:
        return {}
    return {f.name: getattr(new, f.name) for f in fields(new) if getattr(new, f.name) is not getattr(old, f.name)}


def _tail_errors(fit: store_mod.StoreFit, sigma_along: float, sigma_aircraft_deg: float) -> dict:
    """A measurement's tail errors resolved along and across the store's axis, the across part's
    correlation with the store axis's angle, and the fuselage reference's angle error."""
    sig_phi = np.radians(fit.sigma_phi_deg)
    across = float(np.sqrt(fit.var_across)) if fit.var_across >= 0 else float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = float(np.clip(fit.cov_across_phi / (across * sig_phi), -1.0, 1.0))
    return dict(sigma_tail_along_px=float(sigma_along), sigma_tail_across_px=across, corr_tail_axis=corr,
                sigma_aircraft_axis_deg=float(sigma_aircraft_deg))


def draw_overlay(image_gray: np.ndarray, result: FrameResult) -> np.ndarray:
    """A BGR 8-bit QA image: roundel (green), fuselage edge (blue), store axis and ends (red)."""
    img = cv2.cvtColor(np.clip(image_gray * 255.0, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    sh = 4
    k = float(1 << sh)
    if result.roundel is not None:
        r = result.roundel
        for rad in r.radii:
            cv2.circle(img, (int(r.u * k), int(r.v * k)), int(rad * k), (0, 255, 0), 1, cv2.LINE_AA, sh)
    if result.edge is not None:
        e = result.edge
        u0, u1 = e.u_span
        cv2.line(img, (int(u0 * k), int(e.v_at(u0) * k)), (int(u1 * k), int(e.v_at(u1) * k)),
                 (255, 128, 0), 1, cv2.LINE_AA, sh)
    if result.store is not None:
        p = result.store.pose
        t, n = p.point(0.0), p.point(p.length)
        cv2.line(img, (int(t[0] * k), int(t[1] * k)), (int(n[0] * k), int(n[1] * k)), (0, 0, 255), 1, cv2.LINE_AA, sh)
        for q in (t, n):
            cv2.circle(img, (int(q[0] * k), int(q[1] * k)), int(3 * k), (0, 0, 255), 1, cv2.LINE_AA, sh)
    reason = result.measurement.reason
    if reason:
        cv2.putText(img, reason, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2, cv2.LINE_AA)
    return img
