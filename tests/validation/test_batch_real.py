"""dropfilm batch with the real frame reader on rendered films (bundled-style and damaged)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from dropfilm.batch import read_batch_csv
from dropfilm.cli import main
from dropfilm.trajectory import read_trajectory_csv
from tests.helpers.films import batch_root


def _rows(out):
    return {r["film"]: r for r in read_batch_csv(out / "batch.csv")}


def _outputs(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("trajectory.csv"))}


def test_batch_cli_real_films_then_rerun_does_nothing(tmp_path_factory, tmp_path, capsys):
    root = batch_root(tmp_path_factory, tmp_path / "root")
    out = tmp_path / "out"
    assert main(["batch", str(root), "-o", str(out), "--workers", "2", "-q"]) == 1   # some failed
    rows = _rows(out)
    assert {n: r["status"] for n, r in rows.items()} == {
        "drop_a": "done", "drop_b": "done", "archive/damaged": "done", "archive/broken": "failed"}
    assert "mass_kg" in rows["archive/broken"]["reason"]
    for name in ("drop_a", "drop_b"):
        assert int(rows[name]["frames"]) == 12 and int(rows[name]["frames_used"]) >= 8
    dmg = read_trajectory_csv(out / "archive" / "damaged" / "trajectory.csv")
    assert 12 not in dmg.frame and len(dmg) == 13                    # the dropped frame stays a gap
    assert dmg.reason[list(dmg.frame).index(7)] == "decode-error"   # the truncated file is reported
    assert "1 failed" in capsys.readouterr().out

    before = {p: p.stat().st_mtime_ns for p in out.rglob("trajectory.csv")}
    assert main(["batch", str(root), "-o", str(out), "--workers", "2", "-q"]) == 1
    assert {n: r["status"] for n, r in _rows(out).items() if n != "archive/broken"} == {
        "drop_a": "skipped", "drop_b": "skipped", "archive/damaged": "skipped"}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("trajectory.csv")} == before


def test_batch_killed_after_first_film_resumes_identically(tmp_path_factory, tmp_path):
    root = batch_root(tmp_path_factory, tmp_path / "root")
    ref = tmp_path / "reference"
    assert main(["batch", str(root), "-o", str(ref), "--workers", "1", "-q"]) == 1
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "dropfilm", "batch", str(root), "-o", str(out),
                             "--workers", "1", "-q"], process_group=0,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not [m for m in out.glob("**/manifest.json") if '"done"' in m.read_text()]:
            assert proc.poll() is None and time.monotonic() < deadline, "batch ended before the kill"
            time.sleep(0.02)
        time.sleep(0.3)                                   # into the next film (about 1 s each)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    manifests = {m.parent for m in out.glob("**/manifest.json")}
    assert 1 <= len(manifests) < 4 and not (out / "batch.csv").exists()
    for csv in out.rglob("trajectory.csv"):               # no output without its manifest
        assert csv.parent in manifests
    assert main(["batch", str(root), "-o", str(out), "--workers", "1", "-q"]) == 1
    statuses = [r["status"] for r in _rows(out).values()]
    assert "skipped" in statuses
    assert _outputs(out) == _outputs(ref)
    assert not list(out.rglob("*.part"))
