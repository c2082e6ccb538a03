"""From per-frame pixel measurements to the c.g. trajectory (seed Eqs. 1-4) and the gate.

Image axes: u = column (right), v = row (down). The aircraft's axes in the image:
e_x along its nose (image angle psi = aircraft_axis_deg), e_z its "down", which is
e_x turned +90 deg for a right-flying aircraft and -90 deg for a left-flying one
(the camera is upright either way). Then, per frame i:

    x_t-hat = (tail - roundel) . e_x,   z_t-hat = (tail - roundel) . e_z     (pixels)
    x-hat = x_t-hat + d-hat cos(theta-hat),  z-hat = z_t-hat + d-hat sin(theta-hat)   (Eq. 1)
    d-hat = d l-hat / l                                                     (Eq. 1c)
    x = U t + s_i x-hat_i - s_0 x-hat_0,  z = s_i z-hat_i - s_0 z-hat_0,  theta = theta-hat  (Eq. 2)

with the scale s_i = l / (l-hat_0 k_i) metres per pixel: l-hat_0 the apparent length
in the reference (first usable) frame and k_i = D-hat_i / D-hat_0 the zoom ratio
from the roundel's apparent diameter (k_i = 1 when the roundel diameter is not
measured, which is the seed's constant scale). D-hat_i is the film's diameter at the
frame, one low-order polynomial through the film's diameters (:func:`film_polynomial`: the
zoom and the range change smoothly; a constant where the film shows no zoom), where the
frame's own agrees with it within ZOOM_GATE standard errors. Frame times t = (F_N - F_release)/N
(Eq. 4), so a dropped frame keeps its place.

The store is rigid, so its zoom-corrected apparent length is the film's, not each frame's:
l-hat_0 is the mean over the first REFERENCE_FRAMES usable frames that agree with the first
frame's length within their noise (one frame's cap errors would otherwise scale the whole
trajectory), and the l-hat of Eq. 1c is the film's length at the frame (:func:`film_polynomial`
through the frames' zoom-corrected lengths, times k_i), which keeps the slow
changes (zoom, yaw) but not one frame's cap errors, 60 % of which d-hat would otherwise put
into the c.g. The trajectory's length_px column, the gate and the yaw stay per frame.

The length gate (seed): a frame is usable while its zoom-corrected apparent length
stays within the tolerance of the reference frame's: +-length_tolerance_mm on the
print (print_px_per_mm pixels per mm) or, when print_px_per_mm is not given, the
same tolerance relative to a print on which the store is 100 mm long (the seed's
prints), i.e. +-0.5 % of the length by default. The gate catches yaw out of the
film plane, which shortens the store but not the roundel; the yaw estimate is
arccos(l-hat_i / (k_i l-hat_0)).

The origin (Eq. 3: relative to the store at release). Eq. 2's s_0 x-hat_0, s_0 z-hat_0 are the
release frame's. When the release frame is not measured (its roundel or store not found, and
no frame before it measured either), they are extrapolated to t = 0 from the first
ORIGIN_FRAMES usable frames (:func:`release_origin`): one weighted quadratic in t per axis
through s_i x-hat_i and s_i z-hat_i, the c.g. relative to the roundel in metres. Near release
the store's motion relative to the aircraft is that of a nearly constant force, gravity less
lift along z and drag along x, so a quadratic (a constant acceleration) is the model, with its
linear term free: the velocity at release relative to the aircraft is not assumed zero (an
ejector's push; the aircraft's pitch rate turns its axes, which moves the store along x in
proportion to t). A line in x, which would do without drag, is 7.5 mm off at t = 0 from
frames 7-14 of the rendered drag scenario (C_D = 0.3), the quadratic 0.04 mm. The neglected
change of the force (the lift building up with alpha) leaves a bias that the fit's error does
not include: reducing the rendered scenarios' exact pixel truth with frames 1-6 left out puts
z_m 1.4-1.6 mm too far down in the clean and drag drops, 3.0 mm in the interference scenario
(its forces decay within 0.3 m), 0.1 mm with an ejector, and x_m within 0.1 mm in those (0.6 mm
with the aircraft pitching); with frames 1-3 left out 0.4-0.6 mm in z (1.1 mm interference). The
statistical error is ~7x one frame's sigma from frames 7-14 (~3x from 4-11): more frames
would lower it and raise the bias. With fewer than ORIGIN_MIN_FRAMES usable frames the fit's
residuals could not show a frame it does not describe, and the first usable frame stays the
origin. The summary line of ``dropfilm extract`` says when the origin was not measured
(:class:`~dropfilm.trajectory.ReleaseOrigin`, ``Trajectory.origin``). A film whose release
frame (or one before it) is measured is reduced exactly as before, that frame the origin.

A released store falls (:func:`falls_as_released`): relative to the aircraft it accelerates
downward at g less its lift over its weight and less the aircraft's own normal acceleration, at
least RELEASED_MIN_G of g in a clearance drop. Where the body measured falls by less than that
over the measured frames, it is not the released store (one still carried on its pylon, or a
part of the aircraft, taken for it) and no frame is usable (reason ``not-released``). A film too
short to tell (that least fall under RELEASED_MIN_FALL_M) is not judged.
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from dropfilm import G
from dropfilm.config import FilmConfig
from dropfilm.smooth import fit_polynomial, local_line
from dropfilm.trajectory import FrameMeasurement, ReleaseOrigin, Trajectory

ASSUMED_PRINT_STORE_LENGTH_MM = 100.0
ZOOM_GATE = 4.0                  # a frame's roundel diameter within this many standard errors of the film's
DIAMETER_PER_CENTRE_SIGMA = 3.0  # the diameter's error / the centre's sigma (measured 2.6-3.2 on rendered film)
FILM_LENGTH_HALF_FRAMES = 12     # the local line through the frames within +- this many: film_polynomial's fallback
REFERENCE_FRAMES = 16            # the reference length: the mean length over the first this many usable frames
REFERENCE_GATE = 2.5             # ... of those agreeing with the first frame's within this many standard errors
REFERENCE_FLOOR = 5e-4           # ... or this fraction of the length (a 1.8 deg yaw; the cap errors' slow part)
SLOW_MAX_DEGREE = 2              # the film's zoom and length: a polynomial in the frame number, degree 0..this
SLOW_MIN_FRAMES = 8              # ... through at least this many frames with a standard error
SLOW_FALLBACK = 2.0              # ... unless its residuals exceed this many times the frames' noise: then a local line
ORIGIN_FRAMES = 8                # an unmeasured release frame's origin: extrapolated from the first this many usable frames
ORIGIN_DEGREE = 2                # ... a polynomial in t of this degree (constant acceleration) per axis
ORIGIN_MIN_FRAMES = 6            # ... with at least this many (twice the quadratic's terms: 3 degrees of freedom to judge it)
RELEASED_MIN_G = 0.25            # a released store falls away from the aircraft at no less than this fraction of g
RELEASED_MIN_FALL_M = 0.1        # ... judged where that least fall over the measured frames is at least this (m)

log = logging.getLogger(__name__)


def frame_times(frames, cfg: FilmConfig) -> np.ndarray:
    """Eq. 4: t = (F_N - release_frame) / N, seconds."""
    return (np.asarray(frames, float) - cfg.film.release_frame) / cfg.film.frame_rate_hz


def aircraft_axes(psi_deg, direction: str):
    """Unit vectors e_x (nose) and e_z (down) in image (u, v) for image angles psi."""
    psi = np.radians(psi_deg)
    sgn = 1.0 if direction == "right" else -1.0
    ex = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    ez = sgn * np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    return ex, ez


def length_tolerance_px(cfg: FilmConfig, reference_length_px: float) -> float:
    """The gate's half-width in scan pixels (see module doc)."""
    tol_mm = cfg.film.length_tolerance_mm
    if cfg.film.print_px_per_mm is not None:
        return tol_mm * cfg.film.print_px_per_mm
    return reference_length_px * tol_mm / ASSUMED_PRINT_STORE_LENGTH_MM


def film_length(frame, corrected, sigma, use, half: float = FILM_LENGTH_HALF_FRAMES) -> np.ndarray:
    """The store's zoom-corrected apparent length as the film sees it at every frame: a weighted
    (1 / sigma^2) local line in the frame number through the ``use`` frames within +-``half``
    (a constant with fewer than 4 of them), NaN where none is near.

    The store is rigid: its zoom-corrected apparent length changes only with out-of-plane yaw,
    slowly, while one frame's measured length carries the errors of both cap fits (0.05-0.1 px,
    correlated over several frames by the background behind the caps and by their subpixel
    phase). A local line is exact for a constant length and for a length changing linearly.
    """
    w = np.where(np.isfinite(sigma) & (sigma > 0), 1.0 / np.maximum(sigma, 1e-6) ** 2, 1.0)
    w = np.where(use & np.isfinite(corrected), w, 0.0)
    y = np.where(w > 0, corrected, 0.0)
    return local_line(frame, y, w, w > 0, half, min_points=1, min_line=4)[0]


def film_polynomial(frame, y, sigma, use, max_degree: int = SLOW_MAX_DEGREE, gate: float = ZOOM_GATE,
                    half: float = FILM_LENGTH_HALF_FRAMES) -> np.ndarray:
    """A slowly changing quantity of the film (the roundel's diameter for the zoom; the store's
    zoom-corrected length for Eq. 1c) at every frame: one weighted least-squares polynomial in
    the frame number through the ``use`` frames, of the lowest degree (0..``max_degree``) the
    data call for (:func:`dropfilm.smooth.fit_polynomial`, criterion "backward": each term kept
    only if it lowers chi^2 by its 99 % point), frames beyond ``gate`` standard errors of the
    first fit left out of the second.

    Over a whole film rather than a local line's +-``half`` frames: a local line's value carries
    the noise of the ~25 frames it averages, and that error wanders smoothly from frame to frame,
    which is the one kind of error the identification cannot tell from the store's motion (the
    zoom scales every position: 1e-4 of it is 0.03 px at 300 px from the roundel, the tail's
    own error). A film without zoom gets degree 0, a constant, exactly: on 40 simulated such
    films the selection kept a spurious term in 1 (BIC in 4, AICc in 13; a spurious line's ends
    wander by 0.5x one frame's error, a cubic's by 3x). Where the polynomial does not describe
    the frames (its residuals over SLOW_FALLBACK times their noise: a zoom that is not smooth
    over the film) the local line (:func:`film_length`) is used, as it is with fewer than
    SLOW_MIN_FRAMES frames with a standard error, and beyond the frames fitted (no extrapolation).
    NaN where the frame is not usable and no value can be given.
    """
    frame, y, sigma = (np.asarray(v, float) for v in (frame, y, sigma))
    use = np.asarray(use, bool) & np.isfinite(y)
    sig = np.where(np.isfinite(sigma) & (sigma > 0), sigma, np.nan)
    local = lambda: film_length(frame, y, sigma, use, half)
    if np.count_nonzero(use & np.isfinite(sig)) < SLOW_MIN_FRAMES:
        return local()                             # (without the frames' noise no degree can be judged)
    sig = np.where(np.isfinite(sig), sig, np.nanmedian(sig[use]))
    sel = use.copy()
    lo, hi = frame[sel].min(), frame[sel].max()
    for _ in range(2):
        fit = fit_polynomial(frame[sel], y[sel], max_degree=max_degree, min_degree=0, criterion="backward",
                             weights=1.0 / sig[sel])
        scale = float(np.sqrt(max(1.0, fit.scores[fit.degree] / max(fit.n - fit.degree - 1, 1))))
        pred = fit(frame)
        keep = use & (np.abs(y - pred) <= gate * sig * scale)
        if np.array_equal(keep, sel) or np.count_nonzero(keep) < SLOW_MIN_FRAMES:
            break
        sel = keep
    if scale > SLOW_FALLBACK:
        return local()
    inside = (frame >= lo) & (frame <= hi)
    return pred if inside.all() else np.where(inside, pred, local())


def _origin_fit(t, y, sigma, degree: int) -> tuple[float, float]:
    """The value at t = 0 of a weighted (1 / sigma^2) least-squares polynomial of ``degree`` in t
    through (t, y), and its standard error: the fit's covariance, scaled by chi^2 per degree of
    freedom where the residuals exceed the sigmas (the frames' errors are correlated over a few
    frames, and a frame the sigmas do not describe shows there). Without sigmas (all NaN or 0)
    the fit is unweighted and the error comes from the residuals alone."""
    known = np.isfinite(sigma) & (sigma > 0)
    have_sigma = bool(known.any())
    sig = np.where(known, sigma, np.median(sigma[known]) if have_sigma else 1.0)
    tau = t / np.max(np.abs(t))                    # (well conditioned: t to [0, 1]; the value at t = 0 is the same)
    A = np.vander(tau, degree + 1, increasing=True) / sig[:, None]
    b = y / sig
    coef = np.linalg.lstsq(A, b, rcond=None)[0]
    cov = np.linalg.inv(A.T @ A)
    dof = len(t) - (degree + 1)
    chi2 = float(np.sum((b - A @ coef) ** 2))
    if not have_sigma:
        factor = chi2 / dof if dof > 0 else np.nan     # (no sigmas and no residuals: no error to give)
    else:
        factor = max(1.0, chi2 / dof) if dof > 0 else 1.0
    return float(coef[0]), float(np.sqrt(cov[0, 0] * factor))


def release_origin(frame, t, x_rel, z_rel, sigma_x, sigma_z, usable, release_frame: int,
                   n_frames: int = ORIGIN_FRAMES, degree: int = ORIGIN_DEGREE) -> ReleaseOrigin:
    """The c.g.'s position at release (t = 0) when no frame at or before it was measured: the value
    at t = 0 of a weighted polynomial of ``degree`` in t (:func:`_origin_fit`) through the first
    ``n_frames`` usable frames' positions ``x_rel``, ``z_rel`` (s x-hat, s z-hat: the c.g. relative to
    the roundel, aircraft axes, metres), each axis on its own, weighted by the frames' sigmas (see
    the module doc for the model). With fewer than ORIGIN_MIN_FRAMES usable frames no extrapolation
    can be judged: ``method`` "first-frame", the first usable frame's position (NaN with none)."""
    ok = np.flatnonzero(np.asarray(usable, bool) & np.isfinite(x_rel) & np.isfinite(z_rel) & (t > 0))
    if len(ok) < ORIGIN_MIN_FRAMES:
        if len(ok) == 0:
            return ReleaseOrigin(release_frame=int(release_frame), method="first-frame", frames=())
        i = int(ok[0])
        return ReleaseOrigin(release_frame=int(release_frame), method="first-frame", frames=(int(frame[i]),),
                             x0_m=float(x_rel[i]), z0_m=float(z_rel[i]))
    use = ok[:n_frames]
    x0, sx0 = _origin_fit(t[use], x_rel[use], sigma_x[use], degree)
    z0, sz0 = _origin_fit(t[use], z_rel[use], sigma_z[use], degree)
    return ReleaseOrigin(release_frame=int(release_frame), method="extrapolated",
                         frames=tuple(int(f) for f in frame[use]), degree=degree,
                         x0_m=x0, z0_m=z0, sigma_x0_m=sx0, sigma_z0_m=sz0)


def _col(ms, name):
    return np.array([getattr(m, name) for m in ms], float)


READER_COLUMNS = ("roundel_u_px", "roundel_v_px", "roundel_diam_px", "aircraft_axis_deg", "tail_u_px",
                  "tail_v_px", "axis_deg", "length_px", "sigma_roundel_px", "sigma_tail_px", "sigma_axis_deg",
                  "sigma_length_px", "quality", "sigma_tail_along_px", "sigma_tail_across_px", "corr_tail_axis",
                  "sigma_aircraft_axis_deg")


def reduce(measurements: Sequence[FrameMeasurement], cfg: FilmConfig, name: str = "") -> Trajectory:
    """Reduce a film's measurements (frame order) to a :class:`Trajectory` (Eqs. 1-4, gate)."""
    ms = sorted(measurements, key=lambda m: m.frame)
    n = len(ms)
    frame = np.array([m.frame for m in ms], int)
    reason = np.array([m.reason for m in ms], dtype=object)
    c = {f: _col(ms, f) for f in READER_COLUMNS}
    default_psi = 0.0 if cfg.film.flight_direction == "right" else 180.0
    psi = np.where(np.isfinite(c["aircraft_axis_deg"]), c["aircraft_axis_deg"], default_psi)
    ex, ez = aircraft_axes(psi, cfg.film.flight_direction)
    r = np.stack([c["tail_u_px"] - c["roundel_u_px"], c["tail_v_px"] - c["roundel_v_px"]], axis=-1)
    xt = np.sum(r * ex, axis=-1)
    zt = np.sum(r * ez, axis=-1)
    th = np.radians(c["axis_deg"])
    lhat = c["length_px"]
    # measured: the reader gave the tail, the axis and a length, so that Eq. 1 has a c.g.
    measured = (np.array([m.reason == "" for m in ms]) & np.isfinite(xt) & np.isfinite(zt) & np.isfinite(th)
                & np.isfinite(lhat) & (lhat > 0))
    reason = np.where((reason == "") & ~measured, "not-measured", reason)
    t = frame_times(frame, cfg)
    usable = measured.copy()
    scale = np.full(n, np.nan)
    yaw = np.full(n, np.nan)
    length, zoom = lhat, np.ones(n)            # the store's length at the frame for Eq. 1c, and its zoom
    if measured.any():
        i0 = int(np.argmax(measured))
        zoom, usable, reason = _zoom(frame, c, measured, usable, reason, i0)
        usable, reason, lref, yaw, length = _film_length(cfg, frame, lhat, zoom, c["sigma_length_px"], usable,
                                                         reason, i0)
        scale = cfg.store.length_m / (lref * zoom)
    dhat = cfg.store.cg_from_tail_m * length * zoom / cfg.store.length_m      # Eq. 1c
    xh = xt + dhat * np.cos(th)                                            # Eq. 1a
    zh = zt + dhat * np.sin(th)                                            # Eq. 1b
    x = np.full(n, np.nan)
    z = np.full(n, np.nan)
    if measured.any():
        U = cfg.flight.airspeed_m_s
        x = U * t + scale * xh - scale[i0] * xh[i0]                            # Eq. 2a
        z = scale * zh - scale[i0] * zh[i0]                                    # Eq. 2b
    sx, sz, corr = _cg_errors(c, scale, xh, zh, th, dhat, cfg)
    origin = None
    if measured.any() and t[i0] > 0:
        # no frame at or before release measured: Eq. 2's origin s_0 x-hat_0, s_0 z-hat_0 extrapolated to
        # t = 0 from the first usable frames (release_origin), weighted by their sigmas, for every frame;
        # with too few frames to extrapolate the first usable frame stays the origin, as above
        origin = release_origin(frame, t, scale * xh, scale * zh, sx, sz, usable, cfg.film.release_frame)
        if origin.method == "extrapolated":
            x = cfg.flight.airspeed_m_s * t + scale * xh - origin.x0_m          # Eq. 2a
            z = scale * zh - origin.z0_m                                       # Eq. 2b
    if measured.any():
        usable, reason = _released(t, z, measured, usable, reason, frame, name)
    return Trajectory(
        frame=frame, t_s=t, usable=usable, reason=reason,
        roundel_u_px=c["roundel_u_px"], roundel_v_px=c["roundel_v_px"],
        tail_u_px=c["tail_u_px"], tail_v_px=c["tail_v_px"], axis_deg=c["axis_deg"],
        length_px=lhat, x_m=np.where(measured, x, np.nan), z_m=np.where(measured, z, np.nan),
        theta_deg=np.where(measured, c["axis_deg"], np.nan),                  # Eq. 2b
        file=np.array([m.file for m in ms], dtype=object), roundel_diam_px=c["roundel_diam_px"],
        aircraft_axis_deg=c["aircraft_axis_deg"], sigma_roundel_px=c["sigma_roundel_px"],
        sigma_tail_px=c["sigma_tail_px"], sigma_axis_deg=c["sigma_axis_deg"],
        sigma_length_px=c["sigma_length_px"], quality=c["quality"], yaw_deg=yaw,
        scale_m_per_px=scale, sigma_x_m=sx, sigma_z_m=sz, sigma_theta_deg=c["sigma_axis_deg"],
        sigma_tail_along_px=c["sigma_tail_along_px"], sigma_tail_across_px=c["sigma_tail_across_px"],
        corr_tail_axis=c["corr_tail_axis"], sigma_aircraft_axis_deg=c["sigma_aircraft_axis_deg"],
        name=name, origin=origin, **corr)


def falls_as_released(t, z, measured) -> tuple[bool | None, float, float]:
    """Whether the body measured falls away from the aircraft as a released store must: (verdict, its fall
    and the least fall of a released store, m). None where the film is too short to tell.

    Released, a store accelerates away from the aircraft at g less its lift over its weight (a few
    per cent of g for a drop tank at the seed's C_L) and less the aircraft's own normal acceleration
    in a push-over (a few tenths of g at most in a clearance drop): at least RELEASED_MIN_G of g. Over
    the measured frames (t from release) its c.g. then falls by at least 0.5 g_min (t_late^2 -
    t_early^2), the early and late times the means of the first and last quarter of the measured
    frames, and the fall measured is the difference of those quarters' median z. A body that falls
    by less is not the released store: a store still carried on another pylon, or a part of the
    aircraft, which the reader took for it. The test applies where that least fall is at least
    RELEASED_MIN_FALL_M, some hundred times the reader's noise, so that a short film is not judged."""
    idx = np.flatnonzero(measured & np.isfinite(z) & np.isfinite(t))
    if len(idx) < 4:
        return None, float("nan"), float("nan")
    k = max(1, len(idx) // 4)
    early, late = idx[:k], idx[-k:]
    te, tl = float(np.mean(np.maximum(t[early], 0.0))), float(np.mean(t[late]))
    least = 0.5 * RELEASED_MIN_G * G * (tl * tl - te * te)
    fall = float(np.median(z[late]) - np.median(z[early]))
    if not least >= RELEASED_MIN_FALL_M:
        return None, fall, least
    return bool(fall >= least), fall, least


def _released(t, z, measured, usable, reason, frame, name: str):
    """The usable flags and reasons once the film's body is judged (:func:`falls_as_released`): a body
    that does not fall leaves no frame usable (reason ``not-released``), with a warning."""
    ok, fall, least = falls_as_released(t, z, measured)
    if ok is not False:
        return usable, reason
    idx = np.flatnonzero(measured)
    log.warning("%sthe body measured does not fall away from the aircraft as a released store does: its c.g. "
                "falls %.3g m from frame %d to frame %d, where a released store falls at least %.3g m; it is "
                "not the released store (one still carried on its pylon, or a part of the aircraft?): no frame "
                "is usable; point the reader at the store with a hint (extract --hint)",
                f"{name}: " if name else "", fall, int(frame[idx[0]]), int(frame[idx[-1]]), least)
    reason = np.where(usable, "not-released", reason)
    return np.zeros_like(usable), reason


def _zoom(frame, c: dict, measured, usable, reason, i0: int):
    """The zoom ratio of every frame against frame ``i0``, from the film's roundel diameter at the frame
    (a polynomial over the film, :func:`film_polynomial`, as the store's length): one frame's diameter
    error (1.5e-4 of it) would scale that frame's whole position, 0.3 mm at 2 m below the aircraft, the
    most at the frames that set C_L. A frame whose diameter departs from the film's by more than
    ZOOM_GATE of its standard error keeps its own (a zoom that is not smooth in time over
    +-FILM_LENGTH_HALF_FRAMES frames; the diameter's error is taken as DIAMETER_PER_CENTRE_SIGMA times
    the centre's; a frame without one keeps its own too). Returns (zoom, usable, reason): a frame
    without a zoom is not usable ("no-roundel-size")."""
    D = c["roundel_diam_px"]
    zoom = np.ones(len(frame))
    if not (np.isfinite(D[i0]) and D[i0] > 0):
        return zoom, usable, reason
    have = measured & np.isfinite(D) & (D > 0)
    sD = DIAMETER_PER_CENTRE_SIGMA * c["sigma_roundel_px"]
    Dfilm = film_polynomial(frame, D, sD, have)
    Dfilm = np.where(np.isfinite(sD) & (np.abs(D - Dfilm) <= ZOOM_GATE * sD), Dfilm, D)   # (NaN line: own)
    zoom = np.where(np.isfinite(D) & (D > 0), Dfilm / Dfilm[i0], np.nan)
    bad_zoom = measured & ~np.isfinite(zoom)
    usable = usable & ~bad_zoom
    reason = np.where(bad_zoom & (reason == ""), "no-roundel-size", reason)
    return zoom, usable, reason


def _film_length(cfg: FilmConfig, frame, lhat, zoom, sigma_length, usable, reason, i0: int):
    """The length gate, the yaw, the reference length and the film's length at each frame, from the
    zoom-corrected lengths. Returns (usable, reason, reference length, yaw, film length).

    The gate and the yaw are against the first measured frame's length (``i0``, whose zoom ratio is 1),
    as the seed's (the gate's half-width too), not a length extrapolated to release: the store leaves
    without yaw and its apparent length goes as cos(yaw), flat near zero yaw (0.5 % is 5.7 deg), so a
    few frames after release it is still the release length within a small part of the gate, while an
    extrapolation would carry the lengths' cap errors (0.05-0.1 px) amplified ~7x (frames 7-14), 0.5 px
    of the default gate's 0.84 px at 56 px/m. The scale's reference length is the mean over the first
    REFERENCE_FRAMES usable frames (the store released without yaw), not the first frame's alone, whose
    cap errors would scale the whole trajectory; and d-hat (Eq. 1c) comes from the film's length at the
    frame (film_polynomial), not the frame's own, which would put 60 % of the nose's error into the c.g.
    (the tail is already fused with the nose along the axis: FilmReader.finish)."""
    corrected = lhat / zoom
    lref = lhat[i0]
    tol = length_tolerance_px(cfg, lref)
    with np.errstate(invalid="ignore"):
        gate = np.abs(corrected - lref) <= tol
    gated = usable & ~gate
    reason = np.where(gated & (reason == ""), "length-gate", reason)
    usable = usable & gate
    with np.errstate(invalid="ignore"):
        yaw = np.degrees(np.arccos(np.clip(corrected / lref, -1.0, 1.0)))
    sl = np.where(np.isfinite(sigma_length), sigma_length, 0.0)
    first = np.flatnonzero(usable)[:REFERENCE_FRAMES]
    # only frames agreeing with the first within their noise: a yaw setting in is left out
    first = first[np.abs(corrected[first] - lref)
                  <= np.maximum(REFERENCE_GATE * np.hypot(sl[first], sl[i0]), REFERENCE_FLOOR * lref)]
    if len(first):
        w = np.where(sl[first] > 0, 1.0 / np.maximum(sl[first], 1e-6) ** 2, 1.0)
        lref = float(np.sum(w * corrected[first]) / np.sum(w))
    lfilm = film_polynomial(frame, corrected, sigma_length, usable)
    lfilm = np.where(np.isfinite(lfilm), lfilm, corrected)
    return usable, reason, lref, yaw, lfilm


def _cg_errors(c: dict, scale, xh, zh, th, dhat, cfg: FilmConfig):
    """The c.g.'s standard errors in x and z (m) and the correlations of x, z, theta per frame: from
    the reader's resolved errors (:func:`cg_covariance`) where it gave them, else the tail's
    per-coordinate sigma in both channels, the axis's lever at d-hat, independent."""
    n = len(th)
    sr = np.nan_to_num(c["sigma_roundel_px"])
    stl = np.nan_to_num(c["sigma_tail_px"])
    sth = np.radians(np.nan_to_num(c["sigma_axis_deg"]))
    sx = scale * np.sqrt(sr**2 + stl**2 + (dhat * np.sin(th) * sth) ** 2)
    sz = scale * np.sqrt(sr**2 + stl**2 + (dhat * np.cos(th) * sth) ** 2)
    cov = cg_covariance(xh, zh, th, dhat, c, +1.0 if cfg.film.flight_direction == "right" else -1.0)
    resolved = np.all(np.isfinite(cov.reshape(n, 9)), axis=1)
    sd = np.sqrt(np.abs(np.diagonal(cov, axis1=1, axis2=2)))
    sx = np.where(resolved, scale * sd[:, 0], sx)
    sz = np.where(resolved, scale * sd[:, 1], sz)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = {k: np.where(resolved, cov[:, i, j] / (sd[:, i] * sd[:, j]), np.nan)
                for k, (i, j) in (("corr_x_z", (0, 1)), ("corr_x_theta", (0, 2)), ("corr_z_theta", (1, 2)))}
    return sx, sz, corr


def cg_covariance(xh, zh, th, dhat, c: dict, sgn: float) -> np.ndarray:
    """The c.g.'s per-frame error covariance (n, 3, 3) in (x-hat px, z-hat px, theta rad) from the
    reader's errors: the tail along the store's axis and across it (the across part correlated
    with the axis angle: the long edges' line pivots about its centroid, not about the tail, and
    the c.g. sits d-hat further along), the store axis's angle, the fuselage reference's angle
    (which turns the whole tail-roundel vector about the roundel, and theta with it) and the
    roundel's centre. NaN where the reader did not resolve the tail's errors.

    Linearised Eq. 1 in the aircraft's axes, a = (cos theta, sin theta) along the store and
    b = (-sin theta, cos theta) across it (the image's across-axis direction is b for a
    right-flying aircraft, -b for a left-flying one, sgn = -1, which mirrors the image's angles):
    d(x-hat, z-hat) = d_along a + sgn d_across b + d-hat d_theta b + sgn (z-hat, -x-hat) d_psi - d_roundel,
    d_theta = sgn (d_phi - d_psi)."""
    n = len(th)
    s_al = c["sigma_tail_along_px"]
    s_ac = c["sigma_tail_across_px"]
    rho = c["corr_tail_axis"]
    s_phi = np.radians(np.sqrt(np.maximum(c["sigma_axis_deg"] ** 2 - c["sigma_aircraft_axis_deg"] ** 2, 0.0)))
    s_psi = np.radians(c["sigma_aircraft_axis_deg"])
    s_r = c["sigma_roundel_px"]
    cs, sn = np.cos(th), np.sin(th)
    a = np.stack([cs, sn, np.zeros(n)], axis=-1)
    b = np.stack([-sn, cs, np.zeros(n)], axis=-1)
    # independent sources: along, the across part not tied to the angle, the store angle (with the
    # across part it carries), the fuselage angle, the roundel's two coordinates
    beta = rho * s_ac / np.where(s_phi > 0, s_phi, np.nan)
    cols = [(a, s_al),
            (sgn * b, s_ac * np.sqrt(np.maximum(1.0 - rho**2, 0.0))),
            (sgn * (beta + dhat)[:, None] * b + np.array([0.0, 0.0, sgn]), s_phi),
            (sgn * np.stack([zh, -xh, -np.ones(n)], axis=-1), s_psi),
            (np.tile([-1.0, 0.0, 0.0], (n, 1)), s_r),
            (np.tile([0.0, -1.0, 0.0], (n, 1)), s_r)]
    cov = np.zeros((n, 3, 3))
    for v, sig in cols:
        cov += (sig**2)[:, None, None] * v[:, :, None] * v[:, None, :]
    return cov


def project(t_s, x_m, z_m, theta_deg, cfg: FilmConfig, *, px_per_m, roundel_uv, aircraft_axis_deg=None,
            yaw_deg=0.0, roundel_diam_m: float | None = None):
    """The inverse of :func:`reduce`: a c.g. trajectory to the pixel measurements.

    ``px_per_m``, ``roundel_uv`` (shape (T, 2) or (2,)), ``aircraft_axis_deg`` and
    ``yaw_deg`` may vary per frame. x_m is inertial (includes U t). Returns a dict of
    per-frame arrays: tail_u_px, tail_v_px, axis_deg, length_px, roundel_u_px,
    roundel_v_px, roundel_diam_px (when ``roundel_diam_m`` is given).
    """
    t = np.asarray(t_s, float)
    k = np.broadcast_to(np.asarray(px_per_m, float), t.shape)
    psi = aircraft_axis_deg
    if psi is None:
        psi = 0.0 if cfg.film.flight_direction == "right" else 180.0
    psi = np.broadcast_to(np.asarray(psi, float), t.shape)
    ru = np.broadcast_to(np.asarray(roundel_uv, float), t.shape + (2,))
    ex, ez = aircraft_axes(psi, cfg.film.flight_direction)
    th = np.radians(theta_deg)
    lhat = cfg.store.length_m * k * np.cos(np.radians(yaw_deg))
    dhat = cfg.store.cg_from_tail_m * lhat / cfg.store.length_m
    rel_x = (np.asarray(x_m) - cfg.flight.airspeed_m_s * t) * k      # x-hat up to the constant offset
    rel_z = np.asarray(z_m) * k
    xt = rel_x - dhat * np.cos(th)
    zt = rel_z - dhat * np.sin(th)
    tail = ru + xt[..., None] * ex + zt[..., None] * ez
    out = dict(tail_u_px=tail[..., 0], tail_v_px=tail[..., 1], axis_deg=np.asarray(theta_deg, float) * np.ones_like(t),
               length_px=lhat, roundel_u_px=ru[..., 0], roundel_v_px=ru[..., 1])
    if roundel_diam_m is not None:
        out["roundel_diam_px"] = roundel_diam_m * k
    return out
