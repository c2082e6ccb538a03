"""batch's search of ROOT (issue 27, finding 8): symlinked film folders are followed, a folder of
frames without a film.toml is reported ("skipped: no film.toml"), and the summary ends with how many
folders were skipped and why. Measured with the stand-in reader (tests/helpers/standin.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dropfilm.batch import batch_command, read_batch_csv
from dropfilm.cli import main
from tests.helpers.standin import SPEC, make_film


def test_symlinked_film_folders_are_followed(tmp_path):
    store = tmp_path / "store"
    make_film(store / "drop-a", 3, seed=1)
    make_film(store / "drop-b", 3, seed=2)
    root = tmp_path / "root"
    root.mkdir()
    (root / "a").symlink_to(store / "drop-a", target_is_directory=True)
    (root / "b").symlink_to(store / "drop-b", target_is_directory=True)
    text, failed = batch_command(root, tmp_path / "out", workers=1, progress=False, extractor=SPEC)
    assert failed == 0, text
    rows = read_batch_csv(tmp_path / "out" / "batch.csv")
    assert [(r["film"], r["status"]) for r in rows] == [("a", "done"), ("b", "done")]
    assert (tmp_path / "out" / "a" / "trajectory.csv").is_file()
    assert len(text.splitlines()) == 1                        # nothing passed over: nothing more said


def test_frames_without_film_toml_are_reported_with_a_count_at_the_end(tmp_path):
    root = tmp_path / "root"
    make_film(root / "good", 3, seed=1)
    orphan = make_film(root / "orphan", 3, seed=2)
    (orphan / "film.toml").unlink()
    (root / "notes").mkdir()                                  # a folder of no frames: not a film, not said
    (root / "notes" / "readme.txt").write_text("x")
    (root / "loop").symlink_to(root, target_is_directory=True)   # a link back up: searched once
    text, failed = batch_command(root, tmp_path / "out", workers=1, progress=False, extractor=SPEC)
    assert failed == 0
    lines = text.splitlines()
    assert f"  skipped {root / 'orphan'}: no film.toml" in lines
    assert not any("notes" in ln for ln in lines)
    assert lines[-1].startswith("skipped 2 folder(s): ") and "1 no film.toml" in lines[-1], lines
    assert [r["film"] for r in read_batch_csv(tmp_path / "out" / "batch.csv")] == ["good"]


def test_an_unreadable_folder_is_reported(tmp_path, monkeypatch):
    root = tmp_path / "root"
    make_film(root / "good", 3, seed=1)
    from dropfilm.batch import find_film_folders
    locked = root / "locked"
    locked.mkdir()
    locked.chmod(0)
    if os.geteuid() == 0:
        # root lists a folder of mode 000 (CI runs as root): the listing's refusal is what an unprivileged
        # user meets, EACCES from the directory scan that os.walk makes
        real = os.scandir

        def scandir(path="."):
            if os.path.abspath(os.fspath(path)) == str(locked):
                raise PermissionError(13, "Permission denied", os.fspath(path))
            return real(path)
        monkeypatch.setattr(os, "scandir", scandir)
    try:
        films, skipped = find_film_folders(root)
        assert films == [root / "good"]
        assert [(p, r.split(" (")[0]) for p, r in skipped] == [(locked, "unreadable")]
        assert "Permission denied" in skipped[0][1]
    finally:
        locked.chmod(0o700)


def test_a_root_of_frames_without_film_toml_names_them(tmp_path, capsys):
    root = tmp_path / "root"
    orphan = make_film(root / "scans", 3, seed=2)
    (orphan / "film.toml").unlink()
    assert main(["batch", str(root), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no film folders" in err[0] and "scans: no film.toml" in err[0], err
    assert not (tmp_path / "out").exists()


def test_the_film_names_are_the_links_names(tmp_path):
    from dropfilm.batch import film_name, find_film_folders
    target = make_film(tmp_path / "elsewhere" / "x", 2, seed=0)
    root = tmp_path / "root"
    root.mkdir()
    (root / "link").symlink_to(target, target_is_directory=True)
    assert film_name(root, root / "link") == "link"
    assert film_name(root, root) == "root"
    assert Path(find_film_folders(root)[0][0]) == root / "link"


def interrupted_extract(film_dir, out_csv, **kw):
    """An extractor stopped part-way, as by Ctrl-C: its CSV's temporary file begun, not renamed."""
    Path(out_csv).with_name(f".{Path(out_csv).name}.123.part").write_text("frame,t_s\n1,")
    raise KeyboardInterrupt


def test_a_rerun_stopped_during_extraction_keeps_the_previous_output_and_manifest(tmp_path):
    import pytest
    from dropfilm.batch import FilmJob, extract_one, fingerprint, previous_result
    from tests.helpers.standin import SPEC, make_film
    film = make_film(tmp_path / "root" / "a", 3, seed=0)
    out = tmp_path / "out"
    job = FilmJob("a", str(film), str(out / "a"), fingerprint(film), SPEC)
    assert extract_one(job, str(out)).status == "done"
    before = {p.name: p.read_bytes() for p in (out / "a").iterdir()}
    stopped = FilmJob("a", str(film), str(out / "a"), fingerprint(film), "tests.pipeline.test_batch_folders:interrupted_extract")
    with pytest.raises(KeyboardInterrupt):
        extract_one(stopped, str(out))
    after = {p.name: p.read_bytes() for p in (out / "a").iterdir() if not p.name.endswith(".part")}
    assert after == before                    # the previous trajectory.csv and its manifest, untouched
    assert previous_result(job, out).status == "skipped"     # and still vouched for
