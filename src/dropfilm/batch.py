"""``dropfilm batch``: extract every film folder under a root, in parallel, resumably.

A *film folder* is a folder holding a ``film.toml`` (docs/formats.md); the search follows
symlinked folders (each real folder once) and does not descend into film folders, hidden folders
or the output folder. Folders passed over (frames but no film.toml, unreadable, a second link
into a folder already searched) are listed at the end of the summary, with their count by reason. Film
``ROOT/a/b`` is extracted to ``OUT/a/b/trajectory.csv`` (a film at ROOT itself to
``OUT/<ROOT's name>/``), and ``OUT/batch.csv`` lists every film with its status:

- ``done``: extracted in this run;
- ``skipped``: its inputs are unchanged since its output was written;
- ``failed``: with the reason (one line). One bad film never stops the others.

Resuming. Beside each output sits ``manifest.json``: the fingerprint of the
film's inputs (film.toml by SHA-256; every frame file by name, size and
modification time in ns), the extractor, the dropfilm version, the outcome and
the SHA-256 of the trajectory.csv written. A re-run skips a film whose
fingerprint matches and whose trajectory.csv still has the recorded hash. A film
that failed on bad input (:class:`~dropfilm.errors.InputError`) is not retried
while its inputs stay unchanged; any other failure (a crash, a lost worker) is.

Interruptions. A worker extracts (trajectory.csv is written to a temporary name and
renamed over the previous one), then writes the new manifest (also atomically); nothing of
the previous run's is deleted first. A run killed at any point therefore leaves, per film,
the previous output with its manifest, or a new output with its manifest, or a manifest
whose recorded SHA-256 is not the CSV's (redone on the next run); never a truncated CSV
under the final name. ``batch.csv`` is written at the end.

Parallelism. Local worker processes by default (``spawn`` start method, one
thread each so that N workers use N cores); with ``scheduler`` the same tasks go
to a Dask distributed cluster (``tcp://host:port``), whose workers must see ROOT
and OUT at the same paths (a shared file system) and have dropfilm installed.
A script that calls :func:`batch_command` with local workers must do so under
``if __name__ == "__main__":`` (the ``spawn`` start method re-imports the script).
"""

from __future__ import annotations

import csv
import hashlib
import importlib
import io
import json
import logging
import multiprocessing
import os
import socket
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

from dropfilm import __version__
from dropfilm.errors import InputError
from dropfilm.progress import ProgressBar
from dropfilm.trajectory import atomic_write_text, ensure_writable_dir
from dropfilm.workers import check_workers

log = logging.getLogger(__name__)

FRAME_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
DEFAULT_EXTRACTOR = "dropfilm.extract:extract_film"
MANIFEST = "manifest.json"
TRAJECTORY = "trajectory.csv"
BATCH_COLUMNS = ("film", "status", "frames", "frames_used", "reason", "seconds", "trajectory")
MAX_WORKER_DEATHS = 2   # a film in flight when a local worker died this often is reported failed


@dataclass(frozen=True)
class FilmJob:
    """One film to extract: its name (relative path under ROOT), folders and input fingerprint."""

    name: str
    film_dir: str
    out_dir: str
    fingerprint: dict
    extractor: str = DEFAULT_EXTRACTOR


@dataclass(frozen=True)
class FilmResult:
    """What became of one film. ``retry``: a failure that is not the input's fault."""

    name: str
    status: str                 # "done", "skipped" or "failed"
    frames: int = 0
    frames_used: int = 0
    reason: str = ""
    seconds: float = 0.0
    trajectory: str = ""        # path of trajectory.csv relative to OUT ("" when none)
    retry: bool = False


# ------------------------------------------------------------------ finding films
def find_film_folders(root: Path, *, exclude: Sequence[Path] = ()) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Film folders (holding film.toml) under ``root``, sorted by path, and the folders passed over with
    why: ``(folder, "no film.toml")`` for one holding frame images but no film.toml, ``(folder,
    "unreadable (<why>)")`` for one that cannot be listed, ``(folder, "the same folder as <other>")`` for
    a second way (a symlink) into a folder already searched.

    Symlinked folders are followed (each real folder searched once: a link back up is no loop).
    Hidden folders, folders in ``exclude`` and folders inside a film folder are not searched.
    """
    from dropfilm.frames import IMAGE_SUFFIXES, frame_number
    root = Path(root)
    excluded = {Path(p).resolve() for p in exclude}
    films: list[Path] = []
    skipped: list[tuple[Path, str]] = []
    seen: dict[str, Path] = {}

    def unreadable(exc: OSError) -> None:
        skipped.append((Path(exc.filename or root), f"unreadable ({exc.strerror or type(exc).__name__})"))

    for dirpath, dirnames, filenames in os.walk(root, onerror=unreadable, followlinks=True):
        here = Path(dirpath)
        real = os.path.realpath(here)
        if real in seen:                      # (a symlink into a folder searched already, or a loop)
            skipped.append((here, f"the same folder as {seen[real]}"))
            dirnames[:] = []
            continue
        seen[real] = here
        if "film.toml" in filenames:
            films.append(here)
            dirnames[:] = []
            continue
        if any(Path(f).suffix.lower() in IMAGE_SUFFIXES and frame_number(f) is not None
               and not f.startswith(".") for f in filenames):
            skipped.append((here, "no film.toml"))
        dirnames[:] = sorted(d for d in dirnames
                             if not d.startswith(".") and (here / d).resolve() not in excluded)
    return sorted(films), sorted(skipped)


def find_films(root: Path, *, exclude: Sequence[Path] = ()) -> list[Path]:
    """Film folders (holding film.toml) under ``root``, sorted by path (:func:`find_film_folders`)."""
    return find_film_folders(root, exclude=exclude)[0]


def film_name(root: Path, film_dir: Path) -> str:
    """The film's name: its path relative to ROOT (POSIX separators), or ROOT's own name. A film reached
    through a symlink is named by the link's path under ROOT, not its target's."""
    try:
        rel = Path(film_dir).relative_to(Path(root))
    except ValueError:
        rel = Path(film_dir).resolve().relative_to(Path(root).resolve())
    return rel.as_posix() if rel.parts else Path(root).resolve().name


def skipped_text(skipped: Sequence[tuple[Path, str]]) -> str:
    """The closing line of a batch that passed over folders: how many, and why (by reason)."""
    from collections import Counter
    why = Counter(r.split(" (")[0] if r.startswith("unreadable") else
                  ("a second way into a folder" if r.startswith("the same folder") else r) for _, r in skipped)
    return (f"skipped {len(skipped)} folder(s): " + ", ".join(f"{n} {r}" for r, n in sorted(why.items())))


def fingerprint(film_dir: Path) -> dict:
    """The inputs of one film: film.toml's SHA-256 and (name, size, mtime_ns) of every frame file."""
    film_dir = Path(film_dir)
    frames = []
    with os.scandir(film_dir) as it:
        for entry in it:
            if entry.is_file() and Path(entry.name).suffix.lower() in FRAME_EXTENSIONS:
                st = entry.stat()
                frames.append([entry.name, st.st_size, st.st_mtime_ns])
    frames.sort()
    try:
        digest = hashlib.sha256((film_dir / "film.toml").read_bytes()).hexdigest()
    except OSError:
        digest = None        # (a dangling link, no permission: the extraction reports it, as the film's failure)
    return {"film_toml_sha256": digest, "frames": frames}


def sha256_file(path: Path) -> str:
    """A file's SHA-256 (hex), read in 1 MB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_manifest(out_dir: Path) -> dict | None:
    try:
        data = json.loads((out_dir / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def previous_result(job: FilmJob, out_root: Path) -> FilmResult | None:
    """The film's result from an earlier run if its inputs and output are unchanged, else None."""
    out_dir = Path(job.out_dir)
    m = _read_manifest(out_dir)
    if (m is None or m.get("inputs") != job.fingerprint or m.get("extractor") != job.extractor
            or m.get("dropfilm") != __version__):
        return None
    try:
        frames, used = int(m.get("frames", 0)), int(m.get("frames_used", 0))
    except (TypeError, ValueError):
        return None                                  # a damaged manifest: extract again
    csv_path = out_dir / TRAJECTORY
    if m.get("status") == "done":
        if not csv_path.is_file() or sha256_file(csv_path) != m.get("output_sha256"):
            return None
        return FilmResult(job.name, "skipped", frames, used,
                          trajectory=csv_path.relative_to(out_root).as_posix())
    if m.get("status") == "failed" and not m.get("retry", True):
        reason = f"{m.get('reason', '')} (inputs unchanged since the last run; not retried)"
        traj = csv_path.relative_to(out_root).as_posix() if csv_path.is_file() else ""
        return FilmResult(job.name, "failed", frames, used, reason=reason, trajectory=traj)
    return None


# ------------------------------------------------------------------ outputs that must not touch a film
OUTPUT_RECORDS = ("run.json", "extraction.json", MANIFEST, "batch.csv")   # what marks a dropfilm output folder


def foreign_film_folder(folder: Path, own_configs=()) -> str | None:
    """Why ``folder`` is someone's film folder, which an output must not be written into, else None:
    it holds frame images (image files with a frame number in the name, at its top level), or a
    film.toml that is not a copy dropfilm made (an output folder's records beside it, or the same bytes
    as one of ``own_configs``, the film.toml files of the films being read)."""
    from dropfilm.frames import IMAGE_SUFFIXES, frame_number
    folder = Path(folder)
    try:
        with os.scandir(folder) as it:
            names = [e.name for e in it]
    except OSError:
        return None                        # (no such folder yet, or unreadable: the write check says so)
    frames = sorted(n for n in names if not n.startswith(".") and Path(n).suffix.lower() in IMAGE_SUFFIXES
                    and frame_number(n) is not None)
    if frames:
        return f"it holds frame images ({frames[0]}{', ...' if len(frames) > 1 else ''})"
    if "film.toml" in names and not any(r in names for r in OUTPUT_RECORDS):
        try:
            text = (folder / "film.toml").read_bytes()
        except OSError:
            text = None
        own = set()
        for c in own_configs:
            try:
                own.add(Path(c).read_bytes())
            except OSError:
                pass
        if text is None or text not in own:
            return "it holds a film.toml"
    return None


# ------------------------------------------------------------------ the work (runs in a worker)
def _resolve(spec: str):
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if isinstance(exc, InputError) else f"{type(exc).__name__}: {text}"


def _init_worker(parent: int | None = None) -> None:
    """One thread per worker process: N workers use N cores, not N x (all cores); a local worker dies
    with its parent process (PID ``parent``: :func:`dropfilm.workers.die_with_parent`).

    The films are the parallel work: OpenCV's and BLAS's thread pools and the frame reader's
    decode-ahead thread (:data:`dropfilm.frames.DECODE_AHEAD`) are turned off, so
    that workers do not compete for the cores the other workers run on.
    """
    from dropfilm.workers import init_film_worker
    init_film_worker(parent)


def extract_one(job: FilmJob, out_root: str) -> FilmResult:
    """Extract one film (see the module doc for the order of writes). Never raises for bad input."""
    t0 = time.perf_counter()
    out_dir = Path(job.out_dir)
    csv_path = out_dir / TRAJECTORY
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        # The previous output stays until this one replaces it: the CSV is written to a temporary name
        # and renamed, then the manifest. A run killed before the rename leaves the previous CSV and the
        # manifest that vouches for it; killed between the two, a manifest whose SHA-256 is not the CSV's,
        # which vouches for nothing (previous_result: extracted again).
        for stale in out_dir.glob(f".{TRAJECTORY}.*.part"):   # left by a killed atomic write
            stale.unlink(missing_ok=True)
    except OSError as exc:     # the film's output folder cannot be made or cleared (a file in the way)
        return FilmResult(job.name, "failed", 0, 0, f"{out_dir}: cannot write the output folder "
                          f"({exc.strerror or type(exc).__name__})", round(time.perf_counter() - t0, 3), "", True)
    frames = used = 0
    reason, retry = "", False
    try:
        summary = _resolve(job.extractor)(Path(job.film_dir), csv_path, progress=False)
        frames, used = int(summary.n_frames), int(summary.n_usable)
        if used == 0:
            reason = "no usable frames (see trajectory.csv for each frame's reason)"
    except InputError as exc:
        reason = _one_line(exc)
    except Exception as exc:  # noqa: BLE001 - one bad film must never stop the others
        log.debug("film %s failed", job.name, exc_info=True)
        reason, retry = _one_line(exc), True
    if reason and frames == 0:
        csv_path.unlink(missing_ok=True)   # nothing that looks like a result
    if not reason:
        from dropfilm.extract import fit_for_identification
        if fit_for_identification(frames, used):     # (an unfit one's are this extraction's: dropfilm.inspect)
            for drawn in ("inspect.png", "inspect.txt"):     # an earlier unfit extraction's
                (out_dir / drawn).unlink(missing_ok=True)
    status = "failed" if reason else "done"
    have_csv = csv_path.is_file()
    manifest = {"dropfilm": __version__, "film": job.name, "film_dir": job.film_dir,
                "extractor": job.extractor, "inputs": job.fingerprint, "status": status,
                "frames": frames, "frames_used": used, "reason": reason, "retry": retry,
                "output_sha256": sha256_file(csv_path) if have_csv else None,
                "worker": {"host": socket.gethostname(), "pid": os.getpid()}}
    atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    traj = csv_path.relative_to(Path(out_root)).as_posix() if have_csv else ""
    return FilmResult(job.name, status, frames, used, reason, round(time.perf_counter() - t0, 3),
                      traj, retry)


# ------------------------------------------------------------------ executors
def _run_local(jobs: list[FilmJob], out_root: Path, workers: int) -> Iterator[FilmResult]:
    ctx = multiprocessing.get_context("spawn")
    deaths = {j.name: 0 for j in jobs}
    pending = list(jobs)
    while pending:
        retry_next: list[FilmJob] = []
        with ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(extract_one, job, str(out_root)): job for job in pending}
            for fut in as_completed(futures):
                job = futures[fut]
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    deaths[job.name] += 1
                    if deaths[job.name] >= MAX_WORKER_DEATHS:
                        yield FilmResult(job.name, "failed", reason="the worker process died "
                                         f"{deaths[job.name]} times on this film", retry=True)
                    else:
                        retry_next.append(job)
        pending = retry_next


def _run_dask(jobs: list[FilmJob], out_root: Path, address: str, timeout_s: float) -> Iterator[FilmResult]:
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:   # pragma: no cover - a dependency
        raise InputError("--scheduler needs the 'distributed' package") from None
    try:
        client = Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({_one_line(exc)})") from None
    with client:
        client.run(_init_worker)   # one core per worker thread there too (see _init_worker)
        futures = client.map(extract_one, jobs, out_root=str(out_root), pure=False,
                             key=[f"dropfilm-extract-{j.name}-{os.getpid()}-{time.time_ns()}" for j in jobs])
        names = {f.key: j for f, j in zip(futures, jobs)}
        for fut in dask_completed(futures):
            job = names[fut.key]
            try:
                yield fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker fails this film only
                yield FilmResult(job.name, "failed", reason=_one_line(exc), retry=True)


# ------------------------------------------------------------------ the command
def batch_csv_text(results: Sequence[FilmResult]) -> str:
    """OUT/batch.csv: one row per film, in name order (columns :data:`BATCH_COLUMNS`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(BATCH_COLUMNS)
    for r in sorted(results, key=lambda r: r.name):
        w.writerow([r.name, r.status, r.frames, r.frames_used, r.reason, f"{r.seconds:.3f}", r.trajectory])
    return buf.getvalue()


def plan_jobs(root: Path, out: Path, extractor: str = DEFAULT_EXTRACTOR,
              skipped: list | None = None) -> list[FilmJob]:
    """The films under ``root`` as jobs (fingerprints taken now); ``skipped``, if given, receives the
    folders passed over and why (:func:`find_film_folders`)."""
    root = Path(root)
    if not root.exists():
        from dropfilm.errors import why_missing
        raise InputError(f"{root}: {why_missing(root, 'folder')}")
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    films, passed = find_film_folders(root, exclude=[out])
    if not films:
        more = ("; " + "; ".join(f"skipped {p}: {r}" for p, r in passed[:3])
                + (", ..." if len(passed) > 3 else "")) if passed else ""
        raise InputError(f"{root}: no film folders (folders with a film.toml) found{more}")
    jobs = []
    for film_dir in films:
        name = film_name(root, film_dir)
        jobs.append(FilmJob(name=name, film_dir=str(film_dir.resolve()), out_dir=str((out / name).resolve()),
                            fingerprint=fingerprint(film_dir), extractor=extractor))
    if skipped is not None:
        skipped.extend(passed)
    return jobs


def check_batch_outputs(jobs: Sequence[FilmJob], out: Path) -> None:
    """Refuse (:class:`InputError`, one line) an OUT whose film outputs would land in a film folder: OUT
    or a film's OUT/<film> that is one of the films read, or a folder holding someone's film (frames or
    its film.toml: :func:`foreign_film_folder`); the worker would clear and write files there."""
    films = {Path(j.film_dir).resolve(): j.name for j in jobs}
    for target in [Path(out)] + [Path(j.out_dir) for j in jobs]:
        t = target.resolve()
        if t in films:
            raise InputError(f"-o {out}: {target} is the film folder {films[t]} being read; name an output "
                             "folder outside the films")
        why = foreign_film_folder(target)
        if why is not None:
            raise InputError(f"-o {out}: {target} is a film folder ({why}); name an output folder of its own")


def batch_command(root: Path, out: Path, *, workers: int | None = None, scheduler: str | None = None,
                  progress: bool = True, extractor: str = DEFAULT_EXTRACTOR,
                  connect_timeout_s: float = 15.0) -> tuple[str, int]:
    """Extract every film under ``root`` into ``out``; returns (summary text, number failed).

    Parameters
    ----------
    root : folder searched for film folders (see the module doc).
    out : output folder; ``out/<film>/trajectory.csv`` and ``out/batch.csv``.
    workers : local worker processes (default: the CPU count); ignored with ``scheduler``.
    scheduler : address of a Dask distributed scheduler, e.g. ``tcp://10.0.0.5:8786``.
    progress : a progress bar over films on stderr (only on a terminal).
    extractor : ``"module:function"`` with the signature of
        :func:`dropfilm.extract.extract_film` (a hook for tests and other readers).
    connect_timeout_s : how long to try to reach ``scheduler``, seconds.
    """
    root, out = Path(root), Path(out)
    check_workers(workers)
    from dropfilm.trajectory import check_reachable
    check_reachable(out)
    passed: list = []
    jobs = plan_jobs(root, out, extractor, passed)   # bad input is reported before anything is written
    check_batch_outputs(jobs, out)
    ensure_writable_dir(out)
    out_root = out.resolve()
    results: list[FilmResult] = []
    todo = []
    for job in jobs:
        prev = previous_result(job, out_root)
        if prev is None:
            todo.append(job)
        else:
            results.append(prev)
    with ProgressBar(len(jobs), "batch", enabled=progress) as bar:
        bar.update(len(results))
        if todo:
            runner = (_run_dask(todo, out_root, scheduler, connect_timeout_s) if scheduler
                      else _run_local(todo, out_root, workers or os.cpu_count() or 1))
            for res in runner:
                results.append(res)
                log.info("%s: %s %s", res.name, res.status, res.reason)
                bar.update(label=f"batch {res.name}")
    atomic_write_text(out / "batch.csv", batch_csv_text(results))
    text = summary_text(results, out / "batch.csv")
    if passed:
        text += "\n" + "\n".join(f"  skipped {folder}: {why}" for folder, why in passed) + "\n" + skipped_text(passed)
    return text, sum(r.status == "failed" for r in results)


def summary_text(results: Sequence[FilmResult], batch_csv: Path) -> str:
    """A few lines: counts by status, then one line per failed film."""
    n = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    used = sum(r.frames_used for r in results if r.status != "failed")
    lines = [f"batch: {len(results)} films: {n['done']} done, {n['skipped']} skipped (unchanged), "
             f"{n['failed']} failed; {used} usable frames; list in {batch_csv}"]
    lines += [f"  failed {r.name}: {r.reason}" for r in sorted(results, key=lambda r: r.name)
              if r.status == "failed"]
    return "\n".join(lines)


def read_batch_csv(path: Path) -> list[dict]:
    """Rows of a batch.csv as dicts of strings (for tests and reports)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


__all__ = ["FilmJob", "FilmResult", "find_films", "find_film_folders", "film_name", "fingerprint", "plan_jobs",
           "previous_result", "extract_one", "batch_command", "batch_csv_text", "summary_text",
           "read_batch_csv", "sha256_file", "BATCH_COLUMNS", "FRAME_EXTENSIONS"]
