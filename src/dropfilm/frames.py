"""A film folder's frames: listing in natural frame order, safe decoding, streaming.

Frame number = the last integer in the file name (``frame_0012.png`` -> 12); the
frames sort by it, and a missing number is a dropped frame (its time keeps its
place downstream, Eq. 4). Images: png, jpg/jpeg, tif/tiff, bmp, 8- or 16-bit,
grey or colour; the format is read from the file's first bytes, whatever its
extension says. The sidecars a film folder holds (``*.csv``, ``*.json``,
``*.toml``, ``*.md``) are ignored silently; any other file that is not a frame (not
an image, no frame number, not a regular file) is skipped with one warning. A frame
whose header announces more than ``max_pixels`` pixels is refused before decoding (a
decompression bomb), and a file that cannot be decoded is reported as a
:class:`Frame` with ``error`` set, never an exception.

Images are returned as decoded (numpy ``uint8``/``uint16``/float, shape (H, W)
or (H, W, C) in OpenCV's BGR order); :func:`to_gray` converts a region to float
grey in [0, 1] so that the expensive conversion happens only where it is needed.
"""

from __future__ import annotations

import io
import logging
import os
import re
import stat
import struct
import sys
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from dropfilm.errors import InputError, message_line

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
SIDECAR_SUFFIXES = (".csv", ".json", ".toml", ".md")
MAX_PIXELS = 100_000_000  # 100 Mpx: ten times a large film scan, far below what would exhaust memory

MAX_FRAME_NUMBER = 2**53 - 1   # frame numbers stay exact in float64 (t_s) and in every CSV reader
_LAST_INT = re.compile(r"(\d+)(?!.*\d)")


@dataclass(frozen=True)
class FrameFile:
    """One image file of a film: its frame number and path."""

    frame: int
    path: Path


@dataclass(frozen=True)
class Frame:
    """A decoded frame, or why it could not be decoded (``image`` None, ``error`` set)."""

    frame: int
    path: Path
    image: np.ndarray | None
    error: str = ""
    colour: np.ndarray | None = None     # the decoded colour frame (``keep_colour``), when it is one


def frame_number(name: str) -> int | None:
    """The last integer in a file name (its stem), or None when there is none."""
    m = _LAST_INT.search(Path(name).stem)
    return int(m.group(1)) if m else None


def input_files(folder: str | Path) -> list[Path]:
    """The files of a film folder that a command reads and an output must never replace: its film.toml
    and every image file in it (a frame or not), without listing or warning as :func:`list_frames` does."""
    folder = Path(folder)
    out = [folder / "film.toml"]
    try:
        with os.scandir(folder) as it:
            out += [folder / e.name for e in it if Path(e.name).suffix.lower() in IMAGE_SUFFIXES]
    except OSError:
        pass                      # (no folder, no permission: the command's own checks say so)
    return out


def list_frames(folder: str | Path) -> list[FrameFile]:
    """The image files of a film folder in frame-number order.

    Raises
    ------
    InputError
        The folder does not exist, holds no image file, or two files carry the
        same frame number.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a film folder (no such directory)")
    found: dict[int, Path] = {}
    skipped: list[str] = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        try:
            mode = p.stat().st_mode
        except OSError:
            mode = None                    # a broken link: listed, and reported when it cannot be read
        if mode is not None and stat.S_ISDIR(mode):
            continue
        suffix = p.suffix.lower()
        if suffix in SIDECAR_SUFFIXES:
            continue
        n = frame_number(p.name) if suffix in IMAGE_SUFFIXES else None
        if n is not None and n > MAX_FRAME_NUMBER:
            n = None                       # not a frame number a time can be computed from (a hash, a serial)
        if n is None or (mode is not None and not stat.S_ISREG(mode)):    # (a pipe or a device would block)
            skipped.append(p.name)
            continue
        if n in found:
            raise InputError(f"{folder}: files {found[n].name} and {p.name} are both frame {n}")
        found[n] = p
    if skipped:
        log.warning("%s: skipped %d file(s) that are not frames (not an image file, or no frame number in the "
                    "name): %s", folder, len(skipped), ", ".join(skipped[:5]) + (", ..." if len(skipped) > 5 else ""))
    if not found:
        raise InputError(f"{folder}: no frame images (png, jpg, tif, bmp with a frame number in the name)")
    return [FrameFile(n, found[n]) for n in sorted(found)]


def _png_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return w, h
    return None


def _bmp_size(head: bytes) -> tuple[int, int] | None:
    if head[:2] == b"BM" and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    return None


def _jpeg_layout(fh) -> tuple[int, int, int] | None:
    """(width, height, offset of the first scan) of a JPEG from its segments, or None.

    Walks the segments by their lengths (seeking, however far in the frame header sits behind large
    metadata segments: an ICC profile, a maker note). The first scan (SOS) after the frame header
    (SOF) is the image's own: an embedded EXIF thumbnail lies inside an APP1 segment, skipped whole.
    """
    fh.seek(0)
    if fh.read(2) != b"\xff\xd8":
        return None
    size = None
    while True:
        b = fh.read(1)
        while b and b != b"\xff":              # (bytes between segments: tolerated, as decoders do)
            b = fh.read(1)
        m = fh.read(1)
        while m == b"\xff":                    # fill bytes
            m = fh.read(1)
        if not m:
            return None
        marker = m[0]
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            continue                           # standalone markers
        if marker == 0xD9:
            return None                        # an end of image before any scan
        raw = fh.read(2)
        if len(raw) < 2:
            return None
        seg = struct.unpack(">H", raw)[0]
        if seg < 2:
            return None
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            body = fh.read(5)
            if len(body) < 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            size = (w, h)
            fh.seek(seg - 2 - 5, 1)
            continue
        if marker == 0xDA:
            return (size[0], size[1], fh.tell() - 4) if size is not None else None
        fh.seek(seg - 2, 1)


def _sniff(head: bytes) -> str | None:
    """The image format from a file's first bytes (the extension can be wrong): png, jpeg, bmp, tiff."""
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if head[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if head[:2] == b"BM":
        return "bmp"
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return "tiff"
    return None


def _tiff_page(path: Path):
    """A TIFF's first page, from its header (tifffile): (shape, dtype, samples per pixel, planar configuration)."""
    import tifffile
    with tifffile.TiffFile(path) as tf:
        page = tf.pages[0]
        return tuple(page.shape), np.dtype(page.dtype), int(getattr(page, "samplesperpixel", 1)), \
            int(getattr(page, "planarconfig", 1))


def _tiff_hw(shape: tuple, samples: int, planar: int) -> tuple[int, int]:
    if len(shape) == 3 and samples > 1 and planar == 2:
        return int(shape[1]), int(shape[2])       # separate planes: (samples, height, width)
    return int(shape[0]), int(shape[1])


def _header(path: Path, data: bytes | None = None) -> tuple[str | None, tuple[int, int] | None, int | None]:
    """(format, (width, height) or None, offset of a JPEG's first scan or None) from a file's header;
    ``data``: the file's bytes, if already read. The format is taken from the first bytes, not the
    extension."""
    with (io.BytesIO(data) if data is not None else open(path, "rb")) as fh:
        head = fh.read(32)
        kind = _sniff(head)
        if kind == "png":
            return kind, _png_size(head), None
        if kind == "bmp":
            return kind, _bmp_size(head), None
        if kind == "jpeg":
            got = _jpeg_layout(fh)
            return (kind, got[:2], got[2]) if got is not None else (kind, None, None)
    if kind == "tiff":
        try:
            shape, _, samples, planar = _tiff_page(path)
        except Exception:  # noqa: BLE001 - any header failure means "cannot tell"
            return kind, None, None
        if len(shape) < 2:
            return kind, None, None
        h, w = _tiff_hw(shape, samples, planar)
        return kind, (w, h), None
    return kind, None, None


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) read from the file header without decoding, or None if unknown.

    The format is taken from the file's first bytes, not its extension."""
    return _header(Path(path))[1]


def _read_tiff_first_page(path: Path, max_pixels: int) -> np.ndarray | None:
    """A TIFF that OpenCV cannot decode (float16, LZMA, many samples, ...), by tifffile: its first page
    only (a multi-page file is not a stack to read whole), checked against the pixel limit from its
    header, as stored in OpenCV's layout (H, W[, C]) with colour in BGR order."""
    import tifffile
    shape, dtype, samples, planar = _tiff_page(path)
    h, w = _tiff_hw(shape, samples, planar)
    if h * w > max_pixels:
        raise ValueError(f"{w}x{h} pixels exceeds the limit of {max_pixels}")
    img = tifffile.imread(path, key=0)
    if img.ndim == 3 and samples > 1 and planar == 2:
        img = np.moveaxis(img, 0, -1)
    if img.ndim == 3 and img.shape[2] >= 3:
        img = np.ascontiguousarray(img[:, :, [2, 1, 0] + list(range(3, img.shape[2]))])   # RGB -> BGR
    return img


def png_problem(data: bytes) -> str | None:
    """Why a PNG file's bytes would not decode, found before libpng sees them, else None: a chunk cut
    short, no IEND chunk (a truncated file), or a critical chunk (IHDR, PLTE, IDAT, IEND) whose CRC does
    not match. libpng reports these by printing to the process's stderr ("libpng error: Read Error")
    from inside OpenCV, which no Python code can catch; found here they become the frame's reason."""
    import zlib
    pos, n = 8, len(data)
    while pos + 8 <= n:
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"truncated PNG (its {kind.decode('latin-1')!r} chunk is cut short at byte {n})"
        if kind in (b"IHDR", b"PLTE", b"IDAT", b"IEND") \
                and zlib.crc32(data[pos + 4:end - 4]) != int.from_bytes(data[end - 4:end], "big"):
            return f"damaged PNG (CRC error in its {kind.decode('latin-1')} chunk at byte {pos})"
        if kind == b"IEND":
            return None
        pos = end
    return "truncated PNG (no IEND chunk: the file ends early)"


def read_frame(path: str | Path, *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Decode one frame file as stored (uint8/uint16/float, grey (H, W) or BGR (H, W, C)).

    The format is taken from the file's first bytes (a JPEG saved as .png is read as a JPEG).

    Raises
    ------
    ValueError
        The file cannot be decoded, is truncated, holds no pixels a frame can have (complex
        numbers, say), or announces more than ``max_pixels`` pixels (checked from the header
        before decoding).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(32)
        # (a JPEG or a PNG is checked, then decoded, from these bytes)
        data = path.read_bytes() if _sniff(head) in ("jpeg", "png") else None
        kind, size, scan = _header(path, data)
    except OSError as exc:          # (a symlink loop, no permission: the system's reason)
        raise ValueError(f"cannot read the file ({exc.strerror or exc.__class__.__name__})") from None
    except struct.error as exc:
        raise ValueError(f"cannot read header ({exc.__class__.__name__})") from None
    if kind is None:
        raise ValueError("not a PNG, JPEG, TIFF or BMP image")
    if size is None:
        raise ValueError("not a readable image header")
    if size[0] * size[1] > max_pixels:
        raise ValueError(f"{size[0]}x{size[1]} pixels exceeds the limit of {max_pixels}")
    if kind == "jpeg":
        # a truncated JPEG decodes to a picture grey below the cut (the decoder only warns): the image's
        # end-of-image marker must follow its first scan (entropy-coded data never holds FF D9; trailing
        # data after the marker, as cameras and phones append, is allowed)
        if data.find(b"\xff\xd9", scan) < 0:
            raise ValueError("truncated JPEG (no end-of-image marker after the image data)")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    elif kind == "png" and data is not None:
        why = png_problem(data)
        if why is not None:
            raise ValueError(why)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    else:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None and kind == "tiff":
        try:
            img = _read_tiff_first_page(path, max_pixels)
        except ValueError:
            raise
        except Exception:  # noqa: BLE001 - decoding failure of any kind becomes a reason
            img = None
    if img is None:
        raise ValueError("cannot decode image")
    if img.dtype.kind not in "uif":
        raise ValueError(f"unsupported pixel type {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (1, 2):
        img = img[:, :, 0]                          # grey, or grey and alpha
    if img.ndim not in (2, 3) or img.shape[0] * img.shape[1] == 0:
        raise ValueError(f"unexpected image shape {img.shape}")
    return img


# Decode ahead in background threads while the current frame is measured: one film in
# one process then uses both cores of a 2-core machine (OpenCV releases the GIL while
# decoding, so DECODE_THREADS decoders overlap each other and the measuring thread). At
# most DECODE_DEPTH decoded frames wait ahead of the one being measured (DECODE_MAX_DEPTH
# where they fit in DECODE_AHEAD_BYTES: the first frame's whole-frame searches take as
# long as several decodes, and with room the decoders work through them), so peak memory
# does not grow with the number of frames. A batch worker process turns this off
# (dropfilm.batch): there the films are the parallel work, one core per worker.
DECODE_AHEAD = True
DECODE_THREADS = 2
DECODE_DEPTH = 2
DECODE_MAX_DEPTH = 4
DECODE_AHEAD_BYTES = 64_000_000
# The measuring thread is the critical path (it must see every frame in order, and the film's
# refit after the last one is its alone): on Linux the decoders run DECODE_NICE steps nicer, so
# that on a busy machine they take the cycles the measurer leaves rather than its own (measured:
# 1.32x -> 1.17x of a plain decode loop on 2 cores). A thread's priority is its own there.
DECODE_NICE = 5


def _nicer_decoder() -> None:
    """A decode thread's initializer: lower its own scheduling priority (Linux only; else nothing)."""
    if not sys.platform.startswith("linux") or DECODE_NICE <= 0:
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + int(DECODE_NICE))
    except (OSError, AttributeError):
        pass


def iter_frames(files: list[FrameFile], *, max_pixels: int = MAX_PIXELS, prefetch: bool | None = None,
                convert=None, keep_colour: bool = False) -> Iterator[Frame]:
    """Decode the frames one by one, in order (a generator: a bounded number of frames alive).

    With ``prefetch`` (default: the module's ``DECODE_AHEAD``) up to ``DECODE_DEPTH``
    following files (``DECODE_MAX_DEPTH`` where the first frame's size fits them in
    ``DECODE_AHEAD_BYTES``) are decoded by a pool of ``DECODE_THREADS`` background threads while
    the caller works on the current one (OpenCV releases the GIL while decoding);
    ``convert`` (e.g. :func:`to_gray`) is applied to each image in those threads too. The
    frames come out in the order of ``files`` and are the same as without ``prefetch``
    (then everything runs in the caller's thread, one frame alive at a time). ``keep_colour``:
    a colour frame's decoded image is kept beside the converted one (``Frame.colour``).
    """
    def load(ff: FrameFile) -> Frame:
        try:
            img = read_frame(ff.path, max_pixels=max_pixels)
            col = img if keep_colour and is_colour(img) else None
            return Frame(ff.frame, ff.path, convert(img) if convert is not None else img, colour=col)
        except (ValueError, OSError, cv2.error, TypeError) as exc:    # (cv2, numpy: a pixel layout no conversion takes)
            return Frame(ff.frame, ff.path, None, message_line(exc))

    if prefetch is None:
        prefetch = DECODE_AHEAD
    if not prefetch:
        for ff in files:
            yield load(ff)
        return
    depth = max(1, int(DECODE_DEPTH))
    sized = False
    pool = ThreadPoolExecutor(max_workers=max(1, int(DECODE_THREADS)), thread_name_prefix="dropfilm-decode",
                              initializer=_nicer_decoder)
    pending: deque = deque()
    try:
        nxt = 0
        while nxt < len(files) and len(pending) < depth:
            pending.append(pool.submit(load, files[nxt]))
            nxt += 1
        while pending:
            current = pending.popleft().result()
            if not sized and current.image is not None:
                # the depth the film's frames fit in the byte budget (a frame and what it is converted to)
                size = current.image.nbytes + (current.colour.nbytes if current.colour is not None else 0)
                fit = int(DECODE_AHEAD_BYTES // max(size, 1))
                # (frames so large that DECODE_DEPTH of them overflow the budget: one ahead, not more)
                depth = max(depth, min(int(DECODE_MAX_DEPTH), fit)) if fit >= depth else max(1, fit)
                sized = True
            while nxt < len(files) and len(pending) < depth:   # keep `depth` frames decoding ahead
                pending.append(pool.submit(load, files[nxt]))
                nxt += 1
            yield current
            del current
    finally:
        # a generator closed early (or an exception): drop the frames not yet started
        pool.shutdown(wait=True, cancel_futures=True)


def is_colour(img: np.ndarray) -> bool:
    """A decoded colour frame (three channels or more, BGR[A])."""
    return img.ndim == 3 and img.shape[2] >= 3


def full_scale(dtype: np.dtype) -> float:
    """The value of white for an image dtype (1.0 for floats)."""
    if np.issubdtype(dtype, np.integer):
        return float(np.iinfo(dtype).max)
    return 1.0


def to_gray(img: np.ndarray) -> np.ndarray:
    """float32 grey in [0, 1] (Rec. 601 luma for BGR/BGRA), shape (H, W).

    A colour frame is converted in bands of rows (float32 BGR, luma, scale), each small
    enough to stay in cache: the same arithmetic as converting the whole frame at once
    (bit for bit), without a full-frame float32 colour copy.
    """
    scale = np.float32(1.0 / full_scale(img.dtype))
    if img.ndim == 2:
        return np.multiply(img, scale, dtype=np.float32)
    H, W = img.shape[:2]
    out = np.empty((H, W), np.float32)
    for r0 in range(0, H, _GRAY_BAND_ROWS):
        band = img[r0:r0 + _GRAY_BAND_ROWS, :, :3].astype(np.float32)
        dst = out[r0:r0 + _GRAY_BAND_ROWS]
        cv2.cvtColor(band, cv2.COLOR_BGR2GRAY, dst=dst)
        dst *= scale
    return out


_GRAY_BAND_ROWS = 128
