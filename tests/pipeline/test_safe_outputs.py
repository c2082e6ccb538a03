"""Outputs never clobber inputs or devices (issue 27, findings 1, 2, 3's re-run, 4 and 7's full disk).

- ``-o`` that exists and is not a regular file (a device, a FIFO, a socket) is refused before any work,
  exit 2, one line; a symlink is written through to its target; ``-o -`` and ``-o /dev/stdout`` put the
  result on standard output (the summary on stderr) and never replace /dev/stdout.
- an output onto a film's film.toml or frames, or a run's OUT that is a film folder, is refused.
- atomic writes keep the mode the umask gives a new file, or the existing file's mode.
- a re-run replaces the previous run's records only once its own are all written.
- a full disk names the file being written.

The command line runs with a stand-in frame reader (tests/helpers/standin.py): these are checks of
paths and files, not of measurement.
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from dropfilm.cli import main
from dropfilm.trajectory import atomic_write_text, read_trajectory_csv
from tests.helpers.standin import extract_film as standin_extract
from tests.helpers.standin import make_film

ROOT = Path(__file__).resolve().parents[2]
DROP = ROOT / "fixtures" / "trajectories" / "drop1"


class _Summary:
    def __init__(self, s, film, out):
        self.n_frames, self.n_usable, self.trajectory = s.n_frames, s.n_usable, s.trajectory
        self.film, self.output = film, out

    def text(self) -> str:
        return f"{self.film}: {self.n_frames} frames, {self.n_usable} usable -> {self.output}"

    def unfit_text(self) -> str:
        return ""


def _fake_extract(film_dir, out_csv, **kw):
    """dropfilm.extract.extract_film's signature, the stand-in's measurement."""
    return _Summary(standin_extract(film_dir, out_csv), film_dir, out_csv)


def _must_not_run(*a, **k):
    raise AssertionError("the work started before the output path was checked")


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("dropfilm: error: ")
    return err[0]


@pytest.fixture
def film(tmp_path) -> Path:
    return make_film(tmp_path / "film", 4, seed=0)


@pytest.fixture
def fake_extract(monkeypatch):
    import dropfilm.extract
    monkeypatch.setattr(dropfilm.extract, "extract_film", _fake_extract)


# ------------------------------------------------------------------ 1: devices, FIFOs, sockets, links, stdout
def test_an_output_that_is_not_a_regular_file_is_refused_before_any_work(tmp_path, film, capsys, monkeypatch):
    import dropfilm.diagnose
    import dropfilm.extract
    import dropfilm.identify
    for mod, name in ((dropfilm.extract, "extract_film"), (dropfilm.identify, "identify_command"),
                      (dropfilm.diagnose, "diagnose_command")):
        monkeypatch.setattr(mod, name, _must_not_run)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    sock_path = tmp_path / "sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(str(sock_path))
    try:
        targets = [(fifo, "FIFO"), (sock_path, "socket")]
        if Path("/dev/full").exists():
            targets.append((Path("/dev/full"), "character device"))
        for target, words in targets:
            assert main(["extract", str(film), "-o", str(target)]) == 2
            line = _one_error_line(capsys)
            assert words in line and str(target) in line
            for cmd in ("identify", "diagnose"):
                assert main([cmd, str(DROP / "trajectory.csv"), "-o", str(target)]) == 2
                assert words in _one_error_line(capsys)
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and stat.S_ISSOCK(os.lstat(sock_path).st_mode)
        if Path("/dev/full").exists():
            assert stat.S_ISCHR(os.lstat("/dev/full").st_mode)
    finally:
        sock.close()


def test_a_symlink_output_is_written_through_to_its_target(tmp_path, film, capsys, fake_extract):
    target = tmp_path / "results" / "target.csv"
    target.parent.mkdir()
    target.write_text("old\n")
    target.chmod(0o640)
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    assert main(["extract", str(film), "-o", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert len(read_trajectory_csv(target)) == 4
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    # a dangling link: its target is made, as cp makes it
    dangling = tmp_path / "dangling.csv"
    dangling.symlink_to(tmp_path / "results" / "new.csv")
    assert main(["extract", str(film), "-o", str(dangling)]) == 0
    assert dangling.is_symlink() and len(read_trajectory_csv(tmp_path / "results" / "new.csv")) == 4
    # a symlink loop is refused, naming it
    loop = tmp_path / "loop.csv"
    loop.symlink_to(loop)
    assert main(["extract", str(film), "-o", str(loop)]) == 2
    assert str(loop) in _one_error_line(capsys)


def test_dash_writes_the_csv_to_stdout_and_the_summary_to_stderr(tmp_path, film, capsys, fake_extract, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["extract", str(film), "-o", str(tmp_path / "file.csv")]) == 0
    in_file = (tmp_path / "file.csv").read_text()
    capsys.readouterr()
    assert main(["extract", str(film), "-o", "-"]) == 0
    got = capsys.readouterr()
    assert got.out == in_file                           # the same bytes as the file, nothing else
    assert "4 frames, 4 usable" in got.err
    assert not (tmp_path / "-").exists()


def test_identify_to_stdout_writes_the_json_there(tmp_path, capsys, monkeypatch):
    import json

    import dropfilm.identify as ident_mod

    class _Ident:
        def to_dict(self):
            return {"coefficients": {"CL0": 0.1}}

        def per_frame_csv(self):
            return "film,frame\n"

    monkeypatch.setattr(ident_mod, "identify", lambda drops, method, correlated=False: _Ident())
    monkeypatch.setattr(ident_mod, "summary_text", lambda ident, output: f"summary -> {output}")
    monkeypatch.chdir(tmp_path)
    assert main(["identify", str(DROP / "trajectory.csv"), "-o", "-"]) == 0
    got = capsys.readouterr()
    assert json.loads(got.out)["coefficients"] == {"CL0": 0.1}
    assert "summary" in got.err and "summary" not in got.out
    assert list(tmp_path.iterdir()) == []               # no per-frame CSV named after "-"
    assert main(["identify", str(DROP / "trajectory.csv"), "-o", "-", "--per-frame", "/dev/stdout"]) == 2
    assert "both to standard output" in _one_error_line(capsys)


_DEV_STDOUT_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
import dropfilm.extract
from tests.pipeline import test_safe_outputs
dropfilm.extract.extract_film = test_safe_outputs._fake_extract
from dropfilm.cli import main
sys.exit(main(["extract", {film!r}, "-o", "/dev/stdout"]))
"""


@pytest.mark.skipif(not os.path.islink("/dev/stdout"), reason="needs /dev/stdout as a link to /proc/self/fd/1")
def test_dev_stdout_is_written_to_never_replaced(tmp_path, film):
    before = os.readlink("/dev/stdout")
    code = _DEV_STDOUT_SCRIPT.format(root=str(Path(__file__).resolve().parents[2]), film=str(film))
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           cwd=tmp_path)
        assert os.path.islink("/dev/stdout") and os.readlink("/dev/stdout") == before
    finally:
        if not os.path.islink("/dev/stdout"):          # (put the machine's link back if it was replaced)
            tmp = "/dev/.stdout-restore"
            os.symlink(before, tmp)
            os.replace(tmp, "/dev/stdout")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("frame,t_s,usable,") and len(r.stdout.splitlines()) == 5
    assert "4 frames, 4 usable" in r.stderr


# ------------------------------------------------------------------ 2: outputs onto the inputs
def test_an_output_onto_the_films_own_files_is_refused(tmp_path, film, capsys, monkeypatch):
    import dropfilm.extract
    monkeypatch.setattr(dropfilm.extract, "extract_film", _must_not_run)
    toml = (film / "film.toml").read_bytes()
    frame = (film / "frame_0002.png").read_bytes()
    link = tmp_path / "innocent.csv"
    link.symlink_to(film / "film.toml")
    for out in (film / "film.toml", film / "frame_0002.png", link, film / ".." / "film" / "film.toml"):
        assert main(["extract", str(film), "-o", str(out)]) == 2
        assert "input" in _one_error_line(capsys)
    assert (film / "film.toml").read_bytes() == toml and (film / "frame_0002.png").read_bytes() == frame
    assert main(["extract", str(film), "-o", str(tmp_path / "t.csv"), "--overlays", str(film)]) == 2
    assert "film folder" in _one_error_line(capsys)


def test_identify_and_diagnose_do_not_write_onto_their_inputs(tmp_path, capsys, monkeypatch):
    import dropfilm.diagnose
    import dropfilm.identify
    monkeypatch.setattr(dropfilm.identify, "identify_command", _must_not_run)
    monkeypatch.setattr(dropfilm.diagnose, "diagnose_command", _must_not_run)
    d = tmp_path / "drop1"
    shutil.copytree(DROP, d)
    for cmd in ("identify", "diagnose"):
        for out in (d / "trajectory.csv", d / "film.toml"):
            assert main([cmd, str(d / "trajectory.csv"), "-o", str(out)]) == 2
            assert "input" in _one_error_line(capsys)
    assert (d / "film.toml").read_bytes() == (DROP / "film.toml").read_bytes()


def test_run_and_batch_refuse_an_out_that_is_a_film_folder(tmp_path, capsys, monkeypatch):
    import dropfilm.pipeline
    monkeypatch.setattr(dropfilm.pipeline, "extract_stage", _must_not_run)
    a = make_film(tmp_path / "films" / "a", 3, seed=1)
    b = make_film(tmp_path / "films" / "b", 3, seed=2)
    b_toml = (b / "film.toml").read_bytes()
    b_files = sorted(p.name for p in b.iterdir())
    cases = [["run", str(a), "-o", str(a)],                       # into itself
             ["run", str(a), "-o", str(b)],                       # into another film
             ["run", str(a), str(b), "-o", str(tmp_path / "films")],   # OUT/a is film a
             ["batch", str(tmp_path / "films"), "-o", str(tmp_path / "films")],
             ["batch", str(a), "-o", str(b)]]
    for argv in cases:
        assert main(argv) == 2, argv
        line = _one_error_line(capsys)
        assert "film folder" in line, line
    assert (b / "film.toml").read_bytes() == b_toml and sorted(p.name for p in b.iterdir()) == b_files
    # a folder of film.toml alone is a film folder too; a previous run's OUT (its copy of film.toml
    # beside run.json, or the same bytes as the film's) is not
    other = tmp_path / "other"
    other.mkdir()
    (other / "film.toml").write_text((a / "film.toml").read_text() + "\n# another store\n")
    assert main(["run", str(a), "-o", str(other)]) == 2
    assert "film.toml" in _one_error_line(capsys)
    from dropfilm.batch import foreign_film_folder
    prev = tmp_path / "prev"
    prev.mkdir()
    shutil.copy(a / "film.toml", prev / "film.toml")
    assert foreign_film_folder(prev, [a / "film.toml"]) is None
    (prev / "film.toml").write_text("changed")
    (prev / "run.json").write_text("{}")
    assert foreign_film_folder(prev, [a / "film.toml"]) is None


# ------------------------------------------------------------------ 4: modes
@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o002, 0o664)])
def test_atomic_writes_keep_the_umask_mode_or_the_files_own(tmp_path, mask, expected, film, fake_extract):
    from dropfilm.trajectory import atomic_write_bytes
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "new.txt", "x")
        atomic_write_bytes(tmp_path / "new.bin", b"x")
        assert main(["extract", str(film), "-o", str(tmp_path / "t.csv")]) == 0
        for name in ("new.txt", "new.bin", "t.csv"):
            assert stat.S_IMODE((tmp_path / name).stat().st_mode) == expected, name
        (tmp_path / "kept.txt").write_text("old")
        (tmp_path / "kept.txt").chmod(0o604)
        atomic_write_text(tmp_path / "kept.txt", "new")
        assert stat.S_IMODE((tmp_path / "kept.txt").stat().st_mode) == 0o604
        assert (tmp_path / "kept.txt").read_text() == "new"
    finally:
        os.umask(old)


# ------------------------------------------------------------------ 3: a re-run replaces records only when ready
def _old_run(out: Path) -> dict:
    from dropfilm.pipeline import RUN_RECORDS
    out.mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir()
    files = {}
    for name in RUN_RECORDS + ("plots/trajectory.png",):
        (out / name).write_text(f"previous {name}\n")
        files[name] = f"previous {name}\n"
    return files


def test_a_rerun_stopped_before_its_records_are_ready_keeps_the_previous_ones(tmp_path, monkeypatch):
    import dropfilm.pipeline as pl
    film = make_film(tmp_path / "film", 3, seed=0)
    out = tmp_path / "out"
    old = _old_run(out)

    def fake_extract_stage(films, out, **kw):
        return [pl.FilmOutput("film", str(films[0]), "", 3, 3)]

    def killed(*a, **k):
        raise KeyboardInterrupt       # the user stops the run during the identification

    monkeypatch.setattr(pl, "extract_stage", fake_extract_stage)
    monkeypatch.setattr(pl, "identify_stage", killed)
    with pytest.raises(KeyboardInterrupt):
        pl.run_command([film], out, progress=False)
    for name, text in old.items():
        assert (out / name).read_text() == text, name
    assert not [p for p in out.iterdir() if p.name.startswith(".")]    # no temporary folder left


def test_records_are_published_together_and_the_previous_runs_extras_go(tmp_path):
    from dropfilm.pipeline import make_stage, publish_records, remove_stale_stages
    out = tmp_path / "out"
    _old_run(out)
    (out / "plots" / "old_only.png").write_text("x")
    stage = make_stage(out)
    for name in ("run.json", "identification.json", "per_frame.csv", "resim.csv", "report.html"):
        (stage / name).write_text(f"new {name}\n")
    (stage / "plots").mkdir()
    (stage / "plots" / "trajectory.png").write_text("new plot\n")
    publish_records(stage, out)
    assert (out / "run.json").read_text() == "new run.json\n"
    assert (out / "plots" / "trajectory.png").read_text() == "new plot\n"
    assert not (out / "diagnosis.json").exists() and not (out / "plots" / "old_only.png").exists()
    # a killed run's record folder (its process gone) is removed by the next run
    dead = out / ".dropfilm-run-999999999-abc"
    dead.mkdir()
    remove_stale_stages(out)
    assert not dead.exists() and stage.exists()


def _extract_writing(frames, *, stop=False):
    """An extract_film that writes its CSV (the stand-in's) and an overlay per frame of ``frames`` to the
    paths it is given, then stops as a user's Ctrl-C would (``stop``)."""
    def fake(film_dir, out_csv, *, overlays=None, progress=False, **kw):
        s = _Summary(standin_extract(film_dir, out_csv), film_dir, out_csv)
        Path(overlays).mkdir(parents=True, exist_ok=True)
        for k in frames:
            (Path(overlays) / f"overlay_{k:04d}.jpg").write_text(f"drawn {k} by {'stopped' if stop else 'this'} run")
        if stop:
            raise KeyboardInterrupt
        return s
    return fake


def test_a_rerun_stopped_during_extraction_keeps_the_previous_extraction(tmp_path, monkeypatch):
    import dropfilm.extract
    import dropfilm.pipeline as pl
    from dropfilm.batch import fingerprint
    film = make_film(tmp_path / "film", 3, seed=0)
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setattr(dropfilm.extract, "extract_film", _extract_writing([1, 2, 3]))
    pl.extract_stage([film], out, progress=False, reuse=False, workers=1)
    before = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert {"trajectory.csv", "extraction.json", "overlays/overlay_0003.jpg"} <= set(before)
    monkeypatch.setattr(dropfilm.extract, "extract_film", _extract_writing([1], stop=True))
    with pytest.raises(KeyboardInterrupt):
        pl.extract_stage([film], out, progress=False, reuse=False, workers=1)
    after = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before                       # nothing deleted, nothing half-written in its place
    assert not [p for p in out.iterdir() if p.name.startswith(".")]    # no temporary folder left
    # a re-run that completes replaces them, and an overlay it did not draw goes with the old extraction
    monkeypatch.setattr(dropfilm.extract, "extract_film", _extract_writing([1, 2]))
    pl.extract_stage([film], out, progress=False, reuse=False, workers=1)
    assert (out / "overlays" / "overlay_0001.jpg").read_text() == "drawn 1 by this run"
    assert not (out / "overlays" / "overlay_0003.jpg").exists()
    assert pl.reusable_extraction(out, pl.FilmOutput("film", str(film.resolve()), ""), fingerprint(film)) is not None


# ------------------------------------------------------------------ 7: a full disk names the file
def test_a_full_disk_names_the_file_being_written(tmp_path, film, capsys, fake_extract, monkeypatch):
    import dropfilm.trajectory as tr

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(tr.os, "fsync", full)
    out = tmp_path / "t.csv"
    assert main(["extract", str(film), "-o", str(out)]) == 2
    line = _one_error_line(capsys)
    assert str(out) in line and "No space left on device" in line
    assert not out.exists() and not list(tmp_path.glob(".t.csv.*"))


# ------------------------------------------------------------------ 7: every message names the file at fault
@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_an_output_folder_where_no_file_can_be_made_names_the_output(film, capsys, monkeypatch):
    import dropfilm.extract
    monkeypatch.setattr(dropfilm.extract, "extract_film", _must_not_run)
    assert main(["extract", str(film), "-o", "/proc/t.csv"]) == 2
    line = _one_error_line(capsys)
    assert "/proc/t.csv" in line and "not writable" in line


def test_symlink_loops_are_named_as_such(tmp_path, capsys):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    for argv in (["extract", str(loop), "-o", str(tmp_path / "t.csv")], ["run", str(loop), "-o", str(tmp_path / "o")],
                 ["batch", str(loop), "-o", str(tmp_path / "o")],
                 ["identify", str(loop / "trajectory.csv"), "-o", str(tmp_path / "i.json")],
                 ["run", str(make_film(tmp_path / "f2", 3, seed=1)), "-o", str(loop)],
                 ["batch", str(tmp_path / "f2"), "-o", str(loop)]):
        assert main(argv) == 2, argv
        line = _one_error_line(capsys)
        assert str(loop) in line and "symlink loop" in line, line
    film = make_film(tmp_path / "film", 3, seed=0)
    (film / "film.toml").unlink()
    (film / "film.toml").symlink_to(film / "film.toml")
    assert main(["run", str(film), "-o", str(tmp_path / "o")]) == 2
    line = _one_error_line(capsys)
    assert "film.toml" in line and "(OSError)" not in line and "symbolic links" in line


def test_a_csv_without_its_header_says_so(tmp_path, capsys):
    d = tmp_path / "drop"
    shutil.copytree(DROP, d)
    rows = (d / "trajectory.csv").read_text().splitlines()
    (d / "trajectory.csv").write_text("\n".join(rows[1:]) + "\n")
    assert main(["identify", str(d / "trajectory.csv"), "-o", str(tmp_path / "i.json")]) == 2
    line = _one_error_line(capsys)
    assert "trajectory.csv" in line and "not a header" in line and "more than once" not in line


def test_a_truncated_png_is_the_frames_reason_not_libpngs_chatter(capfd):
    from dropfilm.frames import read_frame
    capfd.readouterr()
    with pytest.raises(ValueError, match="truncated PNG"):
        read_frame(ROOT / "fixtures" / "damaged" / "frame_0007.png")
    got = capfd.readouterr()
    assert got.err == "" and got.out == ""           # (libpng printed "libpng error: Read Error" here)
    img = read_frame(ROOT / "fixtures" / "damaged" / "frame_0006.png")   # a whole frame decodes as before
    assert img.shape[:2] == (480, 640)
