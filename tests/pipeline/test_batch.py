"""dropfilm batch: statuses, one bad film never stops the others, resume, Dask.

Most tests use the stand-in reader of tests/helpers/standin.py (deterministic, cheap)
because they check the scheduling and bookkeeping, not the measurement; the real
reader on rendered films is run by tests/validation/test_batch_real.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dropfilm.batch import batch_command, read_batch_csv
from dropfilm.errors import InputError
from tests.helpers.standin import SPEC, make_film

ROOT = Path(__file__).resolve().parents[2]     # on PYTHONPATH: the stand-in reader is tests.helpers.standin


def _films(root: Path, n_good: int = 3, n_frames: int = 6) -> list[str]:
    names = []
    for i in range(n_good):
        make_film(root / f"film_{i:02d}", n_frames, seed=i)
        names.append(f"film_{i:02d}")
    bad = make_film(root / "nested" / "damaged", n_frames, seed=99)
    (bad / "film.toml").write_text("[store]\nlength_m = 3.0\n", encoding="utf-8")   # truncated
    return names


def _outputs(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("trajectory.csv"))}


def _rows(out: Path) -> dict[str, dict]:
    return {r["film"]: r for r in read_batch_csv(out / "batch.csv")}


def test_batch_reports_each_film_and_skips_unchanged_on_rerun(tmp_path):
    root, out = tmp_path / "root", tmp_path / "out"
    good = _films(root)
    text, n_failed = batch_command(root, out, workers=2, progress=False, extractor=SPEC)
    rows = _rows(out)
    assert n_failed == 1
    assert set(rows) == set(good) | {"nested/damaged"}
    for name in good:
        assert rows[name]["status"] == "done"
        assert (rows[name]["frames"], rows[name]["frames_used"]) == ("6", "6")
        assert (out / name / "trajectory.csv").is_file()
    bad = rows["nested/damaged"]
    assert bad["status"] == "failed" and "film.toml" in bad["reason"] and "missing" in bad["reason"]
    assert not (out / "nested" / "damaged" / "trajectory.csv").exists()
    assert "1 failed" in text and "nested/damaged" in text

    before = {p: p.stat().st_mtime_ns for p in out.rglob("trajectory.csv")}
    text2, n_failed2 = batch_command(root, out, workers=2, progress=False, extractor=SPEC)
    rows2 = _rows(out)
    assert n_failed2 == 1                               # still reported, not silently forgotten
    assert all(rows2[n]["status"] == "skipped" for n in good)
    assert "not retried" in rows2["nested/damaged"]["reason"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("trajectory.csv")} == before   # no work done
    assert "0 done, 3 skipped" in text2

    # A changed frame redoes that film only; a fixed film.toml brings the damaged film in.
    time.sleep(0.01)
    make_film(root / "film_01", 7, seed=5)
    (root / "nested" / "damaged" / "film.toml").write_text((root / "film_00" / "film.toml").read_text())
    _, n_failed3 = batch_command(root, out, workers=2, progress=False, extractor=SPEC)
    rows3 = _rows(out)
    assert n_failed3 == 0
    assert {n: r["status"] for n, r in rows3.items()} == {
        "film_00": "skipped", "film_01": "done", "film_02": "skipped", "nested/damaged": "done"}
    assert rows3["film_01"]["frames"] == "7"


def test_batch_edited_output_is_redone(tmp_path):
    """An output changed after it was written (hash mismatch) is not trusted."""
    root, out = tmp_path / "root", tmp_path / "out"
    make_film(root / "a", 4, seed=3)
    batch_command(root, out, workers=1, progress=False, extractor=SPEC)
    ref = (out / "a" / "trajectory.csv").read_bytes()
    (out / "a" / "trajectory.csv").write_bytes(ref[: len(ref) // 2])     # truncated by hand
    batch_command(root, out, workers=1, progress=False, extractor=SPEC)
    assert _rows(out)["a"]["status"] == "done"
    assert (out / "a" / "trajectory.csv").read_bytes() == ref


def test_batch_bad_input(tmp_path):
    with pytest.raises(InputError, match="no such folder"):
        batch_command(tmp_path / "missing", tmp_path / "out", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no film folders"):
        batch_command(tmp_path / "empty", tmp_path / "out", progress=False)
    with pytest.raises(InputError, match="--workers"):
        batch_command(tmp_path / "empty", tmp_path / "out", workers=0, progress=False)
    assert not (tmp_path / "out").exists()


def test_batch_on_dask_cluster_matches_local(tmp_path):
    import distributed
    root = tmp_path / "root"
    _films(root)
    _, n_local = batch_command(root, tmp_path / "local", workers=2, progress=False, extractor=SPEC)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        _, n_dask = batch_command(root, tmp_path / "dask", scheduler=cluster.scheduler_address,
                                  progress=False, extractor=SPEC)
        cluster_pids = {nanny.pid for nanny in cluster.workers.values()}
    ran_in = {json.loads(m.read_text())["worker"]["pid"] for m in (tmp_path / "dask").rglob("manifest.json")}
    assert ran_in and ran_in <= cluster_pids                     # the work ran on the cluster's workers
    assert n_dask == n_local == 1
    assert _outputs(tmp_path / "dask") == _outputs(tmp_path / "local")
    strip = lambda rows: {k: {c: v for c, v in r.items() if c != "seconds"} for k, r in rows.items()}
    assert strip(_rows(tmp_path / "dask")) == strip(_rows(tmp_path / "local"))


def test_batch_unreachable_scheduler(tmp_path):
    make_film(tmp_path / "root" / "a", 2, seed=0)
    with pytest.raises(InputError, match="cannot connect"):
        batch_command(tmp_path / "root", tmp_path / "out", scheduler="tcp://127.0.0.1:9", progress=False,
                      extractor=SPEC, connect_timeout_s=1.0)


def test_batch_killed_midway_resumes_to_identical_outputs(tmp_path):
    root = tmp_path / "root"
    _films(root, n_good=4, n_frames=8)
    batch_command(root, tmp_path / "reference", workers=1, progress=False, extractor=SPEC)

    out = tmp_path / "out"
    code = ("import sys; from pathlib import Path; from dropfilm.batch import batch_command; "
            f"batch_command(Path(sys.argv[1]), Path(sys.argv[2]), workers=1, progress=False, extractor={SPEC!r})")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               DROPFILM_STANDIN_DELAY_S="0.1")                    # 0.8 s per film
    proc = subprocess.Popen([sys.executable, "-c", code, str(root), str(out)], env=env,
                            process_group=0)
    try:
        deadline = time.monotonic() + 60
        while not list(out.glob("*/manifest.json")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the batch ended before it could be interrupted"
            time.sleep(0.02)
        time.sleep(0.3)                                          # well inside the second film
    finally:
        os.killpg(proc.pid, signal.SIGKILL)                      # the run and its worker processes
        proc.wait()
    finished = [p.parent.name for p in out.glob("*/manifest.json")]
    assert len(finished) == 1 and not (out / "batch.csv").exists()
    for csv in out.rglob("trajectory.csv"):                      # only complete outputs exist
        assert csv.parent.name in finished

    _, n_failed = batch_command(root, out, workers=1, progress=False, extractor=SPEC)
    rows = _rows(out)
    assert n_failed == 1
    assert rows[finished[0]]["status"] == "skipped"
    assert sum(r["status"] == "done" for r in rows.values()) == 3
    assert _outputs(out) == _outputs(tmp_path / "reference")
    assert not list(out.rglob("*.part"))


def test_batch_local_workers_run_in_parallel_processes(tmp_path, monkeypatch):
    """The fast stand-in for benchmarks/bench_batch.py: 2 workers are 2 processes, both used.

    Each film takes >= 0.6 s (stand-in pause), far longer than a task hand-off, so with 4
    films and 2 workers both processes get work. (Wall-time ratios are left to the benchmark:
    on a loaded 2-core machine they say more about the neighbours than about the batch.)
    """
    root, out = tmp_path / "root", tmp_path / "out"
    for i in range(4):
        make_film(root / f"f{i}", 6, seed=i)
    monkeypatch.setenv("DROPFILM_STANDIN_DELAY_S", "0.1")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    batch_command(root, out, workers=2, progress=False, extractor=SPEC)
    pids = {json.loads(m.read_text())["worker"]["pid"] for m in out.rglob("manifest.json")}
    assert len(pids) == 2 and os.getpid() not in pids
    assert all(float(r["seconds"]) >= 0.6 for r in read_batch_csv(out / "batch.csv"))
