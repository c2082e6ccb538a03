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


def init_single_thread(log: tuple | None = None) -> None:
    """A pool initializer: BLAS and OpenCV on one thread in this (worker) process.

    The environment variables hold for the libraries not loaded yet; threadpoolctl limits
    those already loaded (it sees only those), so the BLAS users are imported first. ``log``:
    the parent's :func:`log_setup`, repeated here (a ``spawn`` worker starts unconfigured).
    """
    global _LIMITS, IN_WORKER
    IN_WORKER = True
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


def init_film_worker() -> None:
    """A pool initializer for workers that each measure whole films: one thread in all.

    The films are the parallel work, so the frame reader's decode-ahead threads
    (:data:`dropfilm.frames.DECODE_AHEAD`) are off as well (the frames are the same).
    """
    from dropfilm import frames
    frames.DECODE_AHEAD = False
    init_single_thread()
