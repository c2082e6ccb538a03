"""Worker processes: one core each.

A pool of N worker processes is meant to use N cores. Left alone, each worker's
BLAS (OpenBLAS, through numpy, SciPy and OpenCV: three copies) starts a thread per
core for its larger matrix products and lets them spin while idle, and OpenCV
starts its own thread pool: N workers then run N x (cores) busy threads and slow
each other down. Measured on 2 cores: one output-error refit took the same wall time
with one BLAS thread as with two (13.4 s) but half the CPU time (13.4 s against
23.1 s), so the second thread only took a core from the other worker.
"""

from __future__ import annotations

import logging
import os
import sys

from dropfilm.errors import InputError

_LIMITS = None     # threadpoolctl's handle: the limits hold for the worker's life
IN_WORKER = False  # this process is a one-core worker: it starts no pools of its own (dropfilm.diagnose)
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def check_workers(workers: int | None) -> None:
    """Raise :class:`~dropfilm.errors.InputError` (one line) unless ``workers`` is None or at least 1."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")


def log_setup() -> tuple | None:
    """This process's logging (the root logger's level and its stderr handler's format), to pass
    to :func:`init_single_thread` so that a worker's warnings read as the command line's do and
    ``--quiet`` silences them too; None where no plain stream handler is configured."""
    root = logging.getLogger()
    for h in root.handlers:
        if type(h) is logging.StreamHandler and h.stream in (sys.stderr, sys.__stderr__) \
                and type(h.formatter) is logging.Formatter:
            return root.level, h.formatter._fmt
    return None


def _warning_to_debug(message, category, filename, lineno, file=None, line=None) -> None:
    logging.getLogger("dropfilm").debug("%s:%d: %s: %s", filename, lineno, category.__name__, message)


def warnings_to_debug() -> None:
    """Python warnings (NumPy's "overflow encountered", "All-NaN slice") as debug messages, shown with
    --verbose only: what a command says about its input is its own one line, not a library's. Numerical
    trouble that matters ends in a failed fit, which is reported."""
    import warnings
    warnings.showwarning = _warning_to_debug


PR_SET_PDEATHSIG = 1    # prctl(2) option: the signal this process gets when its parent exits


def die_with_parent(parent: int | None) -> None:
    """Linux: have the kernel SIGKILL this worker when its parent process dies (``prctl(PR_SET_PDEATHSIG)``),
    so that a killed ``dropfilm`` (``kill -9``, an OOM kill) leaves no worker running under PID 1. A
    parent that died before this call is seen here (the worker's parent is then no longer ``parent``),
    and the worker leaves at once. The multiprocessing resource tracker then exits by itself: it reads
    its pipe until the last process holding it, parent or worker, is gone. Elsewhere (no prctl)
    nothing is done, and so where ``parent`` is None (a process dropfilm did not start, such as a Dask
    worker, whose own parent manages its life). The signal follows the thread that started the
    worker: the pools are made and fed from the main thread, which lives as long as the process."""
    if parent is None or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):       # pragma: no cover - a libc without prctl
        return
    if os.getppid() != parent:
        os._exit(1)


def pool_initargs(log: tuple | None = None) -> tuple:
    """The arguments of :func:`init_single_thread` for a pool made by this process: its logging and its
    PID (for :func:`die_with_parent`)."""
    return (log, os.getpid())


def init_single_thread(log: tuple | None = None, parent: int | None = None) -> None:
    """A pool initializer: BLAS and OpenCV on one thread in this (worker) process, which dies with its
    parent (PID ``parent``: :func:`die_with_parent`).

    The environment variables hold for the libraries not loaded yet; threadpoolctl limits
    those already loaded (it sees only those), so the BLAS users are imported first. ``log``:
    the parent's :func:`log_setup`, repeated here (a ``spawn`` worker starts unconfigured).
    """
    global _LIMITS, IN_WORKER
    die_with_parent(parent)
    IN_WORKER = True
    warnings_to_debug()
    if log is not None:
        logging.basicConfig(level=log[0], format=log[1], stream=sys.stderr)
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits
    try:
        import cv2
        cv2.setNumThreads(1)
    except ImportError:   # pragma: no cover - cv2 is a dependency
        pass
    _LIMITS = threadpool_limits(limits=1)


def thread_counts() -> dict:
    """The thread count of each BLAS/OpenMP library loaded in this process (file name -> threads)."""
    from threadpoolctl import threadpool_info
    return {os.path.basename(i["filepath"]): int(i["num_threads"]) for i in threadpool_info()}


def init_film_worker(parent: int | None = None) -> None:
    """A pool initializer for workers that each measure whole films: one thread in all, dying with
    their parent (PID ``parent``: :func:`die_with_parent`).

    The films are the parallel work, so the frame reader's decode-ahead threads
    (:data:`dropfilm.frames.DECODE_AHEAD`) are off as well (the frames are the same).
    """
    die_with_parent(parent)
    from dropfilm import frames
    frames.DECODE_AHEAD = False
    init_single_thread()


def _spare_core() -> bool:
    """This process may fork a helper onto another core: Linux (a fork elsewhere is unsafe or absent),
    at least two cores to run on, and no other Python thread alive (a fork copies only the caller's
    thread; one holding a lock would leave it held in the child)."""
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return False
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):   # pragma: no cover
        cores = os.cpu_count() or 1
    import threading
    return cores >= 2 and threading.active_count() == 1


def fork_map(fn, items, *, enabled: bool = True) -> list:
    """``[fn(x) for x in items]``, the second half computed in a forked child on another core.

    For short, pure, numpy-bound work on data already in memory, where a spawned process would
    spend longer importing numpy, SciPy and OpenCV (0.45 s) than the work takes, and threads hold
    the GIL: the film-level refit of :meth:`dropfilm.locate.track.FilmReader.finish`. The child
    inherits the items (copy on write), computes its half and sends the results back pickled
    through a pipe; ``fn``'s results should be small (deltas, not whole fits). The results are
    the same as computed in this process, in the order of ``items``.

    Runs everything here when ``enabled`` is false, with fewer than 4 items, or where no core is
    to spare (:func:`_spare_core`). A child that fails in any way (an exception, a signal, a
    truncated answer) costs only time: its half is then computed here.

    The only other threads when the reader forks are native ones, parked: OpenBLAS's (which
    re-creates its pool in a forked child) and OpenCV's (which the child does not call). The child
    leaves with ``os._exit``: no exit handlers, no buffered output of the parent's written twice.
    """
    import pickle
    import signal
    import warnings
    items = list(items)
    if not enabled or len(items) < 4 or not _spare_core():
        return [fn(x) for x in items]
    half = len(items) // 2
    mine, theirs = items[:half], items[half:]
    r, w = os.pipe()
    with warnings.catch_warnings():
        # Python >= 3.12 warns of any fork in a process with other (here native, parked) threads
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*fork\(\).*")
        parent = os.getpid()
    pid = os.fork()
    if pid == 0:                                   # the child
        try:
            die_with_parent(parent)                # (a killed parent leaves no child computing)
            os.close(r)
            try:
                data = pickle.dumps(("ok", [fn(x) for x in theirs]), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException as exc:  # noqa: BLE001 - any failure: the parent computes this half
                data = pickle.dumps(("failed", f"{type(exc).__name__}: {exc}"))
            with os.fdopen(w, "wb") as fh:
                fh.write(data)
        finally:
            os._exit(0)
    os.close(w)
    fh = os.fdopen(r, "rb")
    done = False
    try:
        out = [fn(x) for x in mine]
        data = fh.read()
        done = True
    finally:
        fh.close()                 # (first: a child blocked writing to the pipe then gets EPIPE and leaves)
        if not done:               # this half failed (or was interrupted): the child's half is not wanted
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        os.waitpid(pid, 0)
    try:
        status, got = pickle.loads(data)
    except Exception:  # noqa: BLE001 - a truncated or empty answer (the child was killed)
        status, got = "failed", "no answer"
    if status != "ok" or len(got) != len(theirs):
        logging.getLogger(__name__).debug("fork_map: the child's half failed (%s); computed here", got)
        got = [fn(x) for x in theirs]
    return out + list(got)
