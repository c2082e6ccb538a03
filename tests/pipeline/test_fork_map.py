"""dropfilm.workers.fork_map: half of a short numpy job in a forked child, the same results as a loop,
and every way the child can fail costs only time; the film-level refit on the spare core changes no
result (FilmReader.finish, REFIT_ON_SPARE_CORE)."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from dropfilm import frames, workers
from dropfilm.locate import track
from dropfilm.workers import fork_map

def _can_fork_here() -> bool:
    import sys
    return sys.platform.startswith("linux") and hasattr(os, "fork") and len(os.sched_getaffinity(0)) >= 2


spare = pytest.mark.skipif(not _can_fork_here(), reason="no second core or no fork here")


@pytest.fixture(autouse=True)
def _no_stray_threads(monkeypatch):
    # an earlier test's library may leave an idle thread for the process's life (Dask's offload pool):
    # these tests are of fork_map's mechanics, so they look past it; _spare_core's own rule is tested apart
    if _can_fork_here():
        monkeypatch.setattr(workers, "_spare_core", lambda: True)


@spare
def test_a_fresh_reading_process_has_a_core_to_spare():
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", "from dropfilm.workers import _spare_core; print(_spare_core())"],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "True"


def _work(x):
    rng = np.random.default_rng(x)
    a = rng.normal(size=(40, 40))
    return float(np.linalg.solve(a @ a.T + np.eye(40), np.ones(40)).sum()), os.getpid()


def _no_zombie():
    try:
        return os.waitpid(-1, os.WNOHANG) == (0, 0)
    except ChildProcessError:        # no child at all
        return True


@spare
def test_the_same_results_in_order_the_second_half_in_another_process():
    items = list(range(9))
    got = fork_map(_work, items)
    assert [g[0] for g in got] == [_work(x)[0] for x in items]
    pids = [g[1] for g in got]
    assert set(pids[:4]) == {os.getpid()}
    assert len(set(pids[4:])) == 1 and pids[4] != os.getpid()
    assert _no_zombie()


def test_disabled_or_few_items_run_here():
    assert {p for _, p in fork_map(_work, range(6), enabled=False)} == {os.getpid()}
    assert {p for _, p in fork_map(_work, range(3))} == {os.getpid()}
    assert fork_map(_work, []) == []


@spare
def test_a_child_that_raises_leaves_its_half_to_the_parent():
    parent = os.getpid()

    def fn(x):
        if os.getpid() != parent:
            raise ValueError("only in the child")
        return x * x

    assert fork_map(fn, range(8)) == [x * x for x in range(8)]
    assert _no_zombie()


@spare
def test_a_child_killed_by_a_signal_leaves_its_half_to_the_parent():
    parent = os.getpid()

    def fn(x):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return -x

    assert fork_map(fn, range(6)) == [-x for x in range(6)]
    assert _no_zombie()


@spare
def test_a_python_thread_alive_means_no_fork(monkeypatch):
    import threading
    monkeypatch.undo()                  # the real rule
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert {p for _, p in fork_map(_work, range(8))} == {os.getpid()}
    finally:
        stop.set()
        t.join()


@spare
def test_refit_on_the_spare_core_is_identical(tmp_path, monkeypatch):
    from dropfilm.extract import extract_film
    from tests.locate.test_extract import make_film
    make_film(tmp_path / "film", n=6)
    forks = []
    real_fork = os.fork

    def counting_fork():
        forks.append(1)
        return real_fork()

    monkeypatch.setattr(frames, "DECODE_AHEAD", True)
    monkeypatch.setattr(track, "REFIT_ON_SPARE_CORE", False)
    extract_film(tmp_path / "film", tmp_path / "a.csv")
    monkeypatch.setattr(track, "REFIT_ON_SPARE_CORE", True)
    monkeypatch.setattr(os, "fork", counting_fork)
    s = extract_film(tmp_path / "film", tmp_path / "b.csv")
    assert s.n_usable == 6
    assert len(forks) == 3            # the edges' phase terms, their refit, the caps
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


@spare
@pytest.mark.parametrize("child", ["big", "slow"])
def test_an_error_in_the_parents_half_propagates_without_a_stranded_child(child):
    # big: more than a pipe holds, the child blocks writing until it is read; slow: a child's half that
    # would take long is killed, not waited for
    import time
    parent = os.getpid()

    def fn(x):
        if os.getpid() == parent:
            raise KeyError("parent")
        if child == "slow":
            time.sleep(30)
        return np.zeros(200_000)

    t0 = time.perf_counter()
    with pytest.raises(KeyError):
        fork_map(fn, range(6))
    assert time.perf_counter() - t0 < 10
    assert _no_zombie()
