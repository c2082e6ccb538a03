"""``dropfilm run``: the whole job on one or several films of one store.

Stages, each reading the record the one before wrote:

1. extract every film (:func:`dropfilm.extract.extract_film`) to
   ``OUT/trajectory.csv`` (one film) or ``OUT/<film>/trajectory.csv`` (several),
   with the QA overlays beside it (``overlays/``), a copy of the film's
   ``film.toml`` (so that OUT is self-contained and ``dropfilm report OUT`` needs
   nothing else) and ``extraction.json`` (what was extracted from which inputs: a later
   run into the same OUT reuses the extraction while the film is unchanged);
2. identify, all films pooled (output-error, :mod:`dropfilm.identify`):
   ``OUT/identification.json``, ``OUT/per_frame.csv`` (alpha, alpha-dot, C_L,
   C_D, C_M per frame) and ``OUT/resim.csv`` (measured and re-simulated x, z,
   theta at each usable frame);
3. diagnose (when :mod:`dropfilm.diagnose` is installed and ``diagnose``):
   ``OUT/diagnosis.json`` and ``OUT/diagnosis_residuals.csv``;
4. report: the figures ``OUT/plots/*.png`` and ``OUT/report.html``
   (:func:`dropfilm.report.write_report`); ``OUT/run.json`` lists what was made.

Bad input (a missing folder, no frames, a missing or malformed film.toml, an
output folder that cannot be written) is found before anything is written and
raises :class:`~dropfilm.errors.InputError`. Every file is written atomically.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import logging
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from dropfilm import __version__
from dropfilm.config import load_config
from dropfilm.errors import InputError, check_distinct, why_missing
from dropfilm.trajectory import CHANNELS, atomic_write_text, check_output_dir
from dropfilm.workers import check_workers

log = logging.getLogger(__name__)

RESIM_COLUMNS = ("film", "frame", "t_s") + tuple(f"{c}_{k}" for c in CHANNELS for k in ("measured", "simulated"))


@dataclass(frozen=True)
class FilmOutput:
    """Where one film's outputs are, relative to OUT, and what its extraction found."""

    name: str
    source: str
    dir: str              # "" (OUT itself) or "<name>"
    frames: int = 0
    frames_used: int = 0

    @property
    def trajectory(self) -> str:
        return f"{self.dir}/trajectory.csv" if self.dir else "trajectory.csv"

    @property
    def config(self) -> str:
        return f"{self.dir}/film.toml" if self.dir else "film.toml"

    @property
    def overlays(self) -> str:
        return f"{self.dir}/overlays" if self.dir else "overlays"


# ------------------------------------------------------------------ checks before any write
def check_film(film: Path) -> None:
    """Raise :class:`InputError` unless ``film`` is a folder with a valid film.toml and frames."""
    from dropfilm.frames import list_frames
    film = Path(film)
    if not film.exists():
        raise InputError(f"{film}: {why_missing(film, 'film folder')}")
    if not film.is_dir():
        raise InputError(f"{film}: not a folder (a film is a folder with film.toml and frame images)")
    cfg = load_config(film / "film.toml")
    files = list_frames(film)
    if not files:
        raise InputError(f"{film}: no frame images (png, jpg, tif, bmp) in the folder")
    from dropfilm.extract import check_release_frame
    check_release_frame(cfg, files, film, warn=False)       # (the extraction warns of a late start)


def check_output(out: Path) -> bool:
    """Make sure ``out`` can be written; returns True when this call created it."""
    out = Path(out)
    created = not out.exists()
    check_output_dir(out)
    return created


def check_run_output(out: Path, films: Sequence[Path]) -> None:
    """Refuse (:class:`InputError`, one line), before OUT is made, an OUT that would mix the outputs into
    a film folder: OUT (or OUT/<film>, with several films) that is one of the films being read, or that
    holds another film (frames, or a film.toml dropfilm did not copy there:
    :func:`dropfilm.batch.foreign_film_folder`). The outputs include a film.toml copy, which would
    replace the film's own."""
    from dropfilm.batch import foreign_film_folder
    from dropfilm.trajectory import check_reachable
    out = Path(out)
    check_reachable(out)
    sources = {Path(f).resolve(): f for f in films}
    targets = [out] if len(films) == 1 else [out] + [out / n for n in film_names(films)]
    configs = [Path(f) / "film.toml" for f in films]
    for target in targets:
        t = target.resolve()
        for src, film in sources.items():
            if t == src:
                raise InputError(f"-o {out}: {target} is the film folder {film} being read; its film.toml "
                                 "and frames would be mixed with the outputs")
        why = foreign_film_folder(target, configs)
        if why is not None:
            raise InputError(f"-o {out}: {target} is another film folder ({why}); name an output folder "
                             "of its own")


def film_names(films: Sequence[Path]) -> list[str]:
    """Output names: each folder's name, made unique with -2, -3 ... in order
    (:func:`dropfilm.identify.drops.unique_names`: p/a, q/a, r/a-2 -> a, a-2, a-2-2)."""
    from dropfilm.identify.drops import unique_names
    return unique_names([Path(f).resolve().name for f in films], empty="film")


# ------------------------------------------------------------------ records written here
def resim_csv_text(ident) -> str:
    """resim.csv: per film and usable frame, the measured and re-simulated x, z, theta."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RESIM_COLUMNS)
    for r in ident.resim:
        for i in range(len(r.frame)):
            row = [r.name, int(r.frame[i]), repr(float(r.t_s[i]))]
            for c in CHANNELS:
                for v in (r.measured[c][i], r.simulated[c][i]):
                    v = float(v)
                    row.append(repr(v) if math.isfinite(v) else "")
            w.writerow(row)
    return buf.getvalue()


def _write_run_json(out: Path, films: Sequence[FilmOutput], extra: dict) -> None:
    data = {"dropfilm": __version__,
            "films": [{"name": f.name, "source": f.source, "dir": f.dir, "trajectory": f.trajectory,
                       "config": f.config, "overlays": f.overlays, "frames": f.frames,
                       "frames_used": f.frames_used} for f in films],
            **extra}
    atomic_write_text(out / "run.json", json.dumps(data, indent=1) + "\n")


RUN_RECORDS = ("run.json", "identification.json", "per_frame.csv", "resim.csv", "diagnosis.json",
               "diagnosis_residuals.csv", "report.html")


STAGE_PREFIX = ".dropfilm-run-"     # OUT/.dropfilm-run-<pid>-<random>: a run's records until they are ready
TRAJECTORY_NAME = "trajectory.csv"


def make_stage(out: Path) -> Path:
    """A new folder inside OUT for this run's records (same file system: they are moved by rename)."""
    return Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=out))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # (another user's process)
        return True
    return True


def remove_stale_stages(out: Path) -> None:
    """Remove the record folders of runs into OUT that were killed (their process is gone)."""
    for d in Path(out).glob(f"{STAGE_PREFIX}*"):
        try:
            pid = int(d.name[len(STAGE_PREFIX):].split("-")[0])
        except ValueError:
            continue
        if d.is_dir() and not _pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)


def publish_records(stage: Path, out: Path) -> None:
    """Move this run's records from ``stage`` into OUT, each by a rename that replaces the previous
    run's; then remove the previous run's records this run did not make (diagnosis.json after a
    --no-diagnose run) and its figures no longer drawn. report.html goes last: it is what a person
    opens, and it says what the records say."""
    stage, out = Path(stage), Path(out)
    names = [n for n in RUN_RECORDS if n != "report.html"] + ["report.html"]
    new_plots = stage / "plots"
    made = sorted(p.name for p in new_plots.glob("*.png")) if new_plots.is_dir() else []
    if made:
        (out / "plots").mkdir(exist_ok=True)
    for name in made:
        os.replace(new_plots / name, out / "plots" / name)
    if (out / "plots").is_dir():
        for old in (out / "plots").glob("*.png"):
            if old.name not in made:        # a figure of an earlier run whose record is gone
                old.unlink(missing_ok=True)
    for name in names:
        if (stage / name).is_file():
            os.replace(stage / name, out / name)
        else:
            (out / name).unlink(missing_ok=True)


def have_module(name: str) -> bool:
    """True when ``dropfilm.<name>`` can be imported (a stage being built may be absent)."""
    return importlib.util.find_spec(f"dropfilm.{name}") is not None


# ------------------------------------------------------------------ stages
EXTRACTION_RECORD = "extraction.json"


def _record_path(out: Path, fo: FilmOutput) -> Path:
    return out / (f"{fo.dir}/{EXTRACTION_RECORD}" if fo.dir else EXTRACTION_RECORD)


def reusable_extraction(out: Path, fo: FilmOutput, inputs: dict) -> dict | None:
    """An earlier run's extraction of this film in OUT, if it still stands: the record
    (``extraction.json``) of the same dropfilm version and the same inputs (film.toml and every
    frame file's name, size and modification time: :func:`dropfilm.batch.fingerprint`), with
    its trajectory.csv unchanged (SHA-256) and its overlays all there. Else None."""
    from dropfilm.batch import sha256_file
    try:
        rec = json.loads(_record_path(out, fo).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(rec, dict) or rec.get("dropfilm") != __version__ or rec.get("inputs") != inputs
            or not all(isinstance(rec.get(k), int) for k in ("frames", "frames_used"))):
        return None
    traj = out / fo.trajectory
    if not traj.is_file() or sha256_file(traj) != rec.get("trajectory_sha256"):
        return None
    names = rec.get("overlays")
    overlays = out / fo.overlays
    if not isinstance(names, list) or not all(isinstance(n, str) and (overlays / n).is_file() for n in names):
        return None
    # an unfit film's failure drawing and text (:func:`_inspect_paths`), listed in its record; an unfit
    # film's record without the list is of a dropfilm that drew none: extracted again, to draw it
    from dropfilm.extract import fit_for_identification
    drawn = rec.get("inspect", [] if fit_for_identification(rec["frames"], rec["frames_used"]) else None)
    if not isinstance(drawn, list) or not all(isinstance(n, str) and (out / n).is_file() for n in drawn):
        return None
    return rec


def _inspect_paths(fo: FilmOutput) -> list[str]:
    """Where an unfit film's failure drawing and text go, relative to OUT (beside its trajectory.csv:
    :func:`dropfilm.inspect.unfit_report`)."""
    from dropfilm.inspect import INSPECT_IMAGE, INSPECT_TEXT
    return [f"{fo.dir}/{n}" if fo.dir else n for n in (INSPECT_IMAGE, INSPECT_TEXT)]


def _extract_one(film: str, csv: str, overlays: str, progress: bool = False,
                 final_dir: str | None = None) -> tuple[int, int, str, str]:
    """Extract one film of a run (in this process or a worker's): (frames, usable, summary line, the
    failure summary: "" for a film fit for identification). ``final_dir``: where the CSV's folder is
    moved when complete, named in the texts instead of the folder it was written in."""
    from dropfilm.extract import extract_film
    s = extract_film(Path(film), Path(csv), overlays=Path(overlays), progress=progress)
    text, unfit = s.text(), s.unfit_text()
    if final_dir is not None:
        text, unfit = (t.replace(str(Path(csv).parent), str(final_dir)) for t in (text, unfit))
    return int(s.n_frames), int(s.n_usable), text, unfit


def extract_workers(workers: int | None, n_films: int) -> int:
    """Worker processes for extracting ``n_films`` films: ``workers``, at most one per film; 1 means in
    this process. The default is half the CPU count: each film's reader keeps a second core busy
    decoding ahead (:data:`dropfilm.frames.DECODE_AHEAD`), in a worker as in this process. On 2 cores
    that is this process: three 40-frame 1600 x 1200 films took 9.2-9.8 s here one after the other,
    9.3 s in two workers decoding ahead and 10.5 s in two single-core workers."""
    n = max(1, (os.cpu_count() or 1) // 2) if workers is None else int(workers)
    return max(1, min(n, n_films))


def extract_stage(films: Sequence[Path], out: Path, *, progress: bool, reuse: bool = True,
                  workers: int | None = None) -> list[FilmOutput]:
    """Extract each film into OUT (layout in the module doc); film.toml copied beside each CSV.

    With ``reuse``, a film whose extraction in OUT still stands (:func:`reusable_extraction`)
    is not extracted again: a second run into the same OUT (another method, the diagnosis
    added) costs only the stages after extraction. Otherwise the film is extracted into a folder
    of its own inside OUT and its trajectory.csv, overlays and failure drawing are moved into place
    when complete, then its record written: a run stopped half-way keeps the films finished, the
    previous extraction of the others as it was, and never a record vouching for a partial one (a
    record whose trajectory's SHA-256 is not the CSV's vouches for nothing).

    Several films to extract go to ``workers`` processes (:func:`extract_workers`; BLAS and OpenCV
    on one thread each, the reader decoding ahead on a second: :func:`dropfilm.workers.init_single_thread`);
    the trajectories are the same bytes as in this process.
    """
    from dropfilm.batch import fingerprint, sha256_file
    from dropfilm.extract import DETECTIONS_NAME, OVERLAY_GLOB
    from dropfilm.report import OVERLAY_SUFFIXES
    check_workers(workers)
    names = film_names(films)
    single = len(films) == 1
    outputs: list[FilmOutput | None] = [None] * len(films)
    todo = []
    for i, (film, name) in enumerate(zip(films, names)):
        fo = FilmOutput(name=name, source=str(Path(film).resolve()), dir="" if single else name)
        atomic_write_text(out / fo.config, (Path(film) / "film.toml").read_text(encoding="utf-8"))
        inputs = fingerprint(Path(film))
        rec = reusable_extraction(out, fo, inputs) if reuse else None
        if rec is not None:
            log.info("%s: unchanged since its extraction into %s: reused (%d frames, %d usable)", name, out,
                     rec["frames"], rec["frames_used"])
            outputs[i] = FilmOutput(name, fo.source, fo.dir, int(rec["frames"]), int(rec["frames_used"]))
            if rec.get("inspect") is not None:      # (an unfit film: said again, as when it was extracted)
                log.warning("%s: the trajectory reused from %s is unfit for identification (%d of %d frames "
                            "usable): why in %s", name, out, rec["frames_used"], rec["frames"],
                            " and ".join(str(out / n) for n in rec["inspect"]) or "the report")
            continue
        todo.append((i, fo, inputs))
    if not todo:
        return outputs
    # Each film is extracted into a folder of its own inside OUT (its trajectory.csv, overlays and any
    # failure drawing) and moved into place when complete (_publish_film): a run stopped half-way leaves
    # the previous extraction of a film not finished as it was, never a mixture of the two.
    xstage = make_stage(out)
    staged = {i: xstage / str(i) for i, _, _ in todo}

    def publish(i: int, fo: FilmOutput) -> None:
        src = staged[i]
        (out / fo.trajectory).parent.mkdir(parents=True, exist_ok=True)
        os.replace(src / TRAJECTORY_NAME, out / fo.trajectory)
        # the overlays and the reader's detections.json beside them
        new = sorted(p.name for p in (src / "overlays").iterdir() if p.is_file()) if (src / "overlays").is_dir() else []
        overlays = out / fo.overlays
        if new:
            overlays.mkdir(parents=True, exist_ok=True)
        for name in new:
            os.replace(src / "overlays" / name, overlays / name)
        if overlays.is_dir():
            for old in overlays.glob("overlay_*"):            # an earlier extraction's (PNG in older versions)
                if old.suffix.lower() in OVERLAY_SUFFIXES and old.name not in new:
                    old.unlink(missing_ok=True)
            if DETECTIONS_NAME not in new:
                (overlays / DETECTIONS_NAME).unlink(missing_ok=True)
        for rel in _inspect_paths(fo):                        # the failure drawing: this extraction's or none
            made = src / Path(rel).name
            if made.is_file():
                os.replace(made, out / rel)
            else:
                (out / rel).unlink(missing_ok=True)

    def done(i: int, fo: FilmOutput, inputs: dict, result: tuple[int, int, str, str]) -> None:
        frames, usable, text, unfit = result
        log.info("%s: %s", fo.name, text)
        if unfit:
            log.warning("%s", unfit)
        publish(i, fo)
        overlays = out / fo.overlays
        record = {"dropfilm": __version__, "source": fo.source, "inputs": inputs, "frames": frames,
                  "frames_used": usable, "trajectory_sha256": sha256_file(out / fo.trajectory),
                  "overlays": sorted(p.name for p in overlays.glob(OVERLAY_GLOB))}
        if unfit:                   # (a fit film's record is as before: no list)
            record["inspect"] = [n for n in _inspect_paths(fo) if (out / n).is_file()]
        atomic_write_text(_record_path(out, fo), json.dumps(record, indent=1) + "\n")
        outputs[i] = FilmOutput(fo.name, fo.source, fo.dir, frames, usable)

    try:
        _extract_films(todo, staged, done, out, progress=progress, workers=workers)
    finally:
        shutil.rmtree(xstage, ignore_errors=True)
    return outputs


def _extract_films(todo, staged, done, out: Path, *, progress: bool, workers: int | None) -> None:
    """Extract the films of ``todo`` ((index, FilmOutput, inputs)) each into its folder ``staged[index]``,
    here or in worker processes, calling ``done`` for each as it completes."""
    def args(i, fo):
        return fo.source, str(staged[i] / TRAJECTORY_NAME), str(staged[i] / "overlays")

    def final(fo):
        return str((out / fo.trajectory).parent)

    n = extract_workers(workers, len(todo))
    if n == 1:
        for i, fo, inputs in todo:
            done(i, fo, inputs, _extract_one(*args(i, fo), progress, final(fo)))
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from dropfilm.progress import ProgressBar
    from dropfilm.workers import init_single_thread, log_setup, pool_initargs
    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_single_thread, initargs=pool_initargs(log_setup())) as ex, \
            ProgressBar(total=len(todo), label=f"extract ({n} workers)", enabled=progress) as bar:
        jobs = {ex.submit(_extract_one, *args(i, fo), False, final(fo)): (i, fo, inputs) for i, fo, inputs in todo}
        try:
            for fut in as_completed(jobs):
                done(*jobs[fut], fut.result())
                bar.update()
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)      # the films finished keep their records
            raise


def identify_stage(out: Path, films: Sequence[FilmOutput], method: str = "output-error",
                   records: Path | None = None):
    """Pooled fit of the films' trajectories (``method`` of :data:`dropfilm.identify.METHODS`);
    writes identification.json, per_frame.csv and resim.csv (into ``records``, else OUT). Returns
    (drops, Identification)."""
    from dropfilm.identify import identify, load_drops
    drops = load_drops([out / f.trajectory for f in films], names=[f.name for f in films])   # (one film: not OUT's name)
    ident = identify(drops, method=method)
    dest = Path(records) if records is not None else out
    atomic_write_text(dest / "identification.json", ident.to_json())
    atomic_write_text(dest / "per_frame.csv", ident.per_frame_csv())
    atomic_write_text(dest / "resim.csv", resim_csv_text(ident))
    return drops, ident


def diagnosis_residuals_csv_text(diag, drops) -> str:
    """diagnosis_residuals.csv: per film and usable frame, measured - re-simulated per channel,
    with the baseline model (``<channel>_before``) and the final one (``<channel>_after``)."""
    from dropfilm.diagnose import residuals_of
    before = residuals_of(diag.baseline_fit, drops)
    after = residuals_of(diag.final_fit, drops)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("film", "frame", "t_s") + tuple(f"{c}_{k}" for c in CHANNELS for k in ("before", "after")))
    for r, b, a in zip(diag.baseline_fit.resim, before, after):
        for i in range(len(b["frame"])):
            row = [r.name, int(b["frame"][i]), repr(float(b["t_s"][i]))]
            for c in CHANNELS:
                for v in (b[c][i], a[c][i]):
                    row.append(repr(float(v)) if math.isfinite(v) else "")
            w.writerow(row)
    return buf.getvalue()


def diagnose_stage(out: Path, drops, baseline=None, workers: int | None = None, records: Path | None = None):
    """The diagnosis (:func:`dropfilm.diagnose.diagnose`): diagnosis.json and its residuals (into
    ``records``, else OUT)."""
    from dropfilm.diagnose import diagnose
    diag = diagnose(drops, baseline=baseline, workers=workers)
    dest = Path(records) if records is not None else out
    atomic_write_text(dest / "diagnosis.json", diag.to_json())
    if diag.baseline_fit is not None and diag.final_fit is not None:
        atomic_write_text(dest / "diagnosis_residuals.csv", diagnosis_residuals_csv_text(diag, drops))
    return diag


def diagnosis_headline(diag: dict) -> str:
    """The summary's one line on the diagnosis (diagnosis.json as a dict).

    "the seed model suffices" only when nothing is left unexplained and nothing is
    confounded: a mismatch beyond the noise that no effect explains is said as such,
    with its size, whatever was selected."""
    sel = list(diag.get("selected") or [])
    left = list(diag.get("unexplained") or [])
    conf = list(diag.get("confounded") or [])
    head = f"diagnosis: selected {', '.join(sel) if sel else 'nothing'}"
    if left:
        noise, final = diag.get("noise_floor") or {}, (diag.get("final") or {}).get("rms") or {}
        sizes = []
        for u in left:
            c = u.get("channel")
            rms, floor = final.get(c), noise.get(c)
            if c in ("x_m", "z_m") and rms is not None and floor:
                sizes.append(f"{c[0]} RMS {1e3 * rms:.3g} mm against a noise floor of {1e3 * floor:.2g} mm")
            elif c == "theta_deg" and rms is not None and floor:
                sizes.append(f"theta RMS {rms:.3g} deg against a noise floor of {floor:.2g} deg")
            else:
                sizes.append(c.replace("_m", "").replace("_deg", "") if c else "?")
        return head + "; a mismatch beyond the noise is left unexplained (" + "; ".join(sizes) + ")"
    if conf:
        return head + "; " + ("" if sel else "not the seed model alone: ") + "confounded, see below"
    return head + ("" if sel else " (the seed model suffices)")


def run_command(films: Sequence[Path], out: Path, progress: bool = True, diagnose: bool = True,
                method: str = "output-error", reuse: bool = True, workers: int | None = None) -> str:
    """Extract, identify (pooled), diagnose and report; returns the one-screen summary.

    Parameters
    ----------
    films : film folders (film.toml + frames), all of one store.
    out : output folder (created); layout in the module doc and contract.md.
    progress : progress bars on stderr (terminal only).
    diagnose : run the diagnosis stage (when the module is installed).
    method : identification method, "output-error" (default) or "equation-error" (the seed's).
    reuse : keep a film's extraction from an earlier run into OUT while its inputs are unchanged
        (:func:`extract_stage`); False extracts every film again.
    workers : worker processes for extracting several films (default: half the CPU count,
        :func:`extract_workers`) and for the diagnosis's refits (default: the CPU count); the results
        do not depend on it.
    """
    films = [Path(f) for f in films]
    if method not in ("output-error", "equation-error"):
        raise InputError(f"run: unknown method {method!r} (expected output-error or equation-error)")
    if not films:
        raise InputError("run: give at least one FILM folder")
    check_workers(workers)                        # a bad worker count is bad input, found before any write
    for film in films:
        check_film(film)
    check_distinct(films, "film", "run: ")
    out = Path(out)
    check_run_output(out, films)
    check_output(out)
    if len(films) > 1:
        for name in film_names(films):
            if (out / name).exists() and not (out / name).is_dir():
                raise InputError(f"{out / name}: is a file, where the film's output folder goes")
    from dropfilm.report import write_report
    remove_stale_stages(out)
    outputs = extract_stage(films, out, progress=progress, reuse=reuse, workers=workers)
    # The run's records are written into a folder of their own inside OUT and moved into OUT only when
    # they are all there (publish_records): a run stopped before then leaves the previous run's records
    # as they were, and never a mixture of the two.
    stage = make_stage(out)
    try:
        try:
            drops, ident = identify_stage(out, outputs, method=method, records=stage)
        except InputError as exc:
            unfit = unfit_films(outputs)
            if not unfit:
                raise
            # too few usable frames to identify: the report still shows what was extracted and why the
            # film(s) failed (the failure summary and drawing), and the error line says where it is
            _write_run_json(stage, outputs, {"diagnosis": False})
            write_report(out, records=stage)
            publish_records(stage, out)
            raise InputError(f"{exc}; unfit for identification: " + ", ".join(
                f"{f.name} ({f.frames_used} of {f.frames} frames usable)" for f in unfit)
                + f"; why, and the first frame not usable drawn, in {out / 'report.html'}") from None
        diag = None
        if diagnose and have_module("diagnose"):
            diag = diagnose_stage(out, drops, baseline=ident, workers=workers, records=stage)
        elif diagnose:
            log.warning("the diagnosis stage (dropfilm.diagnose) is not installed: skipped")
        _write_run_json(stage, outputs, {"diagnosis": diag is not None})
        write_report(out, records=stage)
        publish_records(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return summary_text(out, outputs, ident.to_dict(),
                        json.loads(diag.to_json()) if diag is not None else None)


def unfit_films(films: Sequence[FilmOutput]) -> list[FilmOutput]:
    """The films with fewer usable frames than :data:`dropfilm.extract.USABLE_PERCENT` per cent."""
    from dropfilm.extract import fit_for_identification
    return [f for f in films if not fit_for_identification(f.frames, f.frames_used)]


# ------------------------------------------------------------------ the summary
def _clip(line: str, width: int = 118) -> str:
    """One terminal line: the whole text is in diagnosis.json and report.html."""
    return line if len(line) <= width else line[:width - 3] + "..."


def _fmt(v, digits: int = 4) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}g}"


def summary_text(out: Path, films: Sequence[FilmOutput], ident: dict, diag: dict | None) -> str:
    """One screen: frames used per film, the coefficients with standard errors, the
    re-simulation deviation, what the diagnosis found and where the files are."""
    from dropfilm.extract import USABLE_PERCENT
    from dropfilm.identify.result import NOT_DETERMINED_MARK
    lines = [f"dropfilm run: {len(films)} film(s) -> {out}"]
    unfit = {f.name for f in unfit_films(films)}
    for f in films:
        lines.append(f"  {f.name}: {f.frames_used} of {f.frames} frames usable"
                     + ("; the trajectory is UNFIT for identification (under "
                        f"{USABLE_PERCENT} % usable): why, in the report"
                        if f.name in unfit else ""))
    lines.append(f"identification ({ident.get('method', '?')}, {ident.get('frames_used', '?')} frames pooled);"
                 " alpha in deg, alpha-dot in rad/s:")
    coeffs, se = ident.get("coefficients", {}), ident.get("std_errors", {})
    # a coefficient whose standard error exceeds it is marked (identification.json's determination)
    undetermined = set((ident.get("determination") or {}).get("not_determined") or [])
    cells = [f"{k:>4s} = {_fmt(v):>11s} +- {_fmt(se.get(k), 2):<8s}{'*' if k in undetermined else ' '}"
             for k, v in coeffs.items()]
    for i in range(0, len(cells), 3):
        lines.append("  " + "  ".join(cells[i:i + 3]))
    if undetermined:
        lines.append(f"  * {NOT_DETERMINED_MARK} (standard error larger than the coefficient)")
    rms = ident.get("trajectory_rms", {})
    lines.append(f"re-simulation rms deviation: x {_fmt(rms.get('x_m'), 3)} m, z {_fmt(rms.get('z_m'), 3)} m, "
                 f"theta {_fmt(rms.get('theta_deg'), 3)} deg")
    for r in ident.get("resim", []):
        # z and theta as the seed checks them (per cent of their travel); x in mm: x - U t travels only a
        # few mm in a drop without much drag, and a per cent of that says nothing about the fit
        pct, mx, tr = r.get("percent_of_travel", {}), r.get("max", {}), r.get("travel", {})
        x_mm = [None if v is None else 1e3 * v for v in (mx.get("x_m"), tr.get("x_m"))]
        lines.append(_clip(f"  {r.get('film')}: max deviation: z {_fmt((pct.get('z_m') or {}).get('max'), 2)} %, "
                           f"theta {_fmt((pct.get('theta_deg') or {}).get('max'), 2)} % of travel; "
                           f"x {_fmt(x_mm[0], 2)} mm (x - U t travels {_fmt(x_mm[1], 2)} mm)"))
    if diag is None:
        lines.append("diagnosis: not run")
    else:
        lines.append(diagnosis_headline(diag))
        for m in (diag.get("mismatches") or [])[:3]:
            lines.append(_clip(f"  mismatch {m.get('channel')} frames {m.get('frames')}: {m.get('text')}"))
        for c in (diag.get("confounded") or [])[:3]:
            lines.append(_clip(f"  cannot separate {' / '.join(c.get('ids', []))}: {c.get('text')}"))
    lines.append(f"report: {out / 'report.html'}")
    return "\n".join(lines)
