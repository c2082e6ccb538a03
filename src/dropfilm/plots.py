"""The run's figures (matplotlib, Agg, PNG), drawn from records, never from refits.

Every function takes plain arrays or records and returns a
:class:`matplotlib.figure.Figure` made without pyplot (no global state, no
display needed); :func:`save_png` writes it atomically. The figures:

- :func:`trajectory_figure`: measured and re-simulated x - U t, z, theta per
  channel (top row) with the residual simulated - measured (bottom row);
- :func:`coefficient_figure`: C_L (seed Fig. 7) or C_M (Fig. 8) against alpha for
  several alpha-dot, with the (alpha, alpha-dot) points the drops visited; each curve is
  solid inside the flown envelope (:class:`Envelope`) and grey, dashed and labelled
  extrapolation outside it;
- :func:`clmax_figure`: C_Lmax and the alpha where it occurs against alpha-dot (Fig. 9),
  over the flown alpha-dot and only where the maximum lies inside the flown envelope;
- :func:`contact_sheet`: thumbnails of the overlay images that show the detections;
- :func:`residuals_figure`: the diagnosis's residuals before and after the selected physics.

alpha in degrees and alpha-dot in rad/s, as in the polynomial models (Eqs. 9, 11).
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from dropfilm.aero import PolynomialAero, cl_max  # noqa: E402
from dropfilm.trajectory import CHANNELS, atomic_write_bytes  # noqa: E402

CHANNEL_LABELS = {"x_m": "x - U t (m)", "z_m": "z (m, down)", "theta_deg": "theta (deg, nose-down)"}
DPI = 100


def _figure(width_in: float, height_in: float, layout: str | None = "constrained") -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> Path:
    """Render ``fig`` to ``path`` (PNG, atomically); returns the path."""
    atomic_write_bytes(path, png_bytes(fig))
    return Path(path)


# ------------------------------------------------------------------ trajectory
def trajectory_figure(drops: Sequence[Mapping]) -> Figure:
    """Measured and re-simulated trajectory per channel, with residuals.

    Parameters
    ----------
    drops : one mapping per film with keys ``name``, ``t_s`` (n,), ``airspeed_m_s``
        (U, to plot x - U t) and, per channel c in x_m, z_m, theta_deg, the arrays
        ``measured[c]`` and ``simulated[c]`` (n,) at the usable frames (x inertial).
    """
    fig = _figure(12.0, 6.0)
    axes = fig.subplots(2, 3, sharex="col", height_ratios=(3, 2))
    for k, drop in enumerate(drops):
        colour = f"C{k % 10}"
        t = np.asarray(drop["t_s"], float)
        shift = {"x_m": drop["airspeed_m_s"] * t, "z_m": 0.0, "theta_deg": 0.0}
        for j, c in enumerate(CHANNELS):
            meas = np.asarray(drop["measured"][c], float) - shift[c]
            sim = np.asarray(drop["simulated"][c], float) - shift[c]
            axes[0, j].plot(t, meas, "o", ms=3.5, color=colour, mfc="none",
                            label=f"{drop['name']} measured")
            axes[0, j].plot(t, sim, "-", color=colour, lw=1.4, label=f"{drop['name']} re-simulated")
            axes[1, j].plot(t, sim - meas, ".-", color=colour, lw=0.8, ms=3)
    for j, c in enumerate(CHANNELS):
        axes[0, j].set_ylabel(CHANNEL_LABELS[c])
        axes[1, j].axhline(0.0, color="0.5", lw=0.8)
        axes[1, j].set_ylabel("re-simulated - measured")
        axes[1, j].set_xlabel("t (s)")
        axes[0, j].grid(alpha=0.3)
        axes[1, j].grid(alpha=0.3)
    axes[0, 1].invert_yaxis()          # z is down: draw the store falling
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Measured trajectory and the re-simulation with the identified model (Eq. 5)")
    return fig


# ------------------------------------------------------------------ C_L, C_M (Figs. 7-9)
EXTRAPOLATION_COLOUR = "0.6"
EXTRAPOLATION_LABEL = "extrapolation (outside the flown envelope)"


class Envelope:
    """The flown (alpha, alpha-dot) envelope: the convex hull of the visited points.

    The identified polynomials are fitted to these points; inside their hull a value of C_L or
    C_M is an interpolation of what was measured, outside it an extrapolation. The hull is taken
    with each axis scaled by its range (degrees and rad/s are not comparable), and a point on
    its boundary (to 1e-9 of the range) is inside. Fewer than three points, or points on one
    line, give the bounding box instead (a hull of no area contains nothing)."""

    def __init__(self, alpha_deg, alpha_dot):
        a = np.asarray(alpha_deg, float).ravel()
        q = np.asarray(alpha_dot, float).ravel()
        ok = np.isfinite(a) & np.isfinite(q)
        self.alpha = a[ok]
        self.alpha_dot = q[ok]
        self.empty = not ok.any()
        self._tri = None
        if self.empty:
            return
        self.alpha_range = (float(self.alpha.min()), float(self.alpha.max()))
        self.alpha_dot_range = (float(self.alpha_dot.min()), float(self.alpha_dot.max()))
        self._scale = np.array([max(np.ptp(self.alpha), 1e-9), max(np.ptp(self.alpha_dot), 1e-9)])
        pts = np.column_stack([self.alpha, self.alpha_dot]) / self._scale
        if len(pts) >= 3:
            from scipy.spatial import Delaunay, QhullError
            try:
                self._tri = Delaunay(pts)
            except QhullError:       # the points on one line: the bounding box
                self._tri = None

    def contains(self, alpha_deg, alpha_dot) -> np.ndarray:
        """True where (alpha, alpha-dot) (broadcast) lies inside the envelope."""
        a, q = np.broadcast_arrays(np.asarray(alpha_deg, float), np.asarray(alpha_dot, float))
        if self.empty:
            return np.zeros(a.shape, bool)
        if self._tri is None:
            (a0, a1), (q0, q1) = self.alpha_range, self.alpha_dot_range
            return (a >= a0) & (a <= a1) & (q >= q0) & (q <= q1)
        pts = np.column_stack([a.ravel(), q.ravel()]) / self._scale
        ok = np.isfinite(pts).all(axis=1)
        inside = np.zeros(len(pts), bool)
        inside[ok] = self._tri.find_simplex(pts[ok], tol=1e-9) >= 0
        return inside.reshape(a.shape)

    def text(self) -> str:
        if self.empty:
            return "no flown points"
        return (f"flown: alpha {self.alpha_range[0]:.1f}..{self.alpha_range[1]:.1f} deg, "
                f"alpha-dot {self.alpha_dot_range[0]:.2f}..{self.alpha_dot_range[1]:.2f} rad/s")


def _runs(mask: np.ndarray) -> list[slice]:
    """The runs of True in a boolean array, as slices."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(int)))
    return [slice(int(b), int(e)) for b, e in zip(d[::2], d[1::2])]


def _extrapolated_segments(x: np.ndarray, y: np.ndarray, inside: np.ndarray) -> list[np.ndarray]:
    """The pieces of the curve (x, y) outside the envelope, each joined to its inside neighbour so
    that the grey and the solid parts of a curve meet."""
    segs = []
    for r in _runs(~inside):
        lo, hi = max(r.start - 1, 0), min(r.stop + 1, len(x))
        seg = np.column_stack([x[lo:hi], y[lo:hi]])
        if len(seg) >= 2:
            segs.append(seg)
    return segs


def alpha_dot_levels(alpha_dot: np.ndarray, n: int = 5) -> np.ndarray:
    """``n`` round alpha-dot values (rad/s) spanning the visited range (always including 0)."""
    ad = np.asarray(alpha_dot, float)
    ad = ad[np.isfinite(ad)]
    lo, hi = (float(ad.min()), float(ad.max())) if ad.size else (-4.0, 4.0)
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if hi - lo < 1e-9:
        lo, hi = -1.0, 1.0
    levels = np.unique(np.round(np.linspace(lo, hi, n), 1))
    if not np.any(np.isclose(levels, 0.0)):
        levels = np.sort(np.append(levels, 0.0))
    return levels


def _alpha_grid(alpha_deg: np.ndarray) -> np.ndarray:
    a = np.asarray(alpha_deg, float)
    a = a[np.isfinite(a)]
    if not a.size:
        return np.linspace(-5.0, 30.0, 241)
    # the visited range and 5 deg either side: a polynomial fit says little beyond its data
    return np.linspace(float(a.min()) - 5.0, float(a.max()) + 5.0, 241)


def coefficient_figure(model: PolynomialAero, kind: str, alpha_deg, alpha_dot, *,
                       levels: Sequence[float] | None = None, title: str = "") -> Figure:
    """C_L (``kind="CL"``, Eq. 9, seed Fig. 7) or C_M (``"CM"``, Eq. 11, Fig. 8) against alpha.

    One curve per alpha-dot level (rad/s) and the visited points (``alpha_deg``,
    ``alpha_dot``: arrays (n,)) coloured by their alpha-dot on the same scale. Each curve is
    one solid line over the part of it inside the flown envelope (:class:`Envelope` of the
    visited points: ``ax.lines[k]`` is level k's, exactly the polynomial there); the parts
    outside are drawn grey and dashed as one collection labelled :data:`EXTRAPOLATION_LABEL`.
    """
    from matplotlib.collections import LineCollection
    if kind not in ("CL", "CM"):
        raise ValueError(f"kind must be 'CL' or 'CM', got {kind!r}")
    a = np.asarray(alpha_deg, float)
    ad = np.asarray(alpha_dot, float)
    levels = alpha_dot_levels(ad) if levels is None else np.asarray(levels, float)
    env = Envelope(a, ad)
    grid = _alpha_grid(a)
    f = model.cl_of if kind == "CL" else model.cm_of
    fig = _figure(7.0, 5.0)
    ax = fig.subplots()
    vmax = max(float(np.max(np.abs(levels))), 1e-9)
    cmap = matplotlib.colormaps["coolwarm"]
    norm = matplotlib.colors.Normalize(-vmax, vmax)
    grey = []
    for lev in levels:
        y = f(grid, lev)
        inside = env.contains(grid, lev)
        ax.plot(grid[inside], y[inside], color=cmap(norm(lev)), lw=3.0, solid_capstyle="round",
                label=f"alpha-dot = {lev:+.1f} rad/s" + ("" if inside.any() else " (not flown)"))
        grey += _extrapolated_segments(grid, y, inside)
    ok = np.isfinite(a) & np.isfinite(ad)
    if ok.any():
        ax.axvspan(float(a[ok].min()), float(a[ok].max()), color="0.94", zorder=0, label="alpha flown")
        sc = ax.scatter(a[ok], f(a[ok], ad[ok]), c=ad[ok], cmap=cmap, norm=norm, s=14,
                        edgecolors="k", linewidths=0.4, zorder=3, label="flown (alpha, alpha-dot)")
        fig.colorbar(sc, ax=ax, label="alpha-dot (rad/s)")
    if grey:
        ax.add_collection(LineCollection(grey, colors=EXTRAPOLATION_COLOUR, linestyles="--", lw=1.0,
                                         zorder=1, label=EXTRAPOLATION_LABEL))
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("alpha (deg)")
    ax.set_ylabel("C_L" if kind == "CL" else "C_M")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.text(0.01, 0.01, env.text() + "; grey dashed: extrapolation", transform=ax.transAxes,
            fontsize=7, color="0.3", va="bottom")
    eq = "Eq. 9, cf. seed Fig. 7" if kind == "CL" else "Eq. 11, cf. seed Fig. 8"
    ax.set_title(title or f"{'C_L' if kind == 'CL' else 'C_M'} against alpha for several alpha-dot ({eq})",
                 fontsize=10)
    return fig


def clmax_curve(model: PolynomialAero, alpha_dots) -> tuple[np.ndarray, np.ndarray]:
    """(alpha at C_Lmax in deg, C_Lmax) for each alpha-dot (rad/s); NaN where C_L has no maximum."""
    out_a, out_c = [], []
    for q in np.asarray(alpha_dots, float):
        try:
            a, c = cl_max(model, float(q))
        except ValueError:
            a, c = math.nan, math.nan
        out_a.append(a)
        out_c.append(c)
    return np.array(out_a), np.array(out_c)


def clmax_figure(model: PolynomialAero, alpha_dot_range: tuple[float, float] = (-6.0, 6.0),
                 envelope: Envelope | None = None) -> Figure:
    """C_Lmax and the alpha at which it occurs against alpha-dot (seed Fig. 9).

    With an ``envelope``, over its alpha-dot range only, and each point shown only where the
    maximum (alpha at C_Lmax, alpha-dot) lies inside it: elsewhere the maximum is the
    polynomial's extrapolation, not something the drops measured. Where no point is inside,
    the axes say so (and where the maximum lies instead)."""
    if envelope is not None and not envelope.empty:
        alpha_dot_range = envelope.alpha_dot_range
    q = np.linspace(alpha_dot_range[0], alpha_dot_range[1], 121)
    a, c = clmax_curve(model, q)
    inside = envelope.contains(a, q) if envelope is not None else np.isfinite(a)
    a_in, c_in = np.where(inside, a, np.nan), np.where(inside, c, np.nan)
    fig = _figure(7.0, 4.5)
    ax = fig.subplots()
    ax.plot(q, c_in, "-", color="C0", lw=1.8, label="C_Lmax")
    ax.set_xlabel("alpha-dot (rad/s)")
    ax.set_ylabel("C_Lmax", color="C0")
    ax2 = ax.twinx()
    ax2.plot(q, a_in, "--", color="C3", lw=1.4, label="alpha at C_Lmax")
    ax2.set_ylabel("alpha at C_Lmax (deg)", color="C3")
    ax.set_xlim(alpha_dot_range)
    ax.grid(alpha=0.3)
    if envelope is not None and not inside.any():
        fin = np.isfinite(a)
        if fin.any():
            why = (f"at every flown alpha-dot the polynomial's maximum lies at alpha {np.nanmin(a):.1f}.."
                   f"{np.nanmax(a):.1f} deg,\noutside the {envelope.text()}")
        else:
            why = f"the identified C_L has no maximum over alpha at any flown alpha-dot\n({envelope.text()})"
        ax.text(0.5, 0.5, f"C_Lmax is not shown: {why}:\nthese drops do not determine C_Lmax",
                transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.25",
                bbox=dict(fc="0.95", ec="0.7"))
        ax.set_yticks([])
        ax2.set_yticks([])
    elif envelope is not None:
        ax.text(0.01, 0.01, f"shown where the maximum lies inside the envelope ({envelope.text()})",
                transform=ax.transAxes, fontsize=7, color="0.3", va="bottom")
    ax.set_title("C_Lmax against alpha-dot (dC_L/dalpha = 0 in Eq. 9; cf. seed Fig. 9)", fontsize=10)
    return fig


# ------------------------------------------------------------------ overlays
def _thumbnail(path: Path, width: int) -> np.ndarray | None:
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    h, w = img.shape[:2]
    scale = width / w
    img = cv2.resize(img, (width, max(1, int(round(h * scale)))), interpolation=cv2.INTER_AREA)
    return img[:, :, ::-1]   # BGR -> RGB


def contact_sheet(paths: Sequence[Path], *, max_images: int = 24, ncols: int = 6,
                  thumb_width_px: int = 240, title: str = "") -> Figure:
    """Thumbnails of overlay images (evenly sampled down to ``max_images``), titled by file name."""
    paths = list(paths)
    if len(paths) > max_images:
        idx = np.unique(np.round(np.linspace(0, len(paths) - 1, max_images)).astype(int))
        paths = [paths[i] for i in idx]
    n = max(len(paths), 1)
    ncols = min(ncols, n)
    nrows = int(math.ceil(n / ncols))
    # a fixed grid (constrained layout would spend half the figure's drawing time placing 24 equal tiles)
    height = 1.7 * nrows + 0.4
    fig = _figure(2.0 * ncols, height, layout=None)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=1.0 - 0.62 / height, wspace=0.06, hspace=0.25)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for ax in axes:
        ax.set_axis_off()
    for ax, p in zip(axes, paths):
        img = _thumbnail(Path(p), thumb_width_px)
        if img is None:
            ax.text(0.5, 0.5, "unreadable", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.imshow(img)
        ax.set_title(Path(p).name, fontsize=7)
    if not paths:
        axes[0].text(0.5, 0.5, "no overlay images", ha="center", va="center", transform=axes[0].transAxes)
    fig.suptitle(title or "Detections drawn on the frames (overlays)")
    return fig


# ------------------------------------------------------------------ diagnosis
def residuals_figure(series: Sequence[Mapping]) -> Figure:
    """Residuals (measured - re-simulated) per channel before and after the diagnosis.

    Parameters
    ----------
    series : one mapping per film with ``name``, ``t_s`` (n,) and ``before`` and
        ``after``: mappings channel -> residual array (n,) (m, m, deg).
    """
    fig = _figure(12.0, 3.8)
    axes = fig.subplots(1, 3, sharex=True)
    for k, s in enumerate(series):
        t = np.asarray(s["t_s"], float)
        for j, c in enumerate(CHANNELS):
            if c in s.get("before", {}):
                axes[j].plot(t, np.asarray(s["before"][c], float), ".-", color=f"C{(2 * k) % 10}", lw=0.8,
                             ms=3, label=f"{s['name']} before (seed model)")
            if c in s.get("after", {}):
                axes[j].plot(t, np.asarray(s["after"][c], float), "-", color=f"C{(2 * k + 1) % 10}", lw=1.6,
                             label=f"{s['name']} after (with the selected physics)")
    for j, c in enumerate(CHANNELS):
        axes[j].axhline(0.0, color="0.5", lw=0.8)
        axes[j].set_title(CHANNEL_LABELS[c], fontsize=9)
        axes[j].set_xlabel("t (s)")
        axes[j].grid(alpha=0.3)
    axes[0].set_ylabel("measured - re-simulated")
    axes[0].legend(fontsize=7)
    fig.suptitle("Diagnosis: residuals before and after the selected physics")
    return fig
