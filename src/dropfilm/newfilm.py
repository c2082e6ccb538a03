"""A user's own film in: ``dropfilm init FILM`` writes a commented film.toml, ``dropfilm check FILM``
validates it.

``init`` lists the folder's frames (:func:`dropfilm.frames.list_frames`: the count, the numbering and
any gaps) and reads the first frame's image size from its header; it writes ``FILM/film.toml`` with
every key of docs/formats.md commented (its unit, its default, where to find it), ``release_frame`` set
to the first frame on disk, and the keys that cannot be guessed from the pixels (the store's size, mass
and inertia, the flight condition, the camera's speed) as placeholders: strings beginning
:data:`dropfilm.config.PLACEHOLDER`, which every command that reads film.toml refuses with one line
naming the key, until a number replaces them. It never replaces a film.toml that is there.

``check`` reads film.toml as ``extract`` does (every key, the release frame against the frames on
disk) and the frames' headers (one size), and says in a few lines what the film is; bad input is one
line, exit status 2.
"""

from __future__ import annotations

import struct
from pathlib import Path

from dropfilm.config import PLACEHOLDER, load_config
from dropfilm.errors import InputError, why_missing
from dropfilm.frames import image_size, list_frames

FILM_TOML = "film.toml"


def _frames_text(files) -> tuple[str, list[int]]:
    """'30 frames, frame_0001.png ... frame_0030.png (numbers 1-30, none missing)' and the missing numbers."""
    numbers = [f.frame for f in files]
    missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers)) if len(numbers) < 10**6 else []
    gap = ("none missing" if not missing else
           f"{len(missing)} missing: {', '.join(map(str, missing[:8]))}" + (", ..." if len(missing) > 8 else ""))
    names = files[0].path.name if len(files) == 1 else f"{files[0].path.name} ... {files[-1].path.name}"
    return f"{len(files)} frame(s), {names} (numbers {numbers[0]}-{numbers[-1]}, {gap})", missing


def _folder(film: Path) -> Path:
    film = Path(film)
    if not film.exists():
        raise InputError(f"{film}: {why_missing(film, 'film folder')}")
    if not film.is_dir():
        raise InputError(f"{film}: not a folder (a film is a folder of frame images)")
    return film


def film_toml_text(film: Path) -> str:
    """The commented film.toml for the frames in ``film`` (:func:`init_command` writes it)."""
    files = list_frames(film)
    frames, _ = _frames_text(files)
    try:
        wh = image_size(files[0].path)
    except (OSError, ValueError, struct.error):
        wh = None
    size = f"{wh[0]} x {wh[1]} px" if wh else "size not readable from the first frame's header"
    first = files[0].frame
    fill = f'"{PLACEHOLDER}"'
    return f"""\
# film.toml for {film.name}, written by dropfilm init. Keys and their checks: docs/formats.md.
# Found here: {frames}; the first frame is {size}.
#
# Every value "{PLACEHOLDER}" below must be replaced by a number before extract, run or check
# accept this file; they cannot be read from the frames. `dropfilm check {film}` validates it.

[store]
# l, the store's length, tail (aftmost point) to nose tip, m. It sets the trajectory's scale.
# From the store's drawing.
length_m = {fill}
# m, the store's mass at release, kg. From the store's weight sheet (with its fuel, if a tank).
mass_kg = {fill}
# d, the c.g.'s distance forward of the tail, m (less than length_m). From the weight sheet.
cg_from_tail_m = {fill}
# I_yy, the pitch moment of inertia about the c.g., kg m^2. From the weight sheet or a swing test.
pitch_inertia_kg_m2 = {fill}
# S, the maximum cross-section (the coefficients' reference area), m^2: pi/4 x diameter^2 from
# the drawing. The reader also takes the store's diameter-to-length ratio from it.
reference_area_m2 = {fill}

[flight]
# U, the aircraft's true airspeed at release, m/s (1-1000; knots x 0.5144). From the flight log.
airspeed_m_s = {fill}
# rho, the air density at the release altitude, kg/m^3 (0.01-2; 1.225 at sea level in the
# standard atmosphere). From the flight log's altitude and temperature.
air_density_kg_m3 = {fill}

[film]
# N, the camera's speed, frames/s (1-100000). From the camera's setting or its timing marks.
frame_rate_hz = {fill}
# The frame at jettison (t = 0), a frame number; it need not be on disk. Set to the first frame
# found ({first}): change it if the release is later in the film, or earlier than its first frame.
release_frame = {first}
# Where the aircraft's nose points in the frames: "right" (the default) or "left". Check a frame.
flight_direction = "right"
# The length gate's half-width on the print, mm (default 0.5): a frame whose store looks longer or
# shorter than that is not used (yaw out of the film plane, or a misread end).
length_tolerance_mm = 0.5
# Scan pixels per mm of the enlarged print (optional: without it the gate is +-0.5 % of the
# store's apparent length). From the scanner's resolution and the print's enlargement.
# print_px_per_mm = 6.3
# The roundel's true outer diameter, m (optional; helps the first search for the store find its
# size). From the aircraft's marking drawing.
# roundel_diameter_m = 0.6
# The marking's ring diameters, m, outer first (optional; checked, not used: the reader measures
# the rings' ratios on the film). From the marking drawing.
# roundel_rings_m = [0.6, 0.4, 0.2]

# Optional: where the store is on one frame, if the automatic search needs help (pixels, u from
# the left edge, v down from the top, as an image viewer shows them). `dropfilm inspect` draws
# what the reader finds on a frame.
# [hint]
# frame = {first}
# tail_px = [u, v]
# nose_px = [u, v]
"""


def init_command(film: Path) -> str:
    """``dropfilm init FILM``: write FILM/film.toml (never over one); returns what was written."""
    film = _folder(film)
    path = film / FILM_TOML
    if path.exists() or path.is_symlink():
        raise InputError(f"{path}: exists; dropfilm init never replaces a film.toml "
                         f"(`dropfilm check {film}` validates it)")
    text = film_toml_text(film)
    try:
        with open(path, "x", encoding="utf-8") as fh:      # "x": not over a file made meanwhile
            fh.write(text)
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})") from None
    n = text.count(f'"{PLACEHOLDER}"')
    frames, _ = _frames_text(list_frames(film))
    return (f"wrote {path}: {frames}; release_frame = {list_frames(film)[0].frame} (the first frame).\n"
            f"Fill in the {n} values marked \"{PLACEHOLDER}\" (the store's length, mass, c.g., inertia and "
            "area; the airspeed and air density; the camera's frame rate), then: dropfilm check " + str(film))


def check_command(film: Path) -> str:
    """``dropfilm check FILM``: film.toml and the frames as extract would take them; a few lines."""
    from dropfilm.extract import check_release_frame, film_frame_size
    film = _folder(film)
    path = film / FILM_TOML
    if not path.exists():
        raise InputError(f"{path}: film.toml not found (`dropfilm init {film}` writes one to fill in)")
    cfg = load_config(path)
    files = list_frames(film)
    check_release_frame(cfg, files, film)
    frames, missing = _frames_text(files)
    size = film_frame_size(files)
    s, fl, fm = cfg.store, cfg.flight, cfg.film
    lines = [f"{path}: valid",
             f"  frames: {frames}" + (f", {size[0]} x {size[1]} px" if size else ""),
             f"  store: l = {s.length_m:g} m, m = {s.mass_kg:g} kg, d = {s.cg_from_tail_m:g} m, "
             f"I_yy = {s.pitch_inertia_kg_m2:g} kg m^2, S = {s.reference_area_m2:g} m^2 (K_yy {s.k_yy:.3g})",
             f"  flight: U = {fl.airspeed_m_s:g} m/s, rho = {fl.air_density_kg_m3:g} kg/m^3 (mu {cfg.mu():.4g})",
             f"  film: {fm.frame_rate_hz:g} frames/s, release frame {fm.release_frame} "
             f"(t = 0; the first frame on disk at t = {(files[0].frame - fm.release_frame) / fm.frame_rate_hz:.4g} s), "
             f"flying {fm.flight_direction}"]
    if missing:
        lines.append(f"  note: {len(missing)} frame number(s) missing in the film; their times are skipped, "
                     "not shifted")
    return "\n".join(lines)
