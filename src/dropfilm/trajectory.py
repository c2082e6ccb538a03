"""Per-frame records and trajectory.csv (docs/formats.md), written and read in one place.

A :class:`FrameMeasurement` is what the frame reader found in one frame (the
seed's hat quantities, in pixels). :func:`dropfilm.reduce.reduce` turns a film's
measurements into a :class:`Trajectory`: one row per frame on disk with the
reduced c.g. position (Eqs. 1-4), whether the frame is usable and why not.

x_m and z_m are relative to the store's c.g. at release (t = 0; x_m plus U t, Eq. 2). When
the release frame is measured that is its position; when it is not (the first frames'
roundel or store not found) it is extrapolated to t = 0 from the first usable frames
(:func:`dropfilm.reduce.release_origin`), and :attr:`Trajectory.origin` says so, with the
frames fitted and the origin's standard errors. The CSV has no place for a note that is not
per frame (its first row is the header that other tools read), so the file does not carry
it: ``dropfilm extract``'s summary line says it. sigma_x_m and sigma_z_m are each frame's own
errors, not the origin's, which is one offset shared by every frame (as the release frame's
own measurement error is when it is measured; the identification fits each drop's release
position, x0_m and z0_m, which takes it up).
"""

from __future__ import annotations

import csv
import io
import math
import os
import stat
import sys
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from dropfilm.errors import InputError, read_text

# The trajectory channels the identification fits and the diagnosis tests (m, m, deg).
CHANNELS = ("x_m", "z_m", "theta_deg")

REQUIRED_COLUMNS = ("frame", "t_s", "usable", "reason", "roundel_u_px", "roundel_v_px",
                    "tail_u_px", "tail_v_px", "axis_deg", "length_px", "x_m", "z_m", "theta_deg")
# Written after the required ones; optional when reading.
EXTRA_COLUMNS = ("file", "roundel_diam_px", "aircraft_axis_deg", "sigma_roundel_px", "sigma_tail_px",
                 "sigma_axis_deg", "sigma_length_px", "quality", "yaw_deg", "scale_m_per_px",
                 "sigma_x_m", "sigma_z_m", "sigma_theta_deg",
                 "sigma_tail_along_px", "sigma_tail_across_px", "corr_tail_axis", "sigma_aircraft_axis_deg",
                 "corr_x_z", "corr_x_theta", "corr_z_theta")
_TEXT = ("reason", "file")
_INT = ("frame", "usable")

NAN = float("nan")


@dataclass(frozen=True)
class FrameMeasurement:
    """What the frame reader measured in one frame (pixels, degrees).

    ``axis_deg`` is the store axis (tail to nose) relative to the aircraft axis
    in the seed's sense (positive nose-down); ``aircraft_axis_deg`` is the image
    direction of the aircraft's nose, from +u toward +v (0 for a right-flying
    aircraft, 180 for a left-flying one, plus the chase camera's roll).
    ``reason`` is empty when the frame was measured, else a short code.
    """

    frame: int
    file: str = ""
    reason: str = ""
    roundel_u_px: float = NAN
    roundel_v_px: float = NAN
    roundel_diam_px: float = NAN
    aircraft_axis_deg: float = NAN
    tail_u_px: float = NAN
    tail_v_px: float = NAN
    axis_deg: float = NAN
    length_px: float = NAN
    sigma_roundel_px: float = NAN
    sigma_tail_px: float = NAN
    sigma_axis_deg: float = NAN
    sigma_length_px: float = NAN
    quality: float = NAN
    # the tail's error resolved along and across the store's axis, the correlation of the across part
    # with the store axis's angle (both from the long edges' line), and the fuselage reference's angle
    # error (part of sigma_axis_deg): what the reduction needs for the c.g.'s covariance
    sigma_tail_along_px: float = NAN
    sigma_tail_across_px: float = NAN
    corr_tail_axis: float = NAN
    sigma_aircraft_axis_deg: float = NAN


@dataclass(frozen=True)
class ReleaseOrigin:
    """Where the origin of x_m, z_m came from when the release frame was not measured.

    ``method`` is ``"extrapolated"``: the c.g.'s position at t = 0 (aircraft axes, metres,
    relative to the roundel: s x-hat, s z-hat of Eq. 2) from a weighted polynomial of degree
    ``degree`` in t through the usable ``frames``, with its standard errors (the fit's, scaled
    by its residuals where they exceed the frames' sigmas; the polynomial's neglected higher
    terms are not in them: :func:`dropfilm.reduce.release_origin`); or ``"first-frame"``: too
    few usable frames to extrapolate, the origin is the first usable frame's position (as the
    reduction did before it extrapolated) and x_m, z_m start at U t, 0 there.
    """

    release_frame: int
    method: str                     # "extrapolated" or "first-frame"
    frames: tuple[int, ...]         # the frames fitted (the first usable frame alone for "first-frame")
    degree: int | None = None
    x0_m: float = NAN
    z0_m: float = NAN
    sigma_x0_m: float = NAN
    sigma_z0_m: float = NAN

    def text(self) -> str:
        """One clause for a summary line."""
        if not self.frames:
            return f"release frame {self.release_frame} not measured, nor any usable frame after it"
        span = f"{self.frames[0]}-{self.frames[-1]}" if len(self.frames) > 1 else f"{self.frames[0]}"
        if self.method == "extrapolated":
            return (f"release frame {self.release_frame} not measured: origin extrapolated from frames {span} "
                    f"(x0 +-{1e3 * self.sigma_x0_m:.1f} mm, z0 +-{1e3 * self.sigma_z0_m:.1f} mm)")
        return (f"release frame {self.release_frame} not measured: origin at frame {span} "
                f"(too few usable frames to extrapolate)")


@dataclass(frozen=True)
class Trajectory:
    """One film's reduced trajectory: every field an array with one entry per frame.

    x_m, z_m: c.g. in the inertial frame of Eq. 2 (x includes U t), relative to its position at
    release; theta_deg: Eq. 2b. ``origin``: None when the release frame (or one before it) was
    measured and is the origin, else how the origin was found (:class:`ReleaseOrigin`; not
    written to trajectory.csv, None when read from it).
    """

    frame: np.ndarray
    t_s: np.ndarray
    usable: np.ndarray          # bool
    reason: np.ndarray          # str
    roundel_u_px: np.ndarray
    roundel_v_px: np.ndarray
    tail_u_px: np.ndarray
    tail_v_px: np.ndarray
    axis_deg: np.ndarray
    length_px: np.ndarray
    x_m: np.ndarray
    z_m: np.ndarray
    theta_deg: np.ndarray
    file: np.ndarray
    roundel_diam_px: np.ndarray
    aircraft_axis_deg: np.ndarray
    sigma_roundel_px: np.ndarray
    sigma_tail_px: np.ndarray
    sigma_axis_deg: np.ndarray
    sigma_length_px: np.ndarray
    quality: np.ndarray
    yaw_deg: np.ndarray
    scale_m_per_px: np.ndarray
    sigma_x_m: np.ndarray
    sigma_z_m: np.ndarray
    sigma_theta_deg: np.ndarray
    sigma_tail_along_px: np.ndarray
    sigma_tail_across_px: np.ndarray
    corr_tail_axis: np.ndarray
    sigma_aircraft_axis_deg: np.ndarray
    corr_x_z: np.ndarray        # the correlations of the c.g.'s per-frame errors (x, z, theta)
    corr_x_theta: np.ndarray
    corr_z_theta: np.ndarray
    name: str = ""
    origin: ReleaseOrigin | None = None

    def __len__(self) -> int:
        return len(self.frame)

    def used(self) -> "Trajectory":
        """Only the usable rows."""
        return self.select(self.usable)

    def select(self, mask) -> "Trajectory":
        kw = {f.name: getattr(self, f.name)[mask] for f in fields(self) if f.name not in ("name", "origin")}
        return Trajectory(name=self.name, origin=self.origin, **kw)


def _fmt(v) -> str:
    if isinstance(v, (str, np.str_)):
        return str(v)
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return ""
    return repr(v)


STDOUT_NAMES = ("-", "/dev/stdout")


def is_stdout(path) -> bool:
    """``-o -`` or ``-o /dev/stdout``: the result goes to standard output (written, never renamed over)."""
    return path is not None and str(path) in STDOUT_NAMES


def current_umask() -> int:
    """This process's umask, read without changing it where Linux says it (/proc/self/status: other
    threads may be creating files), else by setting and restoring it."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _kind_of(mode: int) -> str:
    """A file type's name for a message (a device, a FIFO, a socket)."""
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _write_stdout(data: bytes) -> None:
    """A result on standard output, as bytes (the CSV's own line ends, no newline translation)."""
    sys.stdout.flush()
    out = getattr(sys.stdout, "buffer", None)
    if out is None:                         # (a text-only stream, as a test's capture may be)
        sys.stdout.write(data.decode("utf-8"))
        sys.stdout.flush()
        return
    out.write(data)
    out.flush()


def _stat_or_none(path: Path, failed: str):
    """``os.stat(path)``, or None where nothing is there yet (or it is under a file: the caller says
    so); any other failure is InputError, ``failed`` and the system's reason."""
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:
        raise InputError(f"{failed} ({exc.strerror or type(exc).__name__})") from None


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file beside the target, then a rename.

    A symlink is written through to its target (as ``cp`` does: the link stays, its target gets the
    data); an existing target keeps its mode, a new file gets the umask's (as ``open()`` gives it).
    ``-`` or ``/dev/stdout`` writes to standard output. Anything else that exists and is not a regular
    file (a device, a FIFO, a socket) is refused with :class:`InputError`: a rename would replace it.
    A write that fails (a full disk) raises OSError naming ``path``.
    """
    if is_stdout(path):
        _write_stdout(data)
        return
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))        # (the link's final target; made if it is dangling)
    st = _stat_or_none(path, f"{path}: cannot write")
    if st is not None and not stat.S_ISREG(st.st_mode):
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{path}: is a folder, not a file to write")
        raise InputError(f"{path}: is {_kind_of(st.st_mode)}, not a regular file; not replaced")
    mode = stat.S_IMODE(st.st_mode) if st is not None else 0o666 & ~current_umask()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            try:
                fh.write(data)
                fh.flush()
                os.fchmod(fh.fileno(), mode)        # (mkstemp makes it 0600)
                os.fsync(fh.fileno())
            except OSError as exc:
                # (a full disk: the message names the file being written, not the temporary one)
                raise OSError(exc.errno, exc.strerror, str(path)) from None
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, its line ends as they are) to ``path`` atomically: :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def ensure_writable_dir(out: str | Path, option: str | None = None) -> None:
    """Create folder ``out`` if needed and prove it writable, or raise InputError (one line)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".dropfilm-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        if option:
            raise InputError(f"{option}: its folder {out} is not writable ({why})") from None
        raise InputError(f"{out}: output folder is not writable ({why})") from None


def _file_in_the_way(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` when it is not a folder (``a.csv/out.json``), else None."""
    for anc in path.parents:
        if anc.exists():
            return None if anc.is_dir() else anc
    return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_output_file(path: str | Path, option: str = "-o", inputs=()) -> None:
    """Refuse, before any work, an output file that cannot be written (one line): a path that is a folder,
    a device, a FIFO or a socket, one under a file, or one that is (or links to) one of ``inputs`` (the
    files the command reads: a film's frames and film.toml, the CSVs); its folder is made (as the writer
    would make it) and proved writable. ``-`` and ``/dev/stdout`` (standard output) pass."""
    if is_stdout(path):
        return
    path = Path(path)
    try:
        st = os.stat(path)                          # (through a symlink: its target is what is written)
    except (FileNotFoundError, NotADirectoryError):     # (not there yet, or under a file: said below)
        st = None
    except OSError as exc:                          # a symlink loop, a component that is not a folder
        raise InputError(f"{option} {path}: cannot be written ({exc.strerror or type(exc).__name__})") from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InputError(f"{option} {path}: is a folder; {option} names the file to write")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputError(f"{option} {path}: is {_kind_of(st.st_mode)}, not a regular file "
                         f"(use {option} - for standard output)")
    for inp in inputs:
        if _same_file(path, Path(inp)):
            raise InputError(f"{option} {path}: is {inp}, an input of this command; it would be overwritten")
    target = Path(os.path.realpath(path))
    anc = _file_in_the_way(target)
    if anc is not None:
        raise InputError(f"{option} {path}: {anc} is a file, not a folder")
    ensure_writable_dir(target.parent, f"{option} {path}")


def check_reachable(path: str | Path, option: str = "-o") -> None:
    """Refuse (one line) an output path the system cannot reach: a symlink loop, a component without
    permission. A path not there yet passes (it is made later)."""
    try:
        os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except OSError as exc:
        from dropfilm.errors import why_missing
        raise InputError(f"{option} {path}: {why_missing(path, 'folder')}") from None


def check_output_dir(path: str | Path, option: str = "-o") -> None:
    """Refuse, before any work, an output folder that cannot be made or written (one line)."""
    if is_stdout(path):
        raise InputError(f"{option} {path}: this command writes a folder of files; name the folder")
    path = Path(path)
    st = _stat_or_none(path, f"{option} {path}: cannot be used")
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise InputError(f"{option} {path}: is a file, not a folder")
    anc = _file_in_the_way(path)
    if anc is not None:
        raise InputError(f"{option} {path}: {anc} is a file, not a folder")
    ensure_writable_dir(path)


def trajectory_to_csv_text(traj: Trajectory) -> str:
    cols = REQUIRED_COLUMNS + EXTRA_COLUMNS
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for i in range(len(traj)):
        w.writerow([_fmt(getattr(traj, c)[i]) for c in cols])
    return buf.getvalue()


def write_trajectory_csv(path: str | Path, traj: Trajectory) -> None:
    """Write trajectory.csv (the required columns first, then the extras: docs/formats.md), atomically."""
    atomic_write_text(path, trajectory_to_csv_text(traj))


def _parse_float(text: str, where: str) -> float:
    text = text.strip()
    if text == "":
        return NAN
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: not a number: {text[:40]!r}") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def parse_trajectory_csv(text: str, name: str = "trajectory.csv") -> Trajectory:
    """Parse trajectory.csv text; any malformation raises :class:`InputError` (one line)."""
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise InputError(f"{name}: not a valid CSV file ({' '.join(str(exc).split())})") from None
    if not rows:
        raise InputError(f"{name}: empty file (expected a header with {', '.join(REQUIRED_COLUMNS)})")
    header = [h.strip() for h in rows[0]]
    if header and header[0].startswith("\ufeff"):
        header[0] = header[0][1:]
    numeric = [c for c in header if c and _is_number(c)]
    if numeric and not any(c in header for c in REQUIRED_COLUMNS):
        # (a CSV saved without its header: its first data row read as column names)
        raise InputError(f"{name}: the first line is not a header (it holds numbers: "
                         f"{', '.join(numeric[:3])}{', ...' if len(numeric) > 3 else ''}); expected the "
                         f"column names {', '.join(REQUIRED_COLUMNS)}")
    twice = sorted({c for c in header if c and header.count(c) > 1})
    if twice:
        raise InputError(f"{name}: column(s) {', '.join(twice)} appear more than once in the header")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{name}: missing column(s): {', '.join(missing)}")
    index = {c: header.index(c) for c in REQUIRED_COLUMNS + EXTRA_COLUMNS if c in header}
    data: dict[str, list] = {c: [] for c in REQUIRED_COLUMNS + EXTRA_COLUMNS}
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise InputError(f"{name}: line {lineno}: {len(row)} fields, expected {len(header)}")
        for c in data:
            j = index.get(c)
            raw = row[j] if j is not None else ""
            where = f"{name}: line {lineno}, column {c}"
            if c in _TEXT:
                data[c].append(raw.strip())
            elif c in _INT:
                v = _parse_float(raw, where)
                # (beyond 2^53 a float no longer holds every integer, and 2^63 overflows the arrays)
                if not math.isfinite(v) or v != int(v) or abs(v) >= 2.0**53:
                    raise InputError(f"{where}: expected an integer, got {raw.strip()[:40]!r}")
                data[c].append(int(v))
            else:
                data[c].append(_parse_float(raw, where))
    if not data["frame"]:
        raise InputError(f"{name}: no data rows")
    frame = np.array(data["frame"], int)
    if np.any(np.diff(frame) <= 0):
        raise InputError(f"{name}: frame numbers must increase down the file")
    usable = np.array(data["usable"], int)
    if np.any((usable != 0) & (usable != 1)):
        raise InputError(f"{name}: column usable must be 0 or 1")
    usable = usable.astype(bool)
    arrays = {c: np.array(v, float) for c, v in data.items() if c not in _TEXT + _INT}
    for c in ("t_s", "x_m", "z_m", "theta_deg"):
        bad = usable & ~np.isfinite(arrays[c])
        if np.any(bad):
            first = int(frame[np.argmax(bad)])
            raise InputError(f"{name}: column {c} is missing or NaN in usable frame {first}")
    return Trajectory(frame=frame, usable=usable,
                      reason=np.array(data["reason"], dtype=object),
                      file=np.array(data["file"], dtype=object),
                      name=Path(name).parent.name or Path(name).stem, **arrays)


def read_trajectory_csv(path: str | Path) -> Trajectory:
    path = Path(path)
    return parse_trajectory_csv(read_text(path), str(path))
