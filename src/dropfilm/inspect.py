"""``dropfilm inspect``: one frame drawn with everything the reader found in it, and what it measured.

A person checks the reader against the pixels here: the roundel's fitted rings, the aircraft's
reference edge, the store's fitted silhouette (the capsule of its pose: tail vertex, axis angle,
length, radius and the caps' semi-axes) with its axis and ends, and every candidate the searches
considered (:mod:`dropfilm.locate.candidates`: accepted green, turned down red, the best turned down
of each kind orange), each labelled with its score. Insets zoomed 2-4x (pixels as blocks) show the
roundel and the store's two ends, where the fit is read against the pixels. The reader tracks from
frame to frame, so the frames before the one inspected are measured first, in order, by one
:class:`~dropfilm.locate.track.FilmReader`, as ``extract`` measures them
(:func:`dropfilm.extract.iter_measured`).

The same drawing and text serve ``extract``'s failure summary (:func:`unfit_report`): under
:data:`dropfilm.extract.USABLE_PERCENT` usable frames, ``inspect.png`` and ``inspect.txt`` beside the
CSV show the first frame not usable, after the reasons' counts and the best candidates turned down
(kept while measuring by :class:`RejectionWatch`, whose memory does not grow with the film).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dropfilm.errors import InputError, message_line
from dropfilm.extract import MeasuredFrame, film_config, film_frame_size, hint_for_film, iter_measured
from dropfilm.frames import MAX_PIXELS, full_scale, list_frames
from dropfilm.locate.track import FilmReader
from dropfilm.progress import ProgressBar
from dropfilm.trajectory import atomic_write_bytes, atomic_write_text, check_output_dir

log = logging.getLogger(__name__)

INSPECT_IMAGE = "inspect.png"
INSPECT_TEXT = "inspect.txt"
KINDS = ("roundel", "store")       # the candidates' kinds, always listed in the failure summary

# colours (BGR)
ROUNDEL_COLOUR = (0, 255, 255)     # yellow: the roundel's fitted rings and centre
EDGE_COLOUR = (255, 160, 0)        # blue: the aircraft's reference edge
STORE_COLOUR = (255, 0, 255)       # magenta: the store's fitted silhouette, axis, ends and c.g.
ACCEPTED_COLOUR = (0, 220, 0)      # green: the candidate measured
REJECTED_COLOUR = (0, 0, 255)      # red: a candidate turned down
BEST_REJECTED_COLOUR = (0, 150, 255)   # orange: the best candidate turned down of its kind
HINT_COLOUR = (255, 255, 0)        # cyan: a person's hint (on its frame)
TEXT_COLOUR = (235, 235, 235)
PANEL_COLOUR = (32, 32, 32)
OUTSIDE_COLOUR = 56                # an inset's area beyond the frame's edge

MAIN_MIN_WIDTH = 1200   # a narrower frame is drawn enlarged (whole times) so that its lines and labels read
INSET_PX = 320          # an inset's target size on the image, px; its zoom is 2-4x
INSET_MAX_HALF = 120    # an inset shows at most this many frame px either side of its centre
SHIFT = 4               # OpenCV's fixed-point bits for sub-pixel drawing
ONE = 1 << SHIFT
FONT = cv2.FONT_HERSHEY_SIMPLEX
LINE_H = 18             # the legend's line height, px


# ------------------------------------------------------------------ measuring up to a frame
class RejectionWatch:
    """Watches a film being measured (``measure_frames(on_frame=...)``): the best rejected candidate
    of each kind (with its frame) and the first frame the reader turned down (the frame's pixels and
    detections, for the drawing). One frame's pixels at most: the memory does not grow with the film."""

    def __init__(self) -> None:
        self.best: dict[str, tuple[int, object]] = {}    # kind -> (frame, Candidate)
        self.first: MeasuredFrame | None = None

    def __call__(self, mf: MeasuredFrame) -> None:
        if mf.result is not None:
            for c in mf.result.candidates:
                if c.accepted or not math.isfinite(c.score):
                    continue
                have = self.best.get(c.kind)
                if have is None or c.score > have[1].score:
                    self.best[c.kind] = (mf.frame, c)
        if self.first is None and mf.measurement.reason and mf.image is not None:
            self.first = mf


def measure_until(film_dir: str | Path, cfg, frame: int, *, template: np.ndarray | None = None,
                  template_from_first_frame: bool = False, store_colour: str = "auto",
                  max_pixels: int = MAX_PIXELS, progress: bool = False) -> tuple[MeasuredFrame, int]:
    """Measure the film's frames in order up to ``frame`` with one reader, as ``extract`` does: that
    frame's :class:`~dropfilm.extract.MeasuredFrame` and the number of frames measured before it.
    :class:`InputError` when ``frame`` is not one of the film's."""
    files = list_frames(film_dir)
    numbers = [f.frame for f in files]
    if frame not in numbers:
        raise InputError(f"--frame {frame}: no such frame in {film_dir} (its frames are "
                         f"{numbers[0]}-{numbers[-1]}, {len(numbers)} files)")
    upto = numbers.index(frame) + 1
    reader = FilmReader(cfg, template=template, template_from_first_frame=template_from_first_frame)
    last = None
    # (the film's frame size from every file's header, as extract takes it: the odd-size check is the same)
    with ProgressBar(total=upto, label=Path(film_dir).name, enabled=progress) as bar:
        for mf in iter_measured(files[:upto], reader, size=film_frame_size(files), max_pixels=max_pixels,
                                keep_colour=store_colour != "luma"):
            last = mf
            bar.update()
    return last, upto - 1


# ------------------------------------------------------------------ drawing
@dataclass(frozen=True)
class _View:
    """A window of the frame (u0, v0, w, h in frame px) drawn at a whole ``zoom``: frame pixel (i, j),
    centred on (u, v) = (i, j), covers canvas pixels [i z, (i + 1) z)."""

    u0: int
    v0: int
    w: int
    h: int
    zoom: int

    def xy(self, u: float, v: float) -> tuple[int, int]:
        """Canvas point (fixed point, SHIFT bits) of frame point (u, v)."""
        z = self.zoom
        return (int(round(((u - self.u0 + 0.5) * z - 0.5) * ONE)), int(round(((v - self.v0 + 0.5) * z - 0.5) * ONE)))

    def px(self, u: float, v: float) -> tuple[int, int]:
        """Canvas pixel (integers) of frame point (u, v), for text."""
        x, y = self.xy(u, v)
        return x >> SHIFT, y >> SHIFT

    def render(self, bgr: np.ndarray) -> np.ndarray:
        """The window's pixels enlarged as blocks (nearest), grey beyond the frame's edges."""
        H, W = bgr.shape[:2]
        out = np.full((self.h, self.w, 3), OUTSIDE_COLOUR, np.uint8)
        a0, b0 = max(self.u0, 0), max(self.v0, 0)
        a1, b1 = min(self.u0 + self.w, W), min(self.v0 + self.h, H)
        if a1 > a0 and b1 > b0:
            out[b0 - self.v0:b1 - self.v0, a0 - self.u0:a1 - self.u0] = bgr[b0:b1, a0:a1]
        if self.zoom == 1:
            return out
        return cv2.resize(out, (self.w * self.zoom, self.h * self.zoom), interpolation=cv2.INTER_NEAREST)


def _finite(*xs) -> bool:
    return all(x is not None and math.isfinite(float(x)) for x in xs)


def frame_bgr(mf: MeasuredFrame) -> np.ndarray:
    """The frame as 8-bit BGR: the decoded colour frame where it was kept, else the grey."""
    if mf.colour is not None:
        c = mf.colour[..., :3].astype(np.float32) * np.float32(255.0 / full_scale(mf.colour.dtype))
        return np.clip(c + 0.5, 0, 255).astype(np.uint8)
    g = np.clip(mf.image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)


def capsule_points(pose, n: int = 160) -> np.ndarray:
    """The store's silhouette as a closed outline (frame px, (2n, 2)): the cylinder of ``pose.radius``
    from the tail vertex to the nose vertex, each cap an ellipse of semi-axis ``tail_a`` / ``nose_a``
    along the axis and the radius across (the shape :func:`dropfilm.locate.store.capsule_outline` draws)."""
    L, R = float(pose.length), float(pose.radius)
    at = min(max(float(pose.tail_a), 0.0), L / 2) if _finite(pose.tail_a) else 0.0
    an = min(max(float(pose.nose_a), 0.0), L / 2) if _finite(pose.nose_a) else 0.0
    s = np.linspace(0.0, L, n)
    hw = np.full_like(s, R)
    if at > 0:
        m = s < at
        hw[m] = R * np.sqrt(np.clip(1 - ((at - s[m]) / at) ** 2, 0, 1))
    if an > 0:
        m = s > L - an
        hw[m] = R * np.sqrt(np.clip(1 - ((s[m] - (L - an)) / an) ** 2, 0, 1))
    e = pose.e
    nv = np.array([-e[1], e[0]])
    tail = np.array([pose.tail_u, pose.tail_v])
    top = tail + s[:, None] * e + hw[:, None] * nv
    bottom = tail + s[:, None] * e - hw[:, None] * nv
    return np.vstack([top, bottom[::-1]])


def _poly(img, view: _View, pts, colour, closed: bool = True) -> None:
    pts = np.asarray(pts, float)
    if not np.all(np.isfinite(pts)):
        return
    q = np.array([view.xy(u, v) for u, v in pts], np.int32)
    cv2.polylines(img, [q], closed, colour, 1, cv2.LINE_AA, SHIFT)


def _line(img, view: _View, a, b, colour) -> None:
    if _finite(a[0], a[1], b[0], b[1]):
        cv2.line(img, view.xy(*a), view.xy(*b), colour, 1, cv2.LINE_AA, SHIFT)


def _circle(img, view: _View, c, radius_px: float, colour) -> None:
    """A circle of ``radius_px`` frame px about frame point ``c``."""
    if _finite(c[0], c[1], radius_px) and radius_px > 0:
        cv2.circle(img, view.xy(*c), int(round(radius_px * view.zoom * ONE)), colour, 1, cv2.LINE_AA, SHIFT)


def _cross(img, view: _View, c, size: int, colour) -> None:
    """A cross ``size`` canvas px across at frame point ``c``."""
    if not _finite(c[0], c[1]):
        return
    x, y = view.xy(*c)
    d = size * ONE // 2
    cv2.line(img, (x - d, y - d), (x + d, y + d), colour, 1, cv2.LINE_AA, SHIFT)
    cv2.line(img, (x - d, y + d), (x + d, y - d), colour, 1, cv2.LINE_AA, SHIFT)


def _text(img, xy, text: str, colour, scale: float = 0.45) -> None:
    """Text with a dark outline, readable on sky and on aircraft alike."""
    x, y = int(xy[0]), int(xy[1])
    cv2.putText(img, text, (x, y), FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), FONT, scale, colour, 1, cv2.LINE_AA)


def _candidate_colour(c, best: set) -> tuple:
    if c.accepted:
        return ACCEPTED_COLOUR
    return BEST_REJECTED_COLOUR if id(c) in best else REJECTED_COLOUR


def _best_rejected_ids(candidates) -> set:
    """The ids of the best rejected candidate of each kind in one frame (drawn orange)."""
    best: dict = {}
    for c in candidates:
        if not c.accepted and math.isfinite(c.score) and (c.kind not in best or c.score > best[c.kind].score):
            best[c.kind] = c
    return {id(c) for c in best.values()}


def _draw_candidate(img, view: _View, c, colour, label: bool) -> None:
    if c.kind == "store":
        tail, nose = (c.u, c.v), c.nose
        if _finite(c.radius_px) and c.radius_px > 0 and _finite(c.phi_deg):
            p = math.radians(c.phi_deg)
            n = np.array([-math.sin(p), math.cos(p)]) * c.radius_px
            t, s = np.array(tail), np.array(nose)
            _poly(img, view, [t + n, s + n, s - n, t - n], colour)
        _line(img, view, tail, nose, colour)
        _circle(img, view, tail, 2.5, colour)           # (the tail end: a small ring)
        at = tail
    else:
        _circle(img, view, (c.u, c.v), c.size_px / 2.0, colour)
        _cross(img, view, (c.u, c.v), 6, colour)
        at = (c.u + c.size_px / 2.0, c.v) if _finite(c.size_px) else (c.u, c.v)
    if label and _finite(at[0], at[1]):
        x, y = view.px(*at)
        _text(img, (x + 4, y - 4), f"{c.score:.3g}", colour)


def _draw_found(img, view: _View, mf: MeasuredFrame, cfg, label: bool) -> None:
    """Everything the reader found in the frame, and the hint on its own frame, onto a view."""
    res = mf.result
    if res is not None:
        best = _best_rejected_ids(res.candidates)
        for c in sorted(res.candidates, key=lambda c: c.accepted):     # (the accepted drawn last, on top)
            _draw_candidate(img, view, c, _candidate_colour(c, best), label)
        r = res.roundel
        if r is not None:
            for rad in r.radii:
                _circle(img, view, (r.u, r.v), rad, ROUNDEL_COLOUR)
            _cross(img, view, (r.u, r.v), 8, ROUNDEL_COLOUR)
        e = res.edge
        if e is not None:
            u0, u1 = e.u_span
            _line(img, view, (u0, float(e.v_at(u0))), (u1, float(e.v_at(u1))), EDGE_COLOUR)
        if res.store is not None:
            p = res.store.pose
            _poly(img, view, capsule_points(p), STORE_COLOUR)
            t, n = p.point(0.0), p.point(p.length)
            _line(img, view, t, n, STORE_COLOUR)
            h = 3.0 if view.zoom <= 2 else 1.5                          # the ends' marks, frame px
            _poly(img, view, [t + (-h, -h), t + (h, -h), t + (h, h), t + (-h, h)], STORE_COLOUR)   # tail: square
            _circle(img, view, n, h, STORE_COLOUR)                                                # nose: circle
            if cfg is not None:
                _cross(img, view, p.point(cfg.store.cg_from_tail_m / cfg.store.length_m * p.length), 8, STORE_COLOUR)
    h = cfg.hint if cfg is not None else None
    if h is not None and h.frame == mf.frame:
        for pt, name in ((h.tail_px, "tail"), (h.nose_px, "nose"), (h.roundel_px, "roundel")):
            if pt is not None:
                _cross(img, view, pt, 12, HINT_COLOUR)
                if label:
                    x, y = view.px(*pt)
                    _text(img, (x + 7, y + 14), f"hint {name}", HINT_COLOUR)


def _inset_targets(mf: MeasuredFrame, cfg) -> list[tuple[str, tuple[float, float], float]]:
    """What the insets show: (title, centre, half-size in frame px): the roundel, the store's tail and
    nose; where the reader found none, its best candidate there, else the hint's point on its frame."""
    res = mf.result
    out = []
    cands = list(res.candidates) if res is not None else []

    def pick(kind):
        of = [c for c in cands if c.kind == kind and _finite(c.u, c.v)]
        acc = [c for c in of if c.accepted]
        return (acc or sorted(of, key=lambda c: -c.score if math.isfinite(c.score) else math.inf))[:1]

    hint = cfg.hint if cfg is not None and cfg.hint is not None and cfg.hint.frame == mf.frame else None
    if res is not None and res.roundel is not None:
        r = res.roundel
        out.append(("roundel", (r.u, r.v), 0.65 * r.diameter + 4))
    elif pick("roundel"):
        c = pick("roundel")[0]
        out.append(("roundel candidate", (c.u, c.v), 0.65 * c.size_px + 4 if _finite(c.size_px) else 24))
    elif hint is not None and hint.roundel_px is not None:
        out.append(("hint roundel", hint.roundel_px, 24))
    if res is not None and res.store is not None:
        p = res.store.pose
        half = max(2.5 * p.radius, 0.1 * p.length, 10.0)        # (the cap, and a little of the cylinder)
        out += [("store tail", tuple(p.point(0.0)), half), ("store nose", tuple(p.point(p.length)), half)]
    elif pick("store"):
        c = pick("store")[0]
        half = max(2.5 * c.radius_px if _finite(c.radius_px) else 0.0, 0.1 * c.size_px if _finite(c.size_px) else 0.0,
                   10.0)
        out += [("candidate tail", (c.u, c.v), half), ("candidate nose", c.nose, half)]
    elif hint is not None:
        out += [("hint tail", hint.tail_px, 16.0), ("hint nose", hint.nose_px, 16.0)]
    return [(t, c, min(h, INSET_MAX_HALF)) for t, c, h in out if _finite(c[0], c[1], h)]


def _legend_lines(mf: MeasuredFrame, cfg, film: str, final_reason: str | None) -> list[tuple[str, tuple | None]]:
    """The legend: (text, swatch colour or None) per line."""
    m = mf.measurement
    reason = m.reason if final_reason is None else final_reason
    verdict = "usable" if not reason else f"not usable: {reason}"
    if final_reason is not None and m.reason != final_reason:
        verdict += f" (in the trajectory; the reader: {m.reason or 'measured'})"
    res = mf.result
    cands = res.candidates if res is not None else ()
    counts = Counter(c.kind for c in cands)
    lines: list[tuple[str, tuple | None]] = [(f"{film}  frame {mf.frame} ({mf.file})", None), (verdict, None)]
    lines += [("roundel: fitted rings, centre", ROUNDEL_COLOUR), ("aircraft reference edge", EDGE_COLOUR),
              ("store: fitted silhouette, axis, tail (square), nose (circle), c.g. (x)", STORE_COLOUR),
              ("accepted candidate (label: its score)", ACCEPTED_COLOUR),
              ("best rejected candidate of its kind", BEST_REJECTED_COLOUR), ("other rejected candidates", REJECTED_COLOUR)]
    if cfg is not None and cfg.hint is not None:
        lines.append((f"hint (frame {cfg.hint.frame})" + ("" if cfg.hint.frame == mf.frame else ": not this frame"),
                      HINT_COLOUR))
    lines.append(("candidates: " + (", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
                                     if counts else "none recorded by the reader"), None))
    if res is None:
        lines.append((f"not measured by the reader ({m.reason})", None))
    else:
        if res.roundel is None:
            lines.append(("roundel: not found", None))
        if res.edge is None:
            lines.append(("aircraft edge: not found", None))
        if res.store is None:
            lines.append(("store: not found", None))
    if _finite(m.tail_u_px, m.tail_v_px):
        lines.append((f"tail ({m.tail_u_px:.2f}, {m.tail_v_px:.2f}) px, axis {m.axis_deg:.3f} deg, "
                      f"length {m.length_px:.2f} px", None))
    return lines


def _panel(lines: list[tuple[str, tuple | None]]) -> np.ndarray:
    width = 24 + max(cv2.getTextSize(t, FONT, 0.45, 1)[0][0] for t, _ in lines) + 12
    img = np.full((LINE_H * len(lines) + 12, max(width, 200), 3), PANEL_COLOUR, np.uint8)
    for i, (t, colour) in enumerate(lines):
        y = 6 + LINE_H * (i + 1) - 4
        if colour is not None:
            cv2.rectangle(img, (8, y - 10), (18, y), colour, -1)
        cv2.putText(img, t, (24, y), FONT, 0.45, TEXT_COLOUR, 1, cv2.LINE_AA)
    return img


def draw_inspection(mf: MeasuredFrame, cfg=None, *, film: str = "", final_reason: str | None = None) -> np.ndarray:
    """The inspection image (8-bit BGR): the frame with everything the reader found drawn (enlarged
    whole times up to about MAIN_MIN_WIDTH px wide), below it the zoomed insets (the roundel, the store's
    tail and nose: 2-4x, pixels as blocks) and the legend. ``final_reason``: the frame's reason in the
    trajectory (after the film's refit and the length gate), when it differs from the reader's."""
    if mf.image is None:
        raise ValueError(f"frame {mf.frame} was not decoded: nothing to draw")
    bgr = frame_bgr(mf)
    H, W = bgr.shape[:2]
    zoom = max(1, int(round(MAIN_MIN_WIDTH / W)))
    main_view = _View(0, 0, W, H, zoom)
    main = main_view.render(bgr)
    _draw_found(main, main_view, mf, cfg, label=True)
    insets = []
    for title, (cu, cv), half in _inset_targets(mf, cfg):
        half_i = int(math.ceil(half))
        z = int(np.clip(round(INSET_PX / (2 * half_i + 1)), 2, 4))
        view = _View(int(round(cu)) - half_i, int(round(cv)) - half_i, 2 * half_i + 1, 2 * half_i + 1, z)
        img = view.render(bgr)
        _draw_found(img, view, mf, cfg, label=False)
        titled = np.full((img.shape[0] + LINE_H + 4, img.shape[1], 3), PANEL_COLOUR, np.uint8)
        titled[LINE_H + 4:] = img
        cv2.putText(titled, f"{title} {z}x", (4, LINE_H - 2), FONT, 0.45, TEXT_COLOUR, 1, cv2.LINE_AA)
        insets.append(titled)
        # where the inset is, on the whole frame
        a, b = main_view.px(view.u0 - 0.5, view.v0 - 0.5), main_view.px(view.u0 + view.w - 0.5, view.v0 + view.h - 0.5)
        cv2.rectangle(main, a, b, (200, 200, 200), 1)
        _text(main, (a[0] + 2, b[1] + 14), title, (200, 200, 200), 0.4)
    legend = _panel(_legend_lines(mf, cfg, film, final_reason))
    gap = 8
    strip = [*insets, legend]
    strip_w = sum(p.shape[1] for p in strip) + gap * (len(strip) + 1)
    strip_h = max(p.shape[0] for p in strip) + 2 * gap
    canvas = np.full((main.shape[0] + strip_h, max(main.shape[1], strip_w), 3), PANEL_COLOUR, np.uint8)
    canvas[:main.shape[0], :main.shape[1]] = main
    x = gap
    for p in strip:
        canvas[main.shape[0] + gap:main.shape[0] + gap + p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    return canvas


# ------------------------------------------------------------------ text
def _f(v, digits: int = 2, unit: str = "") -> str:
    return f"{float(v):.{digits}f}{unit}" if _finite(v) else "n/a"


def _g(v, digits: int = 3) -> str:
    return f"{float(v):.{digits}g}" if _finite(v) else "n/a"


def hint_text(hint) -> str:
    """A hint in the command line's words."""
    words = [f"tail={hint.tail_px[0]:g},{hint.tail_px[1]:g}", f"nose={hint.nose_px[0]:g},{hint.nose_px[1]:g}"]
    if hint.roundel_px is not None:
        words.append(f"roundel={hint.roundel_px[0]:g},{hint.roundel_px[1]:g}")
    return " ".join(words + [f"frame={hint.frame}"])


def inspection_text(mf: MeasuredFrame, cfg=None, *, film: str = "", n_before: int = 0,
                    final_reason: str | None = None) -> str:
    """What the reader found and measured in the frame, in words: the fits, every candidate
    (:meth:`~dropfilm.locate.candidates.Candidate.describe`), the measurement with its sigmas."""
    size = f", {mf.image.shape[1]} x {mf.image.shape[0]} px" if mf.image is not None else ""
    lines = [f"film {film}: frame {mf.frame} ({mf.file}){size}; "
             + (f"the {n_before} frame(s) before it measured first, in order (the reader tracks)" if n_before
                else "the film's first frame on disk, searched afresh")]
    if cfg is not None and cfg.hint is not None:
        lines.append(f"hint: {hint_text(cfg.hint)}" + ("" if cfg.hint.frame == mf.frame else " (another frame)"))
    res = mf.result
    lines.append("found:")
    if res is None:
        lines.append(f"  nothing: the reader did not measure this frame ({mf.measurement.reason})")
    else:
        r = res.roundel
        if r is not None:
            lines.append(f"  roundel: centre ({_f(r.u)}, {_f(r.v)}) px (sigma {_g(r.sigma)} px), diameter "
                         f"{_f(r.diameter)} px (sigma {_g(r.sigma_diameter)}), ring radii "
                         + ", ".join(_f(x, 1) for x in r.radii) + f" px, quality {_g(r.quality)}, blur {_g(r.blur)} px")
        else:
            lines.append("  roundel: not found")
        e = res.edge
        if e is not None:
            lines.append(f"  aircraft edge: v = {_f(e.v_mid)} + {_g(e.slope, 4)} (u - {_f(e.u_mid, 1)}) px, angle "
                         f"{_f(e.angle_deg, 3)} deg (sigma {_g(e.sigma_angle_deg)}), over u {_f(e.u_span[0], 0)}-"
                         f"{_f(e.u_span[1], 0)} px, {e.n_points} points, quality {_g(e.quality)}")
        else:
            lines.append("  aircraft edge: not found")
        s = res.store
        if s is not None:
            p = s.pose
            nose = p.point(p.length)
            lines.append(f"  store: tail ({_f(p.tail_u)}, {_f(p.tail_v)}) px, nose ({_f(nose[0])}, {_f(nose[1])}) px, "
                         f"axis {_f(p.phi_deg, 3)} deg in the image, length {_f(p.length)} px, radius {_f(p.radius)} px, "
                         f"caps {_f(p.tail_a, 1)} / {_f(p.nose_a, 1)} px (tail / nose), quality {_g(s.quality)}, "
                         f"snr {_g(s.snr)}, {s.n_edge_points} edge points")
        else:
            lines.append("  store: not found")
    cands = list(res.candidates) if res is not None else []
    if cands:
        lines.append(f"candidates ({len(cands)}):")
        order = sorted(cands, key=lambda c: (c.kind, not c.accepted, -c.score if math.isfinite(c.score) else math.inf))
        lines += [f"  {c.describe()}" for c in order]
    else:
        lines.append("candidates: none recorded by the reader's searches")
    m = mf.measurement
    lines.append("measurement (this frame as the reader measured it; extract then refits every frame's caps "
                 "with the whole film's shape and applies the length gate):")
    lines.append("  usable: yes" if not m.reason else f"  usable: no ({m.reason})")
    if _finite(m.roundel_u_px):
        lines.append(f"  roundel ({_f(m.roundel_u_px)}, {_f(m.roundel_v_px)}) px, diameter {_f(m.roundel_diam_px)} px; "
                     f"aircraft axis {_f(m.aircraft_axis_deg, 3)} deg in the image")
    if _finite(m.tail_u_px):
        lines.append(f"  tail ({_f(m.tail_u_px, 3)}, {_f(m.tail_v_px, 3)}) px, axis {_f(m.axis_deg, 4)} deg "
                     f"(store to aircraft, nose-down positive), length {_f(m.length_px, 3)} px")
        lines.append(f"  sigmas: tail {_g(m.sigma_tail_px)} px (along the axis {_g(m.sigma_tail_along_px)}, across "
                     f"{_g(m.sigma_tail_across_px)}), axis {_g(m.sigma_axis_deg)} deg (aircraft's part "
                     f"{_g(m.sigma_aircraft_axis_deg)}), length {_g(m.sigma_length_px)} px, roundel "
                     f"{_g(m.sigma_roundel_px)} px; quality {_g(m.quality)}")
    if final_reason is not None:
        lines.append("in the trajectory: " + ("usable" if not final_reason else f"not usable ({final_reason})"))
    return "\n".join(lines)


def write_png(path: Path, img: np.ndarray) -> None:
    """Write a PNG atomically (a temporary file, then a rename: :func:`dropfilm.trajectory.atomic_write_bytes`)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: cannot encode the image")
    atomic_write_bytes(path, buf.tobytes())


# ------------------------------------------------------------------ the command
def inspect_command(film: str | Path, out_dir: str | Path, *, frame: int | None = None,
                    hint_items=None, progress: bool = False) -> str:
    """``dropfilm inspect``: measure the film up to ``frame`` (default: its first frame) and write
    ``out_dir/inspect.png`` and ``out_dir/inspect.txt``; returns the text (and where it went).
    Bad input (no such film, a frame not in it, an output folder that is a file) raises
    :class:`InputError` before anything is measured."""
    film, out_dir = Path(film), Path(out_dir)
    if not film.exists():
        raise InputError(f"{film}: no such film folder")
    if not film.is_dir():
        raise InputError(f"{film}: not a folder (a film is a folder with film.toml and frame images)")
    hint = hint_for_film(film, hint_items) if hint_items else None
    cfg = film_config(film, hint)
    numbers = [f.frame for f in list_frames(film)]
    frame = numbers[0] if frame is None else int(frame)
    if frame not in numbers:
        raise InputError(f"--frame {frame}: no such frame in {film} (its frames are {numbers[0]}-{numbers[-1]}, "
                         f"{len(numbers)} files)")
    check_output_dir(out_dir)
    mf, n_before = measure_until(film, cfg, frame, progress=progress)
    name = film.resolve().name
    text = inspection_text(mf, cfg, film=name, n_before=n_before)
    png, txt = out_dir / INSPECT_IMAGE, out_dir / INSPECT_TEXT
    atomic_write_text(txt, text + "\n")
    if mf.image is None:
        return text + f"\nframe {frame} could not be decoded: no image drawn; wrote {txt}"
    write_png(png, draw_inspection(mf, cfg, film=name))
    return text + f"\nwrote {png} and {txt}"


# ------------------------------------------------------------------ extract's failure summary
@dataclass(frozen=True)
class UnfitReport:
    """Why a film's trajectory is unfit for identification (under USABLE_PERCENT usable frames)."""

    film: str
    output: Path                          # the trajectory.csv
    n_frames: int
    n_usable: int
    reasons: tuple                        # ((reason, count), ...), the most frequent first
    best_rejected: tuple                  # ((kind, frame or None, Candidate or None), ...)
    frame: int | None = None              # the frame drawn: the first not usable (that was decoded)
    file: str = ""
    reason: str = ""
    image: Path | None = None             # inspect.png beside the CSV
    text_path: Path | None = None         # inspect.txt beside the CSV
    note: str = ""                        # why there is no drawing, when there is none

    def text(self) -> str:
        from dropfilm.extract import USABLE_PERCENT
        pct = 100.0 * self.n_usable / self.n_frames if self.n_frames else 0.0
        lines = [f"{self.film}: the trajectory in {self.output} is unfit for identification: only {self.n_usable} "
                 f"of {self.n_frames} frames usable ({pct:.0f} %; at least {USABLE_PERCENT} % are needed)",
                 "  not usable: " + ", ".join(f"{r} {n}" for r, n in self.reasons)]
        for kind, frame, c in self.best_rejected:
            lines.append(f"  best rejected {kind} candidate: "
                         + (f"frame {frame}: {c.describe()}" if c is not None else "none recorded by the reader"))
        if self.frame is not None and self.image is not None:
            lines.append(f"  first frame not usable: {self.frame} ({self.file}: {self.reason}); drawn with what the "
                         f"reader found in {self.image}, its candidates and measurement in {self.text_path}")
        elif self.frame is not None:
            lines.append(f"  first frame not usable: {self.frame} ({self.file}: {self.reason}); {self.note}")
        else:
            lines.append(f"  {self.note}")
        f = self.frame if self.frame is not None else "N"
        lines.append(f"  look at a frame: dropfilm inspect {self.film} --frame {f} -o DIR; help the reader: dropfilm "
                     f"extract {self.film} -o {self.output} --hint tail=U,V nose=U,V frame={f} (or a [hint] table in "
                     f"film.toml)")
        return "\n".join(lines)


def unfit_report(film_dir: Path, out_csv: Path, traj, cfg, watch: RejectionWatch, *,
                 reader_options: dict | None = None, draw: bool = True) -> UnfitReport:
    """The failure summary of a film under USABLE_PERCENT usable, with ``inspect.png`` and ``inspect.txt``
    (the summary, then the frame's inspection text) written beside ``out_csv`` for its first frame not
    usable that was decoded. That frame is ``watch.first`` when the reader turned it down; a frame the
    reader measured and the reduction turned down (the length gate) is measured again, with the frames
    before it, as ``inspect`` would. A drawing that cannot be made or written is said, not raised: the
    CSV is already written."""
    opts = dict(reader_options or {})
    reasons = Counter(str(r) for r, u in zip(traj.reason, traj.usable) if not u)
    ordered = tuple(sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])))
    kinds = list(KINDS) + sorted(k for k in watch.best if k not in KINDS)
    best = tuple((k, *watch.best[k]) if k in watch.best else (k, None, None) for k in kinds)
    name = Path(film_dir).name
    common = dict(film=str(film_dir), output=Path(out_csv), n_frames=len(traj),
                  n_usable=int(np.count_nonzero(traj.usable)), reasons=ordered, best_rejected=best)
    target = next((i for i in range(len(traj)) if not traj.usable[i] and str(traj.reason[i]) != "decode-error"), None)
    if target is None:
        return UnfitReport(**common, note="no frame to draw: the frames not usable could not be decoded")
    frame, file, reason = int(traj.frame[target]), str(traj.file[target]), str(traj.reason[target])
    where = dict(frame=frame, file=file, reason=reason)
    if not draw:        # (the CSV went to standard output: no folder to draw into)
        return UnfitReport(**common, **where, note="not drawn: the CSV went to standard output "
                                                   "(dropfilm inspect draws a frame)")
    mf, n_before = None, 0
    if watch.first is not None and watch.first.frame == frame:
        mf = watch.first
        n_before = sum(1 for f in traj.frame if int(f) < frame)
    else:
        try:
            mf, n_before = measure_until(film_dir, cfg, frame, **opts)
        except Exception as exc:  # noqa: BLE001 - the summary is said without the drawing
            return UnfitReport(**common, **where, note=f"not drawn: measuring it again failed ({message_line(exc)})")
    head = UnfitReport(**common, **where, image=Path(out_csv).parent / INSPECT_IMAGE,
                       text_path=Path(out_csv).parent / INSPECT_TEXT)
    try:
        body = inspection_text(mf, cfg, film=name, n_before=n_before, final_reason=reason)
        img = draw_inspection(mf, cfg, film=name, final_reason=reason)
        write_png(head.image, img)          # (the image first: the text says it is there)
        atomic_write_text(head.text_path, head.text() + "\n\n" + body + "\n")
    except Exception as exc:  # noqa: BLE001 - the CSV is written: the summary is said without the drawing
        log.debug("inspect drawing of frame %d failed", frame, exc_info=True)
        return UnfitReport(**common, **where, note=f"not drawn ({message_line(exc)})")
    return head
