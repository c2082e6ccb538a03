"""The aircraft axis: the fuselage's long straight reference edge, by a robust line fit.

Search (first frame, or recovery): on a reduced frame, the signed vertical
gradient is summed along lines at angles within +-``max_roll_deg`` of the image
rows (a small Radon transform); the fuselage edge is the line with the largest
consistent gradient sum, i.e. the longest straight edge, which the store's
shorter edges and the panel lines cannot match.

Refinement: erf-step fits of every ``step``-th column's raw pixels across the
predicted edge give subpixel edge points; a Huber M-estimator line fit (with
hard rejection where the store, the pylon or a scratch interrupts the edge)
gives the edge's image angle and its standard error.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dropfilm.locate.edges import column_profiles, fit_erf_edges, median, robust_line


@dataclass(frozen=True)
class EdgeLine:
    """The reference edge: v = v_mid + slope (u - u_mid) in frame pixels."""

    u_mid: float
    v_mid: float
    slope: float
    sigma_angle_deg: float
    sign: float          # sign of the contrast along +v (below minus above)
    n_points: int
    u_span: tuple[float, float]
    quality: float
    blur: float = 1.0
    half: int = 6        # half-width (px) of the profiles that fitted: a thin painted stripe needs a small one

    @property
    def angle_deg(self) -> float:
        """Image angle of the edge direction +u (from +u toward +v), degrees."""
        return float(np.degrees(np.arctan(self.slope)))

    def v_at(self, u):
        return self.v_mid + self.slope * (np.asarray(u, float) - self.u_mid)


@dataclass(frozen=True)
class EdgeFailure:
    reason: str

    def __bool__(self) -> bool:
        return False


def search_reference_edge(gray: np.ndarray, *, max_roll_deg: float = 6.0, factor: int = 4,
                          exclude: tuple[float, float, float] | None = None):
    """Candidate reference edge (v at the centre column, slope) in frame pixels, or EdgeFailure.

    ``exclude`` = (u, v, radius): a disc (the roundel) whose gradients are ignored.
    """
    H, W = gray.shape
    small = cv2.resize(gray, (W // factor, H // factor), interpolation=cv2.INTER_AREA)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
    if exclude is not None:
        cu, cv_, r = (x / factor for x in exclude)
        cv2.circle(gy, (int(round(cu)), int(round(cv_))), int(np.ceil(r * 1.2 + 2)), 0.0, -1)
    h, w = gy.shape
    best = (0.0, 0.0, 0.0)
    centre = (w / 2.0 - 0.5, h / 2.0 - 0.5)
    for a in np.arange(-max_roll_deg, max_roll_deg + 1e-9, 0.25):
        M = cv2.getRotationMatrix2D(centre, float(a), 1.0)   # rotates the image by -a in (u, v) sense
        rot = cv2.warpAffine(gy, M, (w, h), flags=cv2.INTER_LINEAR, borderValue=0.0)
        prof = rot.sum(axis=1)
        i = int(np.argmax(np.abs(prof)))
        if abs(prof[i]) > best[0]:
            best = (abs(float(prof[i])), float(i), float(a))
    if best[0] == 0.0:
        return EdgeFailure("no-aircraft-edge")
    _, row, a = best
    # the rotated row "row" is the line through the centre's vertical offset (row - centre) at angle -a
    slope = float(np.tan(np.radians(a)))
    v_mid = ((row - centre[1]) / np.cos(np.radians(a)) + centre[1]) * factor + (factor - 1) / 2.0
    return v_mid, slope


def refine_reference_edge(gray: np.ndarray, v_mid: float, slope: float, *, half: int = 6, step: int = 4,
                          u_range: tuple[float, float] | None = None, sign: float | None = None):
    """Subpixel fuselage edge near the line v = v_mid + slope (u - W/2): EdgeLine or EdgeFailure."""
    H, W = gray.shape
    u_mid = W / 2.0 - 0.5
    lo, hi = u_range if u_range is not None else (half, W - 1 - half)
    cols = np.arange(int(np.ceil(lo)), int(hi) + 1, step)
    centre_rows = v_mid + slope * (cols - u_mid)
    prof, first, inside = column_profiles(gray, cols, centre_rows, half)
    if np.count_nonzero(inside) < 10:
        return EdgeFailure("no-aircraft-edge")
    fit = fit_erf_edges(prof[inside], np.arange(2 * half + 1, dtype=float))
    u = cols[inside].astype(float)
    v = first[inside] + fit.x0
    ok = fit.ok
    sgn = np.sign(median(fit.contrast[ok])) if sign is None and np.any(ok) else sign
    ok &= np.sign(fit.contrast) == sgn
    strong = np.abs(fit.contrast) > 0.4 * median(np.abs(fit.contrast[ok])) if np.any(ok) else ok
    ok &= strong
    if np.count_nonzero(ok) < 10:
        return EdgeFailure("no-aircraft-edge")
    line = robust_line(u[ok], v[ok], fit.sigma_x0[ok])
    if line is None or np.count_nonzero(line.inliers) < 10:
        return EdgeFailure("no-aircraft-edge")
    uk = u[ok][line.inliers]
    sig_slope = float(np.sqrt(line.cov[1, 1]))
    q = float(np.count_nonzero(line.inliers)) / max(len(cols), 1)
    return EdgeLine(u_mid=u_mid, v_mid=float(line.at(u_mid)), slope=line.slope,
                    sigma_angle_deg=float(np.degrees(sig_slope / (1 + line.slope**2))), sign=float(sgn),
                    n_points=int(np.count_nonzero(line.inliers)), u_span=(float(uk.min()), float(uk.max())),
                    quality=float(np.clip(q, 0, 1)), blur=float(median(fit.s[ok])), half=int(half))


def locate_reference_edge(gray: np.ndarray, *, exclude=None, max_roll_deg: float = 6.0):
    """Whole-frame search then refinement (first frame or recovery)."""
    found = search_reference_edge(gray, max_roll_deg=max_roll_deg, exclude=exclude)
    if not found:
        return found
    v_mid, slope = found
    # The reference edge may be one side of a painted stripe only a few pixels wide on a
    # small scan: a profile window spanning both sides of the stripe cannot fit one step,
    # so narrower windows are tried in turn.
    for half in (8, 5, 3):
        first = refine_reference_edge(gray, v_mid, slope, half=half)
        if not first:
            continue
        second = refine_reference_edge(gray, first.v_mid, first.slope, sign=first.sign, half=min(half, 6))
        if second:
            return second
    return EdgeFailure("no-aircraft-edge")
