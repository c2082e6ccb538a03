"""``dropfilm inspect`` and extract's failure summary.

inspect measures a film's frames in order up to one and draws what the reader found there
(inspect.png, decoded here) and lists its candidates and measurement (stdout, inspect.txt). A film
made to fail (half its frames blanked to a flat grey: no roundel there) gets, from extract, the
reasons with their counts, the best rejected candidates, inspect.png beside the CSV and the plain
verdict; from run, the same in the report. Films: a rendered 8-frame 640 x 480 clean-b.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from dropfilm.cli import main
from dropfilm.config import Hint
from dropfilm.extract import MeasuredFrame, extract_film, film_config
from dropfilm.inspect import (ACCEPTED_COLOUR, BEST_REJECTED_COLOUR, HINT_COLOUR, REJECTED_COLOUR, RejectionWatch,
                              draw_inspection, inspection_text, measure_until, unfit_report)
from dropfilm.locate.candidates import Candidate
from dropfilm.locate.track import FrameResult
from dropfilm.trajectory import FrameMeasurement, read_trajectory_csv


@pytest.fixture(scope="module")
def film(small_clean_b_film) -> Path:
    return small_clean_b_film


@pytest.fixture(scope="module")
def failing(film, tmp_path_factory) -> Path:
    """The film with frames 1-4 blanked to flat grey: 4 of 8 usable, the first frame not usable is 1."""
    d = tmp_path_factory.mktemp("failing") / "blanked"
    shutil.copytree(film, d)
    for p in sorted(d.glob("frame_*.png"))[:4]:
        img = cv2.imread(str(p))
        img[:] = 128
        cv2.imwrite(str(p), img)
    return d


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("dropfilm: error: ")
    return err[0]


def test_inspect_draws_the_frame_and_lists_what_the_reader_found(film, tmp_path, capsys):
    out = tmp_path / "look"
    assert main(["inspect", str(film), "--frame", "3", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    img = cv2.imread(str(out / "inspect.png"))
    assert img is not None and img.ndim == 3
    assert img.shape[1] >= 2 * 640 and img.shape[0] > 2 * 480      # the 640 x 480 frame at 2x, insets below
    assert "frame 3 (frame_0003.png)" in text and "the 2 frame(s) before it measured first" in text
    assert "roundel: centre" in text and "store: tail" in text and "aircraft edge" in text
    assert "candidates" in text and "usable: yes" in text and "sigmas: tail" in text
    assert (out / "inspect.txt").read_text() == text[:text.rindex("\nwrote ")] + "\n"
    # the candidate list is the reader's, one describe() line each (none recorded: said so)
    mf, n_before = measure_until(film, film_config(film), 3)
    assert n_before == 2
    cands = mf.result.candidates
    for c in cands:
        assert c.describe() in text
    if not cands:
        assert "none recorded" in text


def test_inspect_default_frame_is_the_first(film, tmp_path, capsys):
    assert main(["inspect", str(film), "-o", str(tmp_path / "o"), "-q"]) == 0
    assert "frame 1 (frame_0001.png)" in capsys.readouterr().out
    assert cv2.imread(str(tmp_path / "o" / "inspect.png")) is not None


def test_inspect_bad_input_is_one_line_and_exit_2(film, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    cases = [([str(tmp_path / "nothere"), "-o", str(tmp_path / "o")], "no such film folder"),
             ([str(tmp_path / "afile"), "-o", str(tmp_path / "o")], "not a folder"),
             ([str(film), "--frame", "9", "-o", str(tmp_path / "o")], "no such frame"),
             ([str(film), "--frame", "three", "-o", str(tmp_path / "o")], "frame number"),
             ([str(film), "-o", str(tmp_path / "afile")], "is a file")]
    for args, words in cases:
        assert main(["inspect", *args]) == 2
        assert words in _one_error_line(capsys)
    assert not (tmp_path / "o").exists()


def test_inspect_help_explains_the_options(capsys):
    with pytest.raises(SystemExit):
        main(["inspect", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--frame N" in out and "default: the film's first frame" in out and "inspect.png" in out
    assert "inspect.txt" in out and "candidate" in out


def _frame_with_candidates() -> MeasuredFrame:
    """A grey frame whose (made-up) result has an accepted and two rejected store candidates and a
    rejected roundel candidate, and no fits: what the drawing and the watch must show."""
    cands = (Candidate("store", 100.0, 200.0, 150.0, 0.9, True, "", 5.0, 8.0),
             Candidate("store", 300.0, 300.0, 120.0, 0.6, False, "weaker", -10.0, 7.0),
             Candidate("store", 300.0, 100.0, 120.0, 0.3, False, "size-prior", 10.0, 7.0),
             Candidate("roundel", 500.0, 80.0, 40.0, 0.4, False, "fit-failed"))
    m = FrameMeasurement(frame=5, file="frame_0005.png", reason="no-store")
    return MeasuredFrame(5, "frame_0005.png", m, FrameResult(m, None, None, None, cands),
                         image=np.full((480, 640), 0.5, np.float32))


def _has(img, colour) -> bool:
    return bool(np.any(np.all(img == np.array(colour, np.uint8), axis=-1)))


def test_every_candidate_is_drawn_by_its_verdict_and_listed():
    mf = _frame_with_candidates()
    img = draw_inspection(mf, None, film="made-up")
    for colour in (ACCEPTED_COLOUR, BEST_REJECTED_COLOUR, REJECTED_COLOUR):
        assert _has(img, colour), colour
    text = inspection_text(mf, None, film="made-up", n_before=4)
    assert "candidates (4):" in text and "usable: no (no-store)" in text
    for c in mf.result.candidates:
        assert c.describe() in text
    # a hint on its frame is drawn too
    cfg = film_config(Path(__file__).resolve().parents[2] / "fixtures" / "clean-a")
    hinted = replace(cfg, hint=Hint(frame=5, tail_px=(100.0, 200.0), nose_px=(250.0, 210.0)))
    assert _has(draw_inspection(mf, hinted, film="made-up"), HINT_COLOUR)


def test_the_watch_keeps_the_best_rejected_of_each_kind_and_the_first_frame_turned_down():
    w = RejectionWatch()
    good = FrameMeasurement(frame=4)
    w(MeasuredFrame(4, "f4", good, FrameResult(good, None, None, None, (
        Candidate("store", 1.0, 1.0, 100.0, 0.5, False, "weaker", 0.0, 5.0),)), image=np.zeros((4, 4), np.float32)))
    assert w.first is None and w.best["store"][0] == 4
    w(_frame_with_candidates())
    assert w.first is not None and w.first.frame == 5
    assert w.best["store"][0] == 5 and w.best["store"][1].score == 0.6       # the best rejected, not the accepted
    assert w.best["roundel"][1].score == 0.4
    w(MeasuredFrame(6, "f6", FrameMeasurement(frame=6, reason="no-roundel"), None, image=np.zeros((4, 4), np.float32)))
    assert w.first.frame == 5                                                  # the first stays


def test_extract_on_a_failing_film_says_why_draws_it_and_says_unfit(failing, tmp_path, capsys):
    csv = tmp_path / "out" / "trajectory.csv"
    assert main(["extract", str(failing), "-o", str(csv), "-q"]) == 0
    cap = capsys.readouterr()
    assert cap.out.count("\n") == 1 and "8 frames, 4 usable" in cap.out       # the normal line, as before
    err = cap.err
    assert "unfit for identification" in err and "only 4 of 8 frames usable" in err
    assert "not usable: no-roundel 4" in err
    assert "best rejected roundel candidate:" in err and "best rejected store candidate:" in err
    assert "first frame not usable: 1 (frame_0001.png: no-roundel)" in err
    assert read_trajectory_csv(csv).usable.sum() == 4                          # the CSV is written all the same
    img = cv2.imread(str(csv.parent / "inspect.png"))
    assert img is not None and img.shape[1] >= 1280
    txt = (csv.parent / "inspect.txt").read_text()
    assert txt.startswith(err.strip().splitlines()[0]) and "frame 1 (frame_0001.png)" in txt
    assert "in the trajectory: not usable (no-roundel)" in txt


def test_a_fit_film_writes_no_failure_summary(film, tmp_path, capsys):
    csv = tmp_path / "t.csv"
    s = extract_film(film, csv)
    assert s.unfit is None and s.unfit_text() == ""
    assert not (tmp_path / "inspect.png").exists() and not (tmp_path / "inspect.txt").exists()


def test_a_frame_the_reduction_turned_down_is_measured_again_to_draw_it(film, tmp_path):
    """The first frame not usable may be one the reader measured and the length gate rejected: it is
    measured again with the frames before it (the watch holds only the frames the reader turned down)."""
    cfg = film_config(film)
    csv = tmp_path / "t.csv"
    s = extract_film(film, csv)
    traj = s.trajectory
    traj.usable[1:] = False
    traj.reason[1:] = "length-gate"
    rep = unfit_report(film, csv, traj, cfg, RejectionWatch())
    assert rep.frame == 2 and rep.reason == "length-gate"
    assert cv2.imread(str(tmp_path / "inspect.png")) is not None
    text = (tmp_path / "inspect.txt").read_text()
    assert "not usable (length-gate)" in text and "usable: yes" in text      # the reader measured it
    assert "the 1 frame(s) before it measured first" in text


def test_run_on_a_failing_film_puts_the_summary_and_drawing_in_the_report(failing, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(failing), "-o", str(out), "--no-diagnose", "-q"]) == 2
    line = _one_error_line(capsys)
    assert "unfit for identification" in line and "report.html" in line
    html = (out / "report.html").read_text()
    assert "This trajectory is unfit for identification" in html and "not usable: no-roundel 4" in html
    assert 'id="fig-inspect-blanked"' in html and "data:image/png;base64," in html
    assert (out / "inspect.png").is_file()
