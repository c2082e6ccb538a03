"""``dropfilm extract``: measure every frame of a film folder and write trajectory.csv.

The frames are streamed (decoded ahead in background threads), each is
measured by :class:`dropfilm.locate.track.FilmReader` into a
:class:`~dropfilm.trajectory.FrameMeasurement`, and the film's measurements are
reduced (:func:`dropfilm.reduce.reduce`: seed Eqs. 1-4 and the length gate) and
written (:func:`dropfilm.trajectory.write_trajectory_csv`). A frame that cannot
be decoded becomes a row with reason ``decode-error``; peak memory does not grow
with the number of frames (a few decoded frames at a time). A colour film's frames
are kept in colour beside their grey: the store is read in the colour projection
that best separates it from the sky (:mod:`dropfilm.locate.colour`) when that
beats luma, the roundel's rings in luma and colour together, the aircraft's axis in luma.
"""

from __future__ import annotations

import json
import logging
import struct
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from dropfilm.config import FilmConfig, Hint, hint_from_option, load_config
from dropfilm.errors import InputError, message_line, why_missing
from dropfilm.frames import MAX_PIXELS, image_size, is_colour, iter_frames, list_frames, read_frame, to_gray
from dropfilm.locate.track import FilmReader, FrameResult, draw_overlay
from dropfilm.progress import ProgressBar
from dropfilm.reduce import reduce
from dropfilm.trajectory import FrameMeasurement, Trajectory, atomic_write_text, is_stdout, write_trajectory_csv

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExtractSummary:
    """What ``extract_film`` did: frame counts, the reasons, and the reduced trajectory."""

    film: Path
    output: Path
    n_frames: int
    n_usable: int
    trajectory: Trajectory
    reasons: dict = field(default_factory=dict)
    store_in_colour: bool | None = None    # None: a grey film (or no store found in a colour frame)
    colour_gain: float | None = None       # the colour projection's contrast-to-noise over luma's
    luma_cnr: float | None = None          # luma's edge contrast-to-noise per pixel
    colour_declined: str | None = None     # why luma although colour would gain (locate.colour.colour_declined)
    unfit: object | None = None            # under USABLE_PERCENT usable: what went wrong (inspect.UnfitReport)

    def unfit_text(self) -> str:
        """Under :data:`USABLE_PERCENT` usable: the reasons with their counts, the best rejected candidate of
        each kind, the drawing of the first frame not usable and the plain verdict (lines after
        :meth:`text`); "" for a film fit for identification."""
        return self.unfit.text() if self.unfit is not None else ""

    def text(self) -> str:
        why = ", ".join(f"{k} {v}" for k, v in sorted(self.reasons.items()))
        how = ""
        if self.store_in_colour is not None:
            how = (f"; store read in {'colour' if self.store_in_colour else 'luma'} (edge contrast-to-noise "
                   f"{self.luma_cnr:.0f} per pixel in luma, {self.colour_gain:.1f}x that in colour")
            if not self.store_in_colour and self.colour_declined:
                how += f", but {self.colour_declined}"
            how += ")"
        if self.trajectory.origin is not None:         # the release frame not measured: where x, z start from
            how = f"; {self.trajectory.origin.text()}" + how
        return (f"{self.film}: {self.n_frames} frames, {self.n_usable} usable"
                + (f" (not usable: {why})" if why else "") + how + f" -> {self.output}")



# The QA overlays are JPEG: a person looks at them, and at quality 95 the drawn lines and circles read as
# in a PNG, while a grainy 1600 x 1200 frame encodes in 11 ms (PNG: 96 ms, more than measuring the
# frame) into 0.5 MB (PNG: 2.6 MB).
OVERLAY_JPEG_QUALITY = 95
OVERLAY_GLOB = "overlay_*.jpg"


# Beside the overlays: each frame's fitted geometry (roundel rings, reference edge, store silhouette) as
# the reader found it, so that the report's detection sheet can draw it on the frame's own pixels
# (dropfilm.sheet; the format is in docs/formats.md).
DETECTIONS_NAME = "detections.json"


def detection_record(mf: "MeasuredFrame") -> dict:
    """One frame's fitted geometry for :data:`DETECTIONS_NAME` (frame px; None where not found)."""
    res = mf.result
    rec: dict = {"frame": int(mf.frame), "file": mf.file, "roundel": None, "edge": None, "store": None}
    if res is None:
        return rec
    f = lambda v: float(v) if np.isfinite(v) else None      # noqa: E731 - strict JSON
    if res.roundel is not None:
        r = res.roundel
        rec["roundel"] = {"u": f(r.u), "v": f(r.v), "radii": [f(x) for x in r.radii]}
    if res.edge is not None:
        e = res.edge
        u0, u1 = e.u_span
        rec["edge"] = {"u0": f(u0), "v0": f(e.v_at(u0)), "u1": f(u1), "v1": f(e.v_at(u1))}
    if res.store is not None:
        p = res.store.pose
        rec["store"] = {k: f(getattr(p, k)) for k in ("tail_u", "tail_v", "phi_deg", "length", "radius",
                                                       "tail_a", "nose_a")}
    return rec


def overlay_name(frame: int) -> str:
    """The QA overlay's file name of a frame (``overlay_00012.jpg``)."""
    return f"overlay_{frame:05d}.jpg"


def measure_frame(image: np.ndarray, cfg, *, reader: FilmReader | None = None, frame: int = 1,
                  file: str = "") -> FrameMeasurement:
    """Measure one decoded frame (any dtype, grey or BGR colour) as the film reader would.

    Without ``reader`` the frame is searched from scratch (a first frame); pass the same
    :class:`~dropfilm.locate.track.FilmReader` for consecutive frames to track.
    """
    reader = reader if reader is not None else FilmReader(cfg)
    gray = image if image.dtype == np.float32 and image.ndim == 2 else to_gray(image)
    colour = image if is_colour(image) else None
    return reader.measure(frame, gray, file, colour).measurement


# A frame within this fraction of the film's size in each dimension is measured: scans cropped by hand
# differ by a few pixels, and the reduction is relative to the roundel, so a crop's offset cancels.
FRAME_SIZE_TOLERANCE = 0.05


def film_frame_size(files) -> tuple[int, int] | None:
    """The film's frame size (width, height): the median width and height among the frame files' headers
    (so that a few odd frames, even the first, do not set it), None where no header can be read."""
    ws, hs = [], []
    for f in files:
        try:
            got = image_size(f.path)
        except (OSError, ValueError, struct.error):
            got = None
        if got is not None:
            ws.append(got[0])
            hs.append(got[1])
    return (int(np.median(ws)), int(np.median(hs))) if ws else None


def of_film_size(shape, size: tuple[int, int] | None) -> bool:
    """A decoded frame of ``shape`` is of the film's ``size`` (width, height) within FRAME_SIZE_TOLERANCE."""
    if size is None:
        return True
    w, h = shape[1], shape[0]
    return abs(w - size[0]) <= FRAME_SIZE_TOLERANCE * size[0] and abs(h - size[1]) <= FRAME_SIZE_TOLERANCE * size[1]


@dataclass(frozen=True)
class MeasuredFrame:
    """One frame as :func:`iter_measured` met it: its row, and the reader's detections and the decoded
    pixels where there are any (``result`` None: not measured by the reader, ``reason`` says why;
    ``image`` None: not decoded)."""

    frame: int
    file: str
    measurement: FrameMeasurement
    result: FrameResult | None = None
    image: np.ndarray | None = None       # grey float32 in [0, 1]
    colour: np.ndarray | None = None      # the decoded colour frame (kept for a colour film's store)


def iter_measured(files, reader: FilmReader, *, size: tuple[int, int] | None, max_pixels: int = MAX_PIXELS,
                  keep_colour: bool = True):
    """Decode ``files`` in order and measure each with ``reader`` (which tracks from frame to frame):
    a generator of :class:`MeasuredFrame`, one a file, a few decoded frames alive at a time. A frame
    that cannot be decoded, is not of the film's ``size`` (:func:`of_film_size`) or makes the reader
    raise becomes a row with its reason (``decode-error``, ``frame-size``, ``reader-error``)."""
    for fr in iter_frames(files, max_pixels=max_pixels, convert=to_gray, keep_colour=keep_colour):
        name = fr.path.name
        if fr.image is None:
            log.warning("%s: frame %d not decoded: %s", name, fr.frame, fr.error)
            yield MeasuredFrame(fr.frame, name, FrameMeasurement(frame=fr.frame, file=name, reason="decode-error"))
        elif not of_film_size(fr.image.shape, size):
            # another scan's format (a crop, a thumbnail, a rescan at another resolution): its pixels are
            # not the film's, and tracking across it would carry its false detections into the next frames
            log.warning("%s: frame %d is %dx%d px, the film's frames about %dx%d: not measured", name,
                        fr.frame, fr.image.shape[1], fr.image.shape[0], *size)
            yield MeasuredFrame(fr.frame, name, FrameMeasurement(frame=fr.frame, file=name, reason="frame-size"),
                                image=fr.image, colour=fr.colour)
        else:
            try:
                res = reader.measure(fr.frame, fr.image, name, fr.colour)
            except Exception as exc:  # noqa: BLE001 - a frame no part of the reader foresaw: a row, not a crash
                log.warning("%s: frame %d not measured (%s: %s); the next frame is searched afresh",
                            name, fr.frame, type(exc).__name__, message_line(exc))
                reader.lose_track()
                yield MeasuredFrame(fr.frame, name, FrameMeasurement(frame=fr.frame, file=name, reason="reader-error"),
                                    image=fr.image, colour=fr.colour)
                continue
            yield MeasuredFrame(fr.frame, name, res.measurement, res, fr.image, fr.colour)


# A film may start after the release (the camera started late): the release frame is then before the
# first frame on disk, which is said (a warning), unless the first frame is so long after it that the
# times (t = (frame - release_frame) / frame_rate_hz) could not be a drop's: then it is refused.
MAX_LATE_START_S = 60.0


def check_release_frame(cfg, files, film_dir, *, warn: bool = True) -> None:
    """film.toml's release_frame against the film's frame numbers (``files``: :func:`list_frames`'s):
    :class:`InputError` (one line, naming the key and the frames) after the last frame, or more than
    :data:`MAX_LATE_START_S` before the first; a warning when before the first frame (a film that
    starts late)."""
    if not files:
        return
    first, last = files[0].frame, files[-1].frame
    rf = int(cfg.film.release_frame)
    where = f"{cfg.path or Path(film_dir) / 'film.toml'}: [film] release_frame"
    if rf > last:
        raise InputError(f"{where}: must be within the film's frame numbers {first}-{last}, got {rf} "
                         "(after its last frame)")
    late_s = (first - rf) / float(cfg.film.frame_rate_hz)
    if late_s > MAX_LATE_START_S:
        raise InputError(f"{where}: must be within the film's frame numbers {first}-{last} (or up to "
                         f"{MAX_LATE_START_S:g} s before the first), got {rf}")
    if rf < first and warn:
        log.warning("%s = %d is before the film's first frame (%d): the film starts %d frame(s) after the "
                    "release, and its first frame is at t = %.4g s", where, rf, first, first - rf, late_s)


def measure_frames(film_dir: str | Path, cfg, *, template: np.ndarray | None = None,
                   overlays: Path | None = None, progress: bool = False, max_pixels: int = MAX_PIXELS,
                   template_from_first_frame: bool = False, info: dict | None = None,
                   store_colour: str = "auto", on_frame=None):
    """Measure every frame on disk in frame order: a list of FrameMeasurement (one per file).

    ``info`` (a dict), if given, receives how the store was read (``store_in_colour``,
    ``colour_gain``, ``luma_cnr``, ``colour_declined``: :mod:`dropfilm.locate.colour`).
    ``on_frame``, if given, is called with each :class:`MeasuredFrame` as it is measured (the
    failure summary's watch: :class:`dropfilm.inspect.RejectionWatch`)."""
    files = list_frames(film_dir)
    check_release_frame(cfg, files, film_dir)
    size = film_frame_size(files)
    reader = FilmReader(cfg, template=template, template_from_first_frame=template_from_first_frame)
    keep = store_colour != "luma"
    out: list[FrameMeasurement] = []
    detections: list[dict] = []
    if overlays is not None:
        Path(overlays).mkdir(parents=True, exist_ok=True)
    with ProgressBar(total=len(files), label=Path(film_dir).name, enabled=progress) as bar:
        for mf in iter_measured(files, reader, size=size, max_pixels=max_pixels, keep_colour=keep):
            out.append(mf.measurement)
            if overlays is not None:
                detections.append(detection_record(mf))
            if overlays is not None and mf.result is not None:
                cv2.imwrite(str(Path(overlays) / overlay_name(mf.frame)), draw_overlay(mf.image, mf.result),
                            [cv2.IMWRITE_JPEG_QUALITY, OVERLAY_JPEG_QUALITY])
            if on_frame is not None:
                on_frame(mf)
            bar.update()
    if overlays is not None:
        atomic_write_text(Path(overlays) / DETECTIONS_NAME,
                          json.dumps({"film": Path(film_dir).name, "frames": detections}, allow_nan=False) + "\n")
    if info is not None:
        info.update(store_in_colour=reader.store_in_colour, colour_gain=reader.colour_gain,
                    luma_cnr=reader.luma_cnr, colour_declined=reader.colour_declined)
    return reader.finish(out)


def film_config(film_dir: str | Path, hint: Hint | None = None) -> FilmConfig:
    """The film's configuration as the reader gets it: ``film.toml`` (with its ``[hint]``), the hint
    replaced by ``hint`` when one is given (``extract --hint``)."""
    cfg = load_config(Path(film_dir) / "film.toml")
    return cfg if hint is None else replace(cfg, hint=hint)


def hint_for_film(film_dir: str | Path, items) -> Hint:
    """The ``--hint`` option's ``KEY=VALUE`` words as a :class:`~dropfilm.config.Hint` on the film's frames
    (:func:`dropfilm.config.hint_from_option`): the frame defaults to the film's first frame on disk,
    must be one of the film's, and the points must lie in it. :class:`InputError` (one line) otherwise."""
    files = list_frames(film_dir)
    numbers = [f.frame for f in files]
    hint = hint_from_option(items, default_frame=numbers[0])
    if hint.frame not in numbers:
        raise InputError(f"--hint frame={hint.frame}: no such frame in {film_dir} "
                         f"(its frames are {numbers[0]}-{numbers[-1]}, {len(numbers)} files)")
    path = files[numbers.index(hint.frame)].path
    try:
        wh = image_size(path)
    except (OSError, ValueError, struct.error):
        wh = None                          # (a frame that cannot be read: reported when it is measured)
    if wh is not None:
        for key, pt in (("tail", hint.tail_px), ("nose", hint.nose_px), ("roundel", hint.roundel_px)):
            if pt is not None and not (0.0 <= pt[0] <= wh[0] and 0.0 <= pt[1] <= wh[1]):
                raise InputError(f"--hint {key}={pt[0]:g},{pt[1]:g}: outside frame {hint.frame} ({path.name} is "
                                 f"{wh[0]} x {wh[1]} px; u counts from the left edge, v down from the top)")
    return hint


# A film with fewer of its frames usable than this (per cent) is unfit for identification: the frames
# lost leave gaps the fit bridges on the model alone, and what lost them (a wrong film.toml, a reader that
# latched onto something else) may have misled the frames kept too. Under it, extract_film says why.
USABLE_PERCENT = 90


def fit_for_identification(n_frames: int, n_usable: int) -> bool:
    """At least :data:`USABLE_PERCENT` per cent of the frames usable (in integers: no rounding at the edge)."""
    return 100 * int(n_usable) >= USABLE_PERCENT * int(n_frames)


def extract_film(film_dir: str | Path, out_csv: str | Path, *, overlays: str | Path | None = None,
                 template: str | Path | None = None, progress: bool = False,
                 template_from_first_frame: bool = False, store_colour: str = "auto",
                 hint: Hint | None = None) -> ExtractSummary:
    """Measure a film folder (film.toml + frames) and write trajectory.csv.

    Parameters
    ----------
    film_dir : path
        Folder with ``film.toml`` and one image per frame.
    out_csv : path
        trajectory.csv to write (contract columns, then the extras), atomically.
    overlays : path, optional
        Folder for QA images (one JPEG per frame with the detections drawn: :func:`overlay_name`).
    template : path, optional
        A roundel template image, cropped to the roundel's outer ring.
    template_from_first_frame : bool
        Cut the roundel template from the first frame where the roundel is found (after
        a search with ``template`` or the ring model) and use it for the later searches.
    progress : bool
        Show a progress bar on a terminal.
    store_colour : {"auto", "luma"}
        ``auto``: a colour film's store is read in its colour projection when that beats luma
        (:mod:`dropfilm.locate.colour`); ``luma``: in grey, as a grey film's.
    hint : Hint, optional
        A person's positions of the store (and roundel) on one frame, for the reader; replaces
        film.toml's ``[hint]`` (:func:`film_config`).

    Under :data:`USABLE_PERCENT` usable frames the summary carries what went wrong
    (:meth:`ExtractSummary.unfit_text`) and ``inspect.png`` / ``inspect.txt`` are written beside
    ``out_csv`` (:func:`dropfilm.inspect.unfit_report`), after the CSV.
    """
    if store_colour not in ("auto", "luma"):
        raise ValueError(f"store_colour must be 'auto' or 'luma', not {store_colour!r}")
    film_dir = Path(film_dir)
    if not film_dir.exists():        # (not as "film.toml not found": the folder itself is at fault)
        raise InputError(f"{film_dir}: {why_missing(film_dir, 'film folder')}")
    cfg = film_config(film_dir, hint)
    tmpl = None
    if template is not None:
        try:
            tmpl = to_gray(read_frame(template))
        except (ValueError, OSError) as exc:
            raise InputError(f"{template}: cannot read the roundel template ({exc})") from None
    info: dict = {}
    from dropfilm.inspect import RejectionWatch, unfit_report   # (inspect measures with this module's loop)
    watch = RejectionWatch()     # the best rejected candidates and the first frame turned down, while measuring
    ms = measure_frames(film_dir, cfg, template=tmpl, overlays=Path(overlays) if overlays else None,
                        progress=progress, template_from_first_frame=template_from_first_frame, info=info,
                        store_colour=store_colour, on_frame=watch)
    traj = reduce(ms, cfg, name=film_dir.name)
    write_trajectory_csv(out_csv, traj)
    reasons = Counter(str(r) for r, u in zip(traj.reason, traj.usable) if not u)
    n_usable = int(np.count_nonzero(traj.usable))
    unfit = None
    if not fit_for_identification(len(traj), n_usable):
        unfit = unfit_report(film_dir, Path(out_csv), traj, cfg, watch,
                             reader_options=dict(template=tmpl, template_from_first_frame=template_from_first_frame,
                                                 store_colour=store_colour),
                             draw=not is_stdout(out_csv))
    return ExtractSummary(film=film_dir, output=Path(out_csv), n_frames=len(traj),
                          n_usable=n_usable, trajectory=traj, reasons=dict(reasons), unfit=unfit,
                          **info)
