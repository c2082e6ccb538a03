"""Frames that are not like the film's: another size (a crop, a thumbnail, a rescan), one the reader
trips on, a film too small to hold a roundel. Each is a row with its reason; the other frames are
measured as if it were not there."""

from __future__ import annotations

import csv
import logging

import cv2
import numpy as np

from dropfilm.extract import extract_film
from dropfilm.locate import roundel
from dropfilm.locate.track import FilmReader
from tests.locate.test_extract import make_film


def _rows(path):
    with open(path, newline="") as fh:
        return {int(r["frame"]): r for r in csv.DictReader(fh)}


def test_a_frame_of_another_size_is_a_row_and_the_others_read_as_without_it(tmp_path, caplog):
    make_film(tmp_path / "film", n=7)
    make_film(tmp_path / "gap", n=7, skip=(4,))             # the same film with frame 4 dropped
    f4 = tmp_path / "film" / "frame_0004.png"
    img = cv2.imread(str(f4), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(f4), img[14:329, 7:366])                # a crop of itself: its roundel sits elsewhere
    with caplog.at_level(logging.WARNING):
        s = extract_film(tmp_path / "film", tmp_path / "a.csv")
    assert s.n_frames == 7 and s.n_usable == 6 and s.reasons == {"frame-size": 1}
    assert any("359x315" in r.getMessage() and "about 640x480" in r.getMessage() for r in caplog.records)
    extract_film(tmp_path / "gap", tmp_path / "b.csv")
    a, b = _rows(tmp_path / "a.csv"), _rows(tmp_path / "b.csv")
    assert a[4]["usable"] == "0" and a[4]["reason"] == "frame-size"
    for f in (1, 2, 3, 5, 6, 7):
        assert a[f] == b[f]                                # tracked past it as past a dropped frame


def test_the_films_size_is_its_most_common_even_when_the_first_frame_differs(tmp_path):
    make_film(tmp_path / "film", n=5)
    f1 = tmp_path / "film" / "frame_0001.png"
    img = cv2.imread(str(f1), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(f1), cv2.resize(img, (1280, 960)))     # a first frame scanned at twice the resolution
    s = extract_film(tmp_path / "film", tmp_path / "a.csv")
    assert list(s.trajectory.reason) == ["frame-size", "", "", "", ""]


def test_a_frame_the_reader_trips_on_is_a_row_and_the_next_is_searched_afresh(tmp_path, monkeypatch, caplog):
    make_film(tmp_path / "film", n=6)
    real = FilmReader.measure
    lost = []

    def measure(self, frame, *a, **k):
        if frame == 3:
            raise FloatingPointError("a pathological frame")
        return real(self, frame, *a, **k)

    real_lose = FilmReader.lose_track

    def lose(self):
        lost.append(1)
        real_lose(self)
        assert self.roundel is None and self.edge is None

    monkeypatch.setattr(FilmReader, "measure", measure)
    monkeypatch.setattr(FilmReader, "lose_track", lose)
    with caplog.at_level(logging.WARNING):
        s = extract_film(tmp_path / "film", tmp_path / "a.csv")
    assert s.n_usable == 5 and s.reasons == {"reader-error": 1} and lost == [1]
    assert any("FloatingPointError" in r.getMessage() and "frame 3" in r.getMessage() for r in caplog.records)
    # the store's track carries across it as across a dropped frame (only the roundel is searched afresh)
    monkeypatch.setattr(FilmReader, "measure", real)
    make_film(tmp_path / "gap", n=6, skip=(3,))
    g = extract_film(tmp_path / "gap", tmp_path / "b.csv").trajectory
    t = s.trajectory
    keep = t.frame != 3
    for col in ("tail_u_px", "tail_v_px", "length_px", "roundel_u_px"):
        assert np.max(np.abs(getattr(t, col)[keep] - getattr(g, col))) < 0.01, col


def test_frames_too_small_for_a_roundel_give_rows_not_a_crash(tmp_path):
    make_film(tmp_path / "film", n=1)
    (tmp_path / "film" / "frame_0001.png").unlink()
    for k in (1, 2, 3):
        cv2.imwrite(str(tmp_path / "film" / f"frame_{k:04d}.png"), np.full((10, 12, 3), 128, np.uint8))
    s = extract_film(tmp_path / "film", tmp_path / "a.csv")
    assert s.n_frames == 3 and s.n_usable == 0 and s.reasons == {"no-roundel": 3}
    assert not roundel.search_roundel(np.zeros((9, 15), np.float32))


def test_a_roundel_diameter_in_the_wrong_units_is_warned_of_and_the_store_still_found(tmp_path, caplog):
    make_film(tmp_path / "ok", n=5)
    make_film(tmp_path / "mm", n=5)
    toml = tmp_path / "mm" / "film.toml"
    toml.write_text(toml.read_text().replace("roundel_diameter_m = 0.75", "roundel_diameter_m = 750"))
    good = extract_film(tmp_path / "ok", tmp_path / "a.csv").trajectory
    with caplog.at_level(logging.WARNING):
        s = extract_film(tmp_path / "mm", tmp_path / "b.csv")
    warned = [r for r in caplog.records if "roundel_diameter_m = 750" in r.getMessage()]
    assert len(warned) == 1 and "check its units" in warned[0].getMessage()
    assert s.n_usable == 5                                   # (it had been a crash, then reader-error rows)
    assert np.max(np.abs(s.trajectory.length_px - good.length_px)) < 0.05


def test_a_frame_cropped_by_a_few_pixels_is_measured_as_the_same_scene(tmp_path):
    # scans cropped by hand differ by a few pixels: within 5 % the frame is the film's, and its
    # trajectory (relative to the roundel) is the uncropped frame's
    make_film(tmp_path / "film", n=6)
    make_film(tmp_path / "crop", n=6)
    f4 = tmp_path / "crop" / "frame_0004.png"
    img = cv2.imread(str(f4), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(f4), img[2:-1, 3:-2])                       # 635 x 477 of 640 x 480
    a = extract_film(tmp_path / "film", tmp_path / "a.csv").trajectory
    b = extract_film(tmp_path / "crop", tmp_path / "b.csv").trajectory
    assert b.usable.all()
    assert abs(b.tail_u_px[3] - (a.tail_u_px[3] - 3)) < 0.02 and abs(b.tail_v_px[3] - (a.tail_v_px[3] - 2)) < 0.02
    for col, tol in (("x_m", 2e-4), ("z_m", 2e-4), ("theta_deg", 0.01)):
        assert np.max(np.abs(getattr(a, col) - getattr(b, col))) < tol, col
