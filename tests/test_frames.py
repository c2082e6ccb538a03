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
