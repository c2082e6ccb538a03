"""Inputs a search for what breaks the command line found: output paths that cannot be written (found
before any work), names that collide, files given twice, spreadsheet CSVs, clocks that are not the
film's, a batch with one unreadable film, a model that does not reach the whole drop, and failures
no check foresaw (one line, exit 1; the traceback with --verbose)."""

from __future__ import annotations

import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dropfilm.cli import main
from dropfilm.errors import InputError
from tests.helpers.standin import SPEC, make_film

ROOT = Path(__file__).resolve().parents[2]
DROP = ROOT / "fixtures" / "trajectories" / "drop1"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("dropfilm: error: ")
    return err[0]


def _must_not_run(*a, **k):
    raise AssertionError("the work started before the output path was checked")


@pytest.fixture
def film(standin_film) -> Path:
    return standin_film


@pytest.fixture
def drop(tmp_path) -> Path:
    d = tmp_path / "drop1"
    shutil.copytree(DROP, d)
    return d / "trajectory.csv"


def test_extract_output_paths_are_checked_before_measuring(tmp_path, film, capsys, monkeypatch):
    import dropfilm.extract
    monkeypatch.setattr(dropfilm.extract, "extract_film", _must_not_run)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "outdir").mkdir()
    cases = [(["-o", str(tmp_path / "outdir")], "is a folder"),
             (["-o", str(tmp_path / "afile" / "t.csv")], "is a file, not a folder"),
             (["-o", str(tmp_path / "ok" / "t.csv"), "--overlays", str(tmp_path / "afile")], "is a file"),
             (["-o", str(tmp_path / "ok" / "t.csv"), "--overlays", str(tmp_path / "afile" / "sub")], "is a file")]
    for opts, words in cases:
        assert main(["extract", str(film), *opts]) == 2
        assert words in _one_error_line(capsys)


def test_identify_and_diagnose_output_paths_are_checked_before_fitting(tmp_path, drop, capsys, monkeypatch):
    import dropfilm.diagnose
    import dropfilm.identify
    monkeypatch.setattr(dropfilm.identify, "identify_command", _must_not_run)
    monkeypatch.setattr(dropfilm.diagnose, "diagnose_command", _must_not_run)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "outdir").mkdir()
    for cmd in ("identify", "diagnose"):
        for out, words in ((tmp_path / "outdir", "is a folder"), (tmp_path / "afile" / "r.json", "is a file")):
            assert main([cmd, str(drop), "-o", str(out)]) == 2
            assert words in _one_error_line(capsys)
    assert main(["identify", str(drop), "-o", str(tmp_path / "ok.json"), "--per-frame", str(tmp_path / "outdir")]) == 2
    assert "--per-frame" in _one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "drop1", "outdir"]     # no stray per-frame file


def test_run_names_stay_unique_and_a_film_given_twice_is_refused(tmp_path, film):
    from dropfilm.pipeline import film_names, run_command
    assert film_names([Path("p/a"), Path("q/a"), Path("r/a-2"), Path("s/a")]) == ["a", "a-2", "a-2-2", "a-3"]
    with pytest.raises(InputError, match="same film"):
        run_command([film, tmp_path / "film" / ".." / "film"], tmp_path / "out", progress=False, diagnose=False)
    assert not (tmp_path / "out").exists()


def test_run_refuses_a_file_where_a_films_folder_goes(tmp_path, film, capsys):
    other = make_film(tmp_path / "other", 3, seed=1)
    out = tmp_path / "out"
    out.mkdir()
    (out / "film").write_text("in the way")
    assert main(["run", str(film), str(other), "-o", str(out), "--no-diagnose"]) == 2
    assert "is a file" in _one_error_line(capsys)


def test_spreadsheet_csv_with_a_bom_and_a_header_with_a_column_twice(tmp_path, drop):
    from dropfilm.trajectory import read_trajectory_csv
    text = drop.read_text(encoding="utf-8")
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    a, b = read_trajectory_csv(drop), read_trajectory_csv(tmp_path / "bom.csv")
    assert np.array_equal(a.frame, b.frame) and np.array_equal(a.x_m, b.x_m, equal_nan=True)
    head, rest = text.split("\n", 1)
    (tmp_path / "twice.csv").write_text(head + ",x_m\n" + "\n".join(r + ",0" for r in rest.splitlines()) + "\n")
    with pytest.raises(InputError, match="x_m appear more than once"):
        read_trajectory_csv(tmp_path / "twice.csv")


def test_film_toml_with_a_bom_is_read(tmp_path):
    from dropfilm.config import load_config
    p = tmp_path / "film.toml"
    p.write_bytes(b"\xef\xbb\xbf" + (DROP / "film.toml").read_bytes())
    assert load_config(p).film.frame_rate_hz == load_config(DROP / "film.toml").film.frame_rate_hz


def test_identify_refuses_the_same_file_twice_and_a_clock_that_is_not_the_films(tmp_path, drop, capsys):
    assert main(["identify", str(drop), str(drop.parent / ".." / "drop1" / "trajectory.csv"),
                 "-o", str(tmp_path / "i.json")]) == 2
    assert "same trajectory" in _one_error_line(capsys)
    lines = drop.read_text().splitlines()
    cols = lines[0].split(",")
    k = cols.index("t_s")
    shifted = [lines[0]]
    for row in lines[1:]:
        f = row.split(",")
        f[k] = repr(float(f[k]) + 3600.0)                  # another tracker's clock
        shifted.append(",".join(f))
    drop.write_text("\n".join(shifted) + "\n")
    assert main(["identify", str(drop), "-o", str(tmp_path / "i.json")]) == 2
    msg = _one_error_line(capsys)
    assert "release_frame and frame_rate_hz" in msg and "t_s" in msg
    assert not (tmp_path / "i.json").exists()


def test_batch_goes_on_past_a_film_it_cannot_read_or_write(tmp_path):
    from dropfilm.batch import batch_command
    root = tmp_path / "root"
    make_film(root / "good", 3, seed=0)
    bad = make_film(root / "dangling", 3, seed=1)
    (bad / "film.toml").unlink()
    (bad / "film.toml").symlink_to(tmp_path / "nowhere" / "film.toml")
    make_film(root / "deep" / "x", 3, seed=2)
    out = tmp_path / "out"
    (out / "deep").mkdir(parents=True)
    (out / "deep" / "x").write_text("a file where the film's output folder goes")
    text, n_failed = batch_command(root, out, workers=1, progress=False, extractor=SPEC)
    assert n_failed == 2, text
    assert "failed dangling" in text and "film.toml not found" in text
    assert "failed deep/x" in text and "cannot write the output folder" in text
    assert (out / "good" / "trajectory.csv").is_file() and (out / "batch.csv").is_file()


def test_diagnosis_of_a_model_that_does_not_reach_the_whole_drop_says_so():
    from dropfilm.diagnose import _finding
    nan_rms = {"x_m": math.nan, "z_m": 0.001, "theta_deg": math.nan}
    text = _finding([], [], {}, [], [], nan_rms, nan_rms, math.nan, math.nan)
    assert "does not re-simulate the whole drop" in text and "x, theta" in text
    assert "nan" not in text.lower().replace("tumbles", "")


def test_frame_numbers_beyond_float_precision_are_not_frames(tmp_path, caplog):
    import cv2
    from dropfilm.frames import list_frames
    img = np.zeros((8, 8), np.uint8)
    cv2.imwrite(str(tmp_path / "frame_0001.png"), img)
    cv2.imwrite(str(tmp_path / "frame_99999999999999999999.png"), img)
    with caplog.at_level(logging.WARNING):
        assert [f.frame for f in list_frames(tmp_path)] == [1]
    assert "frame_99999999999999999999.png" in caplog.text


def test_an_unforeseen_failure_is_one_line_and_exit_1_and_its_traceback_with_verbose(tmp_path, capsys, monkeypatch):
    import dropfilm.cli as cli

    def boom(args):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(cli, "_cmd_report", boom)
    assert main(["report", str(tmp_path)]) == 1
    msg = _one_error_line(capsys)
    assert "report failed (LinAlgError: SVD did not converge)" in msg and "--verbose" in msg
    with pytest.raises(np.linalg.LinAlgError):
        main(["report", str(tmp_path), "--verbose"])


def test_a_write_that_fails_after_the_checks_is_one_line(tmp_path, drop, capsys, monkeypatch):
    import dropfilm.trajectory as trajectory

    def full(path, text):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(trajectory, "atomic_write_text", full)
    import dropfilm.identify as identify_pkg
    monkeypatch.setattr(identify_pkg, "atomic_write_text", full, raising=False)
    rc = main(["identify", str(drop), "-o", str(tmp_path / "i.json")])
    assert rc == 2
    assert "No space left on device" in _one_error_line(capsys)


def test_a_single_films_drop_is_named_after_the_film_not_the_output_folder(tmp_path):
    import json
    from dropfilm.pipeline import run_command
    out = tmp_path / "my-run"
    run_command([ROOT / "fixtures" / "clean-a"], out, progress=False, diagnose=False)
    ident = json.loads((out / "identification.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert ident["films"] == [f["name"] for f in run["films"]] == ["clean-a"]
    assert {line.split(",")[0] for line in (out / "resim.csv").read_text().splitlines()[1:]} == {"clean-a"}
