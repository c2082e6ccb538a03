"""The diagnosis's candidate refits in worker processes: the same result as in one process.

Each round's candidates are independent refits of the same model, so
:func:`dropfilm.diagnose.diagnose` sends them to a pool of ``spawn`` worker processes
(one BLAS and OpenCV thread each: :mod:`dropfilm.workers`). What must hold:

* the diagnosis is the same, bit for bit, with one worker and with two (each refit is
  deterministic, and the results are gathered in the catalog's order);
* the refits do run in other processes when there are workers for them (a round of one
  candidate runs here: nothing to overlap);
* a fit function that cannot be sent to another process (a lambda) runs them here instead,
  with the same result.

Data: tests/helpers/diagnose_scenarios.py's drag scenario (three drops, 1 mm / 0.05 deg noise), two
candidates (drag and aircraft-motion: drag is found in the first round, aircraft-motion retested
in the second; a few seconds of refits a diagnosis).
"""

from __future__ import annotations

import os
import sys

import pytest

from dropfilm.diagnose import diagnose
from dropfilm.effects import catalog
from dropfilm.identify import output_error
from tests.helpers.diagnose_scenarios import make_scenario

PID_LOG = "DROPFILM_TEST_PID_LOG"


def logged_fit(drops, *, effects=(), start=None):
    """The product's fitter, noting the process it ran in (a file named by the environment)."""
    path = os.environ.get(PID_LOG)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{os.getpid()}\n")
    return output_error(drops, effects=effects, start=start)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    sc = make_scenario("drag", 1)
    cat = catalog(sc.drops[0].cfg)
    cands = [cat["drag"], cat["aircraft-motion"]]
    base = output_error(sc.drops)
    log = tmp_path_factory.mktemp("one") / "pids.txt"
    os.environ[PID_LOG] = str(log)
    try:
        one = diagnose(sc.drops, candidates=cands, fit=logged_fit, baseline=base, workers=1)
    finally:
        del os.environ[PID_LOG]
    return sc, cands, base, one, {int(p) for p in log.read_text().split()}


def test_two_workers_give_the_one_process_result(case, tmp_path, monkeypatch):
    sc, cands, base, one, one_pids = case
    assert one_pids == {os.getpid()}
    log = tmp_path / "pids.txt"
    monkeypatch.setenv(PID_LOG, str(log))
    two = diagnose(sc.drops, candidates=cands, fit=logged_fit, baseline=base, workers=2)
    pids = {int(p) for p in log.read_text().split()}
    assert pids - {os.getpid()}, pids                   # the first round's refits ran in workers
    assert two.to_json() == one.to_json()
    assert two.selected == ("drag",)                   # and it is the diagnosis it should be


def test_an_unpicklable_fit_runs_here(case):
    sc, cands, base, one, _ = case
    here = diagnose(sc.drops, candidates=cands, baseline=base, workers=2,
                    fit=lambda drops, effects=(), start=None: output_error(drops, effects=effects, start=start))
    assert here.to_json() == one.to_json()


def _counts_after_imports():
    import cv2  # noqa: F401
    import scipy.optimize  # noqa: F401

    from dropfilm.workers import thread_counts
    return thread_counts()


def test_a_worker_runs_one_thread_per_library():
    # numpy, SciPy and OpenCV each carry an OpenBLAS; every one loaded in a worker runs one thread
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dropfilm.workers import init_single_thread
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_single_thread) as pool:
        counts = pool.submit(_counts_after_imports).result()
    assert counts and all(n == 1 for n in counts.values()), counts


def _pool_inside_a_worker():
    from dropfilm.diagnose import _pool_for
    from dropfilm.identify import output_error
    return _pool_for(output_error, [], None, 6) is None


def test_a_worker_starts_no_pool_of_its_own():
    # a diagnosis run inside a one-core worker (a batch of campaigns, say) refits in that worker
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dropfilm.diagnose import _pool_for
    from dropfilm.workers import init_single_thread
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_single_thread) as pool:
        assert pool.submit(_pool_inside_a_worker).result()
    here = _pool_for(output_error, [], 2, 6)             # and outside one, two workers make a pool
    assert here is not None
    here.shutdown()


_LOGGING_SCRIPT = """
import logging, multiprocessing, sys
from concurrent.futures import ProcessPoolExecutor
from dropfilm.workers import init_single_thread, log_setup

def warn():
    logging.getLogger("dropfilm.test").warning("from the worker")

if __name__ == "__main__":
    logging.basicConfig(level=int(sys.argv[1]), format="dropfilm: %(levelname)s: %(message)s", stream=sys.stderr)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=init_single_thread,
                             initargs=(log_setup(),)) as pool:
        pool.submit(warn).result()
"""


@pytest.mark.parametrize("level", [30, 40])
def test_a_workers_warnings_read_as_the_command_lines(tmp_path, level):
    # the command line's format on stderr, and --quiet (ERROR) silences the workers too
    import subprocess
    script = tmp_path / "warn.py"
    script.write_text(_LOGGING_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), str(level)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == (["dropfilm: WARNING: from the worker"] if level == 30 else []), proc.stderr
