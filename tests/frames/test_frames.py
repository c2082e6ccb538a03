"""Frame listing and decoding: order, gaps, sidecars, bit depths, broken files, bombs."""

from __future__ import annotations

import logging
import struct
import zlib

import cv2
import numpy as np
import pytest

from dropfilm.errors import InputError
from dropfilm.frames import frame_number, iter_frames, list_frames, read_frame, to_gray


def _img(h=24, w=32, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (h, w), dtype=np.uint8)


def test_frame_number_is_last_integer():
    assert frame_number("roll2_frame_0012.png") == 12
    assert frame_number("f7.tif") == 7
    assert frame_number("notes.png") is None


def test_natural_order_gaps_and_sidecars(tmp_path, caplog):
    for n in (1, 2, 10, 3):            # 10 must sort after 3 (natural, not lexicographic)
        cv2.imwrite(str(tmp_path / f"frame_{n}.png"), _img(seed=n))
    for side in ("truth.csv", "truth.json", "film.toml", "README.md"):
        (tmp_path / side).write_text("x")
    (tmp_path / "stray.txt").write_text("not an image")
    with caplog.at_level(logging.WARNING):
        files = list_frames(tmp_path)
    assert [f.frame for f in files] == [1, 2, 3, 10]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "stray.txt" in warnings[0].getMessage()
    assert "truth" not in warnings[0].getMessage()


def test_duplicate_frame_number_and_empty_folder(tmp_path):
    with pytest.raises(InputError):
        list_frames(tmp_path)
    cv2.imwrite(str(tmp_path / "a_1.png"), _img())
    cv2.imwrite(str(tmp_path / "b_001.bmp"), _img())
    with pytest.raises(InputError, match="both frame 1"):
        list_frames(tmp_path)


@pytest.mark.parametrize("suffix", [".png", ".tif", ".bmp", ".jpg"])
@pytest.mark.parametrize("bits,colour", [(8, False), (8, True), (16, False), (16, True)])
def test_decode_depths_and_colour_to_same_grey(tmp_path, suffix, bits, colour):
    if bits == 16 and suffix in (".bmp", ".jpg"):
        pytest.skip("format has no 16-bit variant")
    grey = np.linspace(0.1, 0.9, 24 * 32).reshape(24, 32)
    m = (1 << bits) - 1
    a = np.rint(grey * m).astype(np.uint8 if bits == 8 else np.uint16)
    if colour:
        a = np.dstack([a, a, a])
    p = tmp_path / f"frame_1{suffix}"
    cv2.imwrite(str(p), a)
    g = to_gray(read_frame(p))
    assert g.shape == (24, 32) and g.dtype == np.float32
    # quantisation: 0.5/255 (8-bit); JPEG adds its own ~1 % on this smooth ramp
    tol = 0.02 if suffix == ".jpg" else 0.6 / m + 1e-6
    assert np.max(np.abs(g - grey)) < tol


def test_broken_files_become_errors_not_exceptions(tmp_path):
    good = tmp_path / "frame_1.png"
    cv2.imwrite(str(good), _img(200, 200))
    data = good.read_bytes()
    (tmp_path / "frame_2.png").write_bytes(data[: len(data) // 2])          # truncated PNG
    cv2.imwrite(str(tmp_path / "frame_3.jpg"), _img(200, 200))
    j = (tmp_path / "frame_3.jpg").read_bytes()
    (tmp_path / "frame_3.jpg").write_bytes(j[: len(j) // 2])                # truncated JPEG
    (tmp_path / "frame_4.png").write_bytes(b"garbage")
    frames = list(iter_frames(list_frames(tmp_path)))
    assert [f.frame for f in frames] == [1, 2, 3, 4]
    assert frames[0].image is not None and frames[0].error == ""
    assert all(f.image is None and f.error for f in frames[1:])


def _png_with_size(w, h):
    # a valid-looking PNG header announcing w x h (the data would be a decompression bomb)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk
            + struct.pack(">I", zlib.crc32(chunk)) + b"\x00" * 64)


def test_pixel_limit_refuses_before_decoding(tmp_path):
    p = tmp_path / "frame_9.png"
    p.write_bytes(_png_with_size(50_000, 50_000))       # 2.5 Gpx
    with pytest.raises(ValueError, match="exceeds"):
        read_frame(p)
    cv2.imwrite(str(tmp_path / "frame_8.png"), _img(100, 100))
    with pytest.raises(ValueError, match="exceeds"):
        read_frame(tmp_path / "frame_8.png", max_pixels=5000)


def test_iter_frames_is_lazy(tmp_path):
    for n in range(1, 6):
        cv2.imwrite(str(tmp_path / f"f_{n}.png"), _img(seed=n))
    gen = iter_frames(list_frames(tmp_path))
    first = next(gen)
    assert first.frame == 1
    gen.close()


# -- files as they come from scanners, cameras and other programs (found by a search for what breaks) --

def _jpeg(img, quality=90) -> bytes:
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()


def _with_app_segments(jpeg: bytes, payloads) -> bytes:
    """``jpeg`` with APPn segments (APP1 for a payload of bytes, e.g. an EXIF thumbnail) after its SOI."""
    segs = b"".join(b"\xff\xe1" + struct.pack(">H", len(p) + 2) + p for p in payloads)
    return jpeg[:2] + segs + jpeg[2:]


def test_jpeg_with_data_after_its_end_marker_is_read(tmp_path):
    img = _img(64, 80)
    p = tmp_path / "frame_1.jpg"
    p.write_bytes(_jpeg(img) + b"TRAILER" * 40)          # a camera's or phone's trailer: more than 64 bytes
    assert read_frame(p).shape == (64, 80)


def test_jpeg_truncated_in_its_scan_is_refused_despite_a_thumbnails_end_marker(tmp_path):
    img = _img(120, 160, seed=4)
    thumb = _jpeg(_img(8, 8, seed=5))                     # an embedded thumbnail: its own FF D9 near the start
    full = _with_app_segments(_jpeg(img), [b"Exif\x00\x00" + thumb])
    p = tmp_path / "frame_1.jpg"
    p.write_bytes(full)
    assert read_frame(p).shape == (120, 160)
    p.write_bytes(full[: len(full) - 200])
    with pytest.raises(ValueError, match="truncated JPEG"):
        read_frame(p)


def test_jpeg_whose_frame_header_sits_behind_a_megabyte_of_metadata(tmp_path):
    img = _img(50, 70, seed=2)
    big = [bytes(60_000)] * 20                             # 1.2 MB of APP1 segments (an ICC profile, a maker note)
    p = tmp_path / "frame_1.jpg"
    p.write_bytes(_with_app_segments(_jpeg(img), big))
    assert read_frame(p).shape == (50, 70)


def test_the_format_is_read_from_the_bytes_not_the_extension(tmp_path):
    img = _img(40, 60, seed=3)
    (tmp_path / "frame_1.png").write_bytes(_jpeg(img, 100))        # a JPEG saved as .png
    cv2.imwrite(str(tmp_path / "frame_2.png"), img)
    (tmp_path / "frame_2.png").rename(tmp_path / "frame_2.tif")     # a PNG saved as .tif
    a, b = read_frame(tmp_path / "frame_1.png"), read_frame(tmp_path / "frame_2.tif")
    assert a.shape == b.shape == (40, 60)
    assert np.array_equal(b, img) and np.max(np.abs(a.astype(int) - img)) < 12
    (tmp_path / "frame_3.png").write_bytes(b"GIF89a" + bytes(40))
    with pytest.raises(ValueError, match="not a PNG, JPEG, TIFF or BMP"):
        read_frame(tmp_path / "frame_3.png")


def test_tiff_opencv_cannot_decode_is_read_as_its_first_page_in_bgr(tmp_path):
    import tifffile
    rng = np.random.default_rng(8)
    rgb = rng.random((30, 40, 3)).astype(np.float16)                 # float16: OpenCV cannot decode it
    p = tmp_path / "frame_1.tif"
    tifffile.imwrite(p, rgb, photometric="rgb")
    got = read_frame(p)
    assert got.dtype == np.float16 and got.shape == (30, 40, 3)
    assert np.array_equal(got, rgb[:, :, ::-1])                       # OpenCV's channel order
    pages = rng.random((50, 30, 40)).astype(np.float16)              # 50 pages: a stack, not one image
    tifffile.imwrite(tmp_path / "frame_2.tif", pages)
    got = read_frame(tmp_path / "frame_2.tif")
    assert got.shape == (30, 40) and np.array_equal(got, pages[0])


def test_tiff_pixels_no_frame_can_have(tmp_path):
    import tifffile
    rng = np.random.default_rng(9)
    ga = rng.random((20, 30, 2)).astype(np.float16)                 # grey and alpha
    tifffile.imwrite(tmp_path / "frame_1.tif", ga, photometric="minisblack", planarconfig="contig",
                     extrasamples=["unassalpha"])
    got = read_frame(tmp_path / "frame_1.tif")
    assert got.shape == (20, 30) and np.array_equal(got, ga[:, :, 0])
    tifffile.imwrite(tmp_path / "frame_2.tif", (rng.random((20, 30)) + 1j).astype(np.complex64))
    with pytest.raises(ValueError, match="unsupported pixel type complex64"):
        read_frame(tmp_path / "frame_2.tif")
    (tmp_path / "film.toml").write_text("")
    frames = list(iter_frames(list_frames(tmp_path), convert=to_gray))
    assert frames[0].image is not None and frames[0].image.shape == (20, 30)
    assert frames[1].image is None and "complex64" in frames[1].error


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="no named pipes here")
def test_a_pipe_named_like_a_frame_is_skipped_not_opened(tmp_path, caplog):
    import os
    cv2.imwrite(str(tmp_path / "frame_1.png"), _img())
    os.mkfifo(tmp_path / "frame_2.png")                 # opening it to read would block for ever
    (tmp_path / "frame.png").write_bytes(b"x")          # no frame number
    with caplog.at_level(logging.WARNING):
        files = list_frames(tmp_path)
    assert [f.frame for f in files] == [1]
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "frame_2.png" in msg and "frame.png" in msg and "no frame number" in msg


def test_frames_too_large_for_the_decode_budget_are_read_one_ahead(tmp_path, monkeypatch):
    from dropfilm import frames as frames_mod
    for n in range(1, 7):
        cv2.imwrite(str(tmp_path / f"frame_{n}.png"), _img(seed=n))
    files = list_frames(tmp_path)
    monkeypatch.setattr(frames_mod, "DECODE_AHEAD_BYTES", 10)        # not even one frame fits
    ahead = list(iter_frames(files, prefetch=True, convert=to_gray))
    seq = list(iter_frames(files, prefetch=False, convert=to_gray))
    assert [f.frame for f in ahead] == [1, 2, 3, 4, 5, 6]
    assert all(np.array_equal(a.image, s.image) for a, s in zip(ahead, seq))
