"""Bad input at the command line: one line on stderr, exit status 2, no result written."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dropfilm.cli import main
from tests.helpers.standin import make_film


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("dropfilm: error: ")
    return err[0]


def _nothing_written(out: Path) -> None:
    assert not out.exists() or not any(out.iterdir()), sorted(out.rglob("*"))


@pytest.fixture
def film(standin_film) -> Path:
    return standin_film


def test_missing_folder(tmp_path, capsys):
    out = tmp_path / "out"
    for argv, words in ((["run", str(tmp_path / "nope"), "-o", str(out)], "no such film folder"),
                        (["batch", str(tmp_path / "nope"), "-o", str(out)], "no such folder"),
                        (["report", str(tmp_path / "nope")], "no such output folder")):
        assert main(argv) == 2
        assert words in _one_error_line(capsys)
        _nothing_written(out)


def test_folder_without_frames(tmp_path, film, capsys):
    for f in film.glob("*.png"):
        f.unlink()
    out = tmp_path / "out"
    assert main(["run", str(film), "-o", str(out)]) == 2
    assert "no frame images" in _one_error_line(capsys)
    _nothing_written(out)


def test_film_toml_missing_or_wrong(tmp_path, film, capsys):
    out = tmp_path / "out"
    good = (film / "film.toml").read_text()
    (film / "film.toml").unlink()
    assert main(["run", str(film), "-o", str(out)]) == 2
    assert "film.toml not found" in _one_error_line(capsys)
    for bad, words in ((good.replace("mass_kg = 199.5", "mass_kg = -1"), "mass_kg: must be positive"),
                       (good.replace("[flight]", "[flihgt]"), "unknown section [flihgt]"),
                       (good + "\nthis is = = not toml\n", "not valid TOML")):
        (film / "film.toml").write_text(bad)
        assert main(["run", str(film), "-o", str(out)]) == 2
        line = _one_error_line(capsys)
        assert words in line and "film.toml" in line
        _nothing_written(out)
    # a second, good film does not let the bad one through
    other = make_film(tmp_path / "other", 3, seed=1)
    assert main(["run", str(other), str(film), "-o", str(out)]) == 2
    _one_error_line(capsys)
    _nothing_written(out)


def test_output_not_writable(tmp_path, film, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for argv in (["run", str(film), "-o", str(blocker / "out")], ["run", str(film), "-o", str(blocker)],
                 ["batch", str(film), "-o", str(blocker / "out")]):
        assert main(argv) == 2
        line = _one_error_line(capsys)
        assert "not writable" in line or "not a folder" in line
    assert blocker.read_text() == "not a folder"
    if os.geteuid() != 0:          # root writes into read-only folders, so only a user can check this
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert main(["run", str(film), "-o", str(ro / "out")]) == 2
            assert "not writable" in _one_error_line(capsys)
        finally:
            ro.chmod(0o700)


def test_unknown_scenario(tmp_path, capsys):
    import synth  # noqa: F401
    out = tmp_path / "out"
    assert main(["synth", str(out), "--scenario", "no-such-scenario"]) == 2
    assert "no-such-scenario" in _one_error_line(capsys)
    _nothing_written(out)


def test_console_script_bad_input(tmp_path):
    exe = shutil.which("dropfilm", path=str(Path(sys.executable).parent))
    argv = [exe] if exe else [sys.executable, "-m", "dropfilm"]
    out = tmp_path / "out"
    proc = subprocess.run(argv + ["run", str(tmp_path / "missing"), "-o", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no such film folder" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


def test_diagnose_workers_below_one(tmp_path, capsys):
    out = tmp_path / "diagnosis.json"
    assert main(["diagnose", str(tmp_path / "t.csv"), "-o", str(out), "--workers", "0"]) == 2
    assert "--workers must be at least 1" in _one_error_line(capsys)
    assert not out.exists()
