"""The ``dropfilm`` command line: parsing and printing only.

Every subcommand calls one library function; bad input raises
:class:`dropfilm.errors.InputError`, which is printed as one line on stderr with
exit status 2. Each handler below belongs to the module it calls.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from dropfilm import __version__
from dropfilm.errors import InputError

log = logging.getLogger("dropfilm")


def _add_common(p: argparse.ArgumentParser, top: bool = False) -> None:
    """-q and -v, on the top-level parser and on each subcommand's: accepted before or after the
    subcommand. A subcommand's default is SUPPRESS, so that its parser does not reset what was given
    before the subcommand's name."""
    default = False if top else argparse.SUPPRESS
    p.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="no progress bars or info messages")
    p.add_argument("-v", "--verbose", action="store_true", default=default,
                   help="debug messages on stderr, and a traceback for an unexpected error")


EXIT_STATUSES = """exit status:
  0    success (extract: also for a film with under 90 % of its frames usable; why is on stderr)
  1    batch: at least one film failed (see OUT/batch.csv); any command: an unexpected internal
       error, reported in one line ending "--verbose shows where"
  2    bad input: one line on stderr, "dropfilm: error: ...", naming the file or key at fault
       (a missing or malformed film.toml or CSV, an implausible value, an output path that cannot
       or must not be written); also a command-line usage error
  130  interrupted (Ctrl-C)

-o FILE (extract, identify, diagnose): "-" or /dev/stdout writes the result to standard output
(the summary then goes to stderr); a symlink is written through to its target; a device, FIFO or
socket, and the command's own inputs, are refused."""


# ---------------------------------------------------------------- extract (frame reader)
def _result_out(args):
    """Where a command's summary goes: stderr when its result (-o - or /dev/stdout) takes stdout."""
    from dropfilm.trajectory import is_stdout
    return sys.stderr if is_stdout(args.output) else sys.stdout


def _trajectory_inputs(trajectories, config) -> list[Path]:
    """The files identify and diagnose read (the CSVs, the film.toml beside each or --config)."""
    paths = [Path(p) for p in trajectories]
    return paths + ([Path(config)] if config else [p.parent / "film.toml" for p in paths])


def _cmd_extract(args) -> int:
    from dropfilm.extract import extract_film
    from dropfilm.frames import input_files
    from dropfilm.trajectory import check_output_dir, check_output_file
    film_inputs = input_files(Path(args.film))
    check_output_file(Path(args.output), inputs=film_inputs)
    if args.overlays:
        check_output_dir(Path(args.overlays), "--overlays")
        if Path(args.film).is_dir() and Path(args.overlays).resolve() == Path(args.film).resolve():
            raise InputError(f"--overlays {args.overlays}: is the film folder {args.film}; the overlays "
                             "would be mixed into its frames")
    first = args.template == "first-frame"
    hint = _hint(args)
    summary = extract_film(Path(args.film), Path(args.output),
                           overlays=Path(args.overlays) if args.overlays else None,
                           template=Path(args.template) if args.template and not first else None,
                           progress=not args.quiet, template_from_first_frame=first,
                           store_colour=args.store_colour, hint=hint)
    print(summary.text(), file=_result_out(args))
    unfit = summary.unfit_text()
    if unfit:               # (under 90 % usable: why, on stderr, shown even with --quiet)
        sys.stdout.flush()
        print(unfit, file=sys.stderr)
    return 0


def _hint(args):
    """--hint's words as a Hint on the film's frames (None without --hint)."""
    if not args.hint:
        return None
    from dropfilm.extract import hint_for_film
    film = Path(args.film)
    if not film.is_dir():
        from dropfilm.errors import why_missing
        raise InputError(f"{film}: {why_missing(film, 'film folder')}" if not film.exists() else
                         f"{film}: not a folder (a film is a folder with film.toml and frame images)")
    return hint_for_film(film, args.hint)


_HINT_WORDS = ("help the reader find the store: its tail and nose in pixels on one frame, as an image viewer "
               "shows them (u from the left edge, v down from the top): tail=U,V nose=U,V, optionally "
               "roundel=U,V (the roundel's centre) and frame=N (default: the film's first frame on disk). "
               "Replaces film.toml's [hint] table")
_HINT_HELP = _HINT_WORDS + "; give it after FILM. dropfilm inspect draws it on its frame"


# ---------------------------------------------------------------- inspect
def _cmd_inspect(args) -> int:
    from dropfilm.inspect import inspect_command
    frame = None
    if args.frame is not None:
        try:
            frame = int(args.frame)
        except ValueError:
            raise InputError(f"--frame {args.frame!r}: expected a frame number (an integer)") from None
    print(inspect_command(Path(args.film), Path(args.output), frame=frame, hint_items=args.hint,
                          progress=not args.quiet))
    return 0


# ---------------------------------------------------------------- identify
def _cmd_identify(args) -> int:
    from dropfilm.identify import identify_command
    from dropfilm.trajectory import check_output_file
    inputs = _trajectory_inputs(args.trajectories, args.config)
    check_output_file(Path(args.output), inputs=inputs)
    if args.per_frame:
        check_output_file(Path(args.per_frame), "--per-frame", inputs=inputs)
        from dropfilm.trajectory import is_stdout
        if is_stdout(args.per_frame) and is_stdout(args.output):
            raise InputError(f"--per-frame {args.per_frame} and -o {args.output}: both to standard output; "
                             "name a file for one of them")
    result_text = identify_command([Path(p) for p in args.trajectories],
                                   config=Path(args.config) if args.config else None,
                                   method=args.method, output=Path(args.output),
                                   per_frame=Path(args.per_frame) if args.per_frame else None,
                                   correlated=args.correlated_errors)
    print(result_text, file=_result_out(args))
    return 0


# ---------------------------------------------------------------- diagnose
def _cmd_diagnose(args) -> int:
    from dropfilm.diagnose import diagnose_command
    from dropfilm.trajectory import check_output_file
    check_output_file(Path(args.output), inputs=_trajectory_inputs(args.trajectories, args.config))
    text = diagnose_command([Path(p) for p in args.trajectories],
                            config=Path(args.config) if args.config else None,
                            output=Path(args.output), workers=args.workers)
    print(text, file=_result_out(args))
    return 0


# ---------------------------------------------------------------- run / batch / report
def _cmd_run(args) -> int:
    from dropfilm.pipeline import run_command
    print(run_command([Path(p) for p in args.films], Path(args.output), progress=not args.quiet,
                      diagnose=not args.no_diagnose, method=args.method, reuse=not args.re_extract,
                      workers=args.workers))
    return 0


def _cmd_batch(args) -> int:
    from dropfilm.batch import batch_command
    text, n_failed = batch_command(Path(args.root), Path(args.output), workers=args.workers,
                                   scheduler=args.scheduler, progress=not args.quiet)
    print(text)
    return 1 if n_failed else 0


def _cmd_report(args) -> int:
    from dropfilm.report import report_command
    print(report_command(Path(args.output_dir)))
    return 0


# ---------------------------------------------------------------- init / check (a user's own film)
def _cmd_init(args) -> int:
    from dropfilm.newfilm import init_command
    print(init_command(Path(args.film)))
    return 0


def _cmd_check(args) -> int:
    from dropfilm.newfilm import check_command
    print(check_command(Path(args.film)))
    return 0


# ---------------------------------------------------------------- synth
def _cmd_synth(args) -> int:
    import tomllib

    import synth
    if args.list:
        for name, desc in synth.list_scenarios().items():
            print(f"{name:18s} {desc}")
        return 0
    if not args.output or not args.scenario:
        raise InputError("synth: give OUT and --scenario NAME (or --list)")
    overrides: dict = {}
    if args.size:
        try:
            w, h = (int(v) for v in args.size.lower().split("x"))
        except ValueError:
            raise InputError(f"synth --size: expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {args.size!r}") from None
        overrides["camera"] = {"width_px": w, "height_px": h}
    if args.frames is not None:
        overrides["frames"] = args.frames
    for item in args.set or ():
        key, sep, value = item.partition("=")
        try:
            parsed = tomllib.loads(f"v = {value}")["v"] if sep else None
        except tomllib.TOMLDecodeError:
            parsed = None
        if parsed is None or not key:
            raise InputError(f"synth --set: expected SECTION.KEY=VALUE (a TOML value), got {item!r}")
        *path, last = key.split(".")
        node = overrides
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(f"synth --set {key}: {part} is not a table of the scenario")
        node[last] = parsed
    truth = synth.render_film(args.scenario, Path(args.output), seed=args.seed, overrides=overrides or None,
                              randomize=args.randomize)
    print(f"rendered {truth.n_frames} frames of scenario {args.scenario!r} (seed {args.seed}) to {args.output}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``dropfilm``: the common options, then one subparser a command (``_add_<command>``)."""
    parser = argparse.ArgumentParser(
        prog="dropfilm",
        description="Store trajectories, lift and pitching moment from drop-test film "
                    "(measure each frame, reduce, identify, re-simulate, diagnose).",
        epilog=EXIT_STATUSES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"dropfilm {__version__}")
    _add_common(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_extract, _add_init, _add_check, _add_inspect, _add_identify, _add_diagnose, _add_run,
                _add_batch, _add_report, _add_synth):
        add(sub)
    return parser


def _add_extract(sub) -> None:
    """``dropfilm extract``."""
    p = sub.add_parser("extract", help="measure every frame of a film folder into trajectory.csv",
                       description="Find the roundel, the aircraft axis and the store in every frame of FILM "
                                   "(a folder with film.toml and one image per frame) and write trajectory.csv.")
    p.add_argument("film", metavar="FILM", help="film folder (film.toml + frame images)")
    p.add_argument("-o", "--output", required=True, metavar="CSV",
                   help="trajectory.csv to write (- or /dev/stdout: to standard output; a symlink is "
                        "written through to its target)")
    p.add_argument("--overlays", metavar="DIR", help="write QA images (one JPEG a frame) with the detections drawn")
    p.add_argument("--template", metavar="IMAGE", help="roundel template image, or 'first-frame': cut it from the first "
                                                       "frame where the ring model finds the roundel (default: the ring model)")
    p.add_argument("--store-colour", choices=("auto", "luma"), default="auto",
                   help="auto (default): on colour film, read the store in the colour projection that best "
                        "separates it from the sky, if that beats luma's contrast-to-noise by 1.5x; luma: always "
                        "in luma (grey)")
    p.add_argument("--hint", nargs="+", metavar="KEY=U,V", help=_HINT_HELP)
    _add_common(p)
    p.set_defaults(func=_cmd_extract)


def _add_init(sub) -> None:
    """``dropfilm init``."""
    p = sub.add_parser("init", help="write a commented film.toml for a folder of frames, to fill in",
                       description="For a new film (a folder of scanned frames, one image each, numbered in "
                                   "their names): write FILM/film.toml with every key commented (its unit, "
                                   "default and where to find it: the store's drawing and weight sheet, the "
                                   "flight log, the camera's speed), the frames found and their numbering, "
                                   "release_frame set to the first frame, and the values that cannot be read "
                                   "from the frames left as \"FILL IN\" placeholders, which extract, run and "
                                   "check refuse until numbers replace them. An existing film.toml is never "
                                   "replaced (exit status 2).")
    p.add_argument("film", metavar="FILM", help="the folder of frame images (png, jpg, tif, bmp; a frame number "
                                                "in each name)")
    _add_common(p)
    p.set_defaults(func=_cmd_init)


def _add_check(sub) -> None:
    """``dropfilm check``."""
    p = sub.add_parser("check", help="validate a film folder's film.toml and frames, as extract reads them",
                       description="Read FILM/film.toml as extract does (every key and its range, the release "
                                   "frame against the frames on disk) and the frames' headers, and print what "
                                   "the film is: frames, store, flight, camera. Bad input (a missing or "
                                   "unfilled key, an implausible value, no frames) is one line, exit status 2.")
    p.add_argument("film", metavar="FILM", help="film folder (film.toml + frame images)")
    _add_common(p)
    p.set_defaults(func=_cmd_check)


def _add_inspect(sub) -> None:
    """``dropfilm inspect``."""
    p = sub.add_parser("inspect", help="draw what the reader found in one frame (the fits, every candidate)",
                       description="Measure FILM's frames in order up to frame N (the reader tracks from frame to "
                                   "frame, as extract measures them) and write DIR/inspect.png: that frame with the "
                                   "roundel's fitted rings, the aircraft's reference edge, the store's fitted "
                                   "silhouette, axis and ends, and every candidate the searches considered "
                                   "(accepted green, rejected red, the best rejected of each kind orange; labelled "
                                   "with their scores), with zoomed insets of the roundel and the store's ends and a "
                                   "legend. The candidate list and the frame's measurement (usable or why not, tail, "
                                   "axis, length, sigmas) are printed and written to DIR/inspect.txt.")
    p.add_argument("film", metavar="FILM", help="film folder (film.toml + frame images)")
    p.add_argument("--frame", metavar="N", help="the frame to inspect, by its number (default: the film's first "
                                                "frame on disk); the frames before it are measured first")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="folder to write inspect.png and inspect.txt into (made if missing)")
    p.add_argument("--hint", nargs="+", metavar="KEY=U,V",
                   help=_HINT_WORDS + ", as extract's --hint does; drawn on its frame. Give it after FILM")
    _add_common(p)
    p.set_defaults(func=_cmd_inspect)


def _add_drops(p, help: str) -> None:
    """The trajectories pooled in one fit, and the one film.toml for all of them (identify, diagnose)."""
    p.add_argument("trajectories", nargs="+", metavar="TRAJ.csv", help=help)
    p.add_argument("--config", metavar="film.toml", help="one film.toml for all the CSVs")


def _add_identify(sub) -> None:
    """``dropfilm identify``."""
    p = sub.add_parser("identify", help="identify C_L and C_M (Eqs. 9, 11) from one or more trajectory.csv",
                       description="Fit the seed's polynomial models of C_L and C_M to one or several drops "
                                   "(pooled) and re-simulate. film.toml is read from beside each CSV unless "
                                   "--config is given.")
    _add_drops(p, "trajectory.csv of each drop (dropfilm extract's), pooled in one fit; film.toml "
                  "beside each unless --config")
    p.add_argument("--method", choices=("output-error", "equation-error"), default="output-error",
                   help="output-error (default: integrate Eq. 5, fit positions) or equation-error (the seed's)")
    p.add_argument("-o", "--output", required=True, metavar="JSON",
                   help="identification.json to write (- or /dev/stdout: to standard output)")
    p.add_argument("--per-frame", metavar="CSV", help="per-frame alpha, alpha-dot, C_L, C_D, C_M (default: beside the JSON)")
    p.add_argument("--correlated-errors", action="store_true",
                   help="weigh each frame's x, z, theta residuals with the reader's error correlations "
                        "(trajectory.csv's corr_* columns; its c.g. and axis angle share the store axis's error): "
                        "the likelihood and Cramer-Rao bound of correlated errors (output-error only)")
    _add_common(p)
    p.set_defaults(func=_cmd_identify)


def _add_diagnose(sub) -> None:
    """``dropfilm diagnose``."""
    p = sub.add_parser("diagnose", help="locate model/film mismatches and test candidate physics",
                       description="Identify, then test each effect of the catalog (drag, interference, "
                                   "ejection, frame-rate, aircraft-motion, apparent-mass) against the residuals.")
    _add_drops(p, "trajectory.csv of each drop, pooled; film.toml beside each unless --config")
    p.add_argument("-o", "--output", required=True, metavar="JSON",
                   help="diagnosis.json to write (- or /dev/stdout: to standard output)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for each round's candidate refits (default: CPU count; the result "
                        "does not depend on it)")
    _add_common(p)
    p.set_defaults(func=_cmd_diagnose)


def _add_run(sub) -> None:
    """``dropfilm run``."""
    p = sub.add_parser("run", help="extract, identify, diagnose and report one or more films",
                       description="The whole job: OUT/trajectory.csv (OUT/<film>/ when several), "
                                   "identification.json, diagnosis.json, report.html and plots.")
    p.add_argument("films", nargs="+", metavar="FILM",
                   help="film folder(s) (film.toml + frame images), all of one store; pooled")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output folder (made if missing); not a film folder. A re-run into it reuses "
                        "unchanged extractions and replaces the records only when its own are ready")
    p.add_argument("--no-diagnose", action="store_true", help="skip the diagnosis stage")
    p.add_argument("--method", choices=("output-error", "equation-error"), default="output-error",
                   help="identification method (default output-error; equation-error is the seed's)")
    p.add_argument("--re-extract", action="store_true",
                   help="extract every film again (by default a film extracted into OUT by an earlier run "
                        "is reused while its film.toml and frame files are unchanged)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes for extracting several films at once (default: half the CPU "
                        "count, each film decoding ahead on a second core) and for the diagnosis's refits "
                        "(default: CPU count); the results do not depend on it")
    _add_common(p)
    p.set_defaults(func=_cmd_run)


def _add_batch(sub) -> None:
    """``dropfilm batch``."""
    p = sub.add_parser("batch", help="extract every film folder under ROOT in parallel",
                       description="Every folder under ROOT holding a film.toml is extracted to "
                                   "OUT/<film>/trajectory.csv; OUT/batch.csv lists each film's status. "
                                   "Films whose inputs are unchanged since their outputs were written are skipped.")
    p.add_argument("root", metavar="ROOT",
                   help="folder searched for film folders (each with a film.toml); symlinks are followed")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output folder: OUT/<film>/trajectory.csv and OUT/batch.csv (made if missing; "
                        "not a film folder)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="parallel worker processes (default: CPU count)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler address (tcp://host:port)")
    _add_common(p)
    p.set_defaults(func=_cmd_batch)


def _add_report(sub) -> None:
    """``dropfilm report``."""
    p = sub.add_parser("report", help="(re)write report.html and the plots of a run's OUT folder",
                       description="Draw the figures (OUT/plots/*.png) and write OUT/report.html again from "
                                   "the records dropfilm run left in OUT (run.json, trajectory.csv, "
                                   "identification.json, diagnosis.json, ...).")
    p.add_argument("output_dir", metavar="OUT", help="the output folder of dropfilm run")
    _add_common(p)
    p.set_defaults(func=_cmd_report)


def _add_synth(sub) -> None:
    """``dropfilm synth``."""
    p = sub.add_parser("synth", help="render a synthetic drop-test film with its truth",
                       description="Render a film folder (film.toml + frames) and its truth (truth.csv, "
                                   "truth.json) from a scenario of synth/scenarios.")
    p.add_argument("output", nargs="?", metavar="OUT", help="film folder to write (film.toml, frames, truth)")
    p.add_argument("--scenario", metavar="NAME", help="the scenario to render (--list shows them)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="random seed of the noise and (with --randomize) the look (default 0)")
    p.add_argument("--list", action="store_true", help="list the scenarios")
    p.add_argument("--size", metavar="WxH", help="image size in pixels (default the scenario's, 1600x1200)")
    p.add_argument("--frames", type=int, metavar="N", help="number of frames (default the scenario's)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override one scenario key, e.g. --set degrade.noise_percent=0 (repeatable)")
    p.add_argument("--randomize", action="store_true",
                   help="draw the film's look (store paint and shape, roundel, aircraft, sky or terrain, "
                        "degradation, format) from the seed, written to truth.json's appearance; always on "
                        "for the random scenario")
    _add_common(p)
    p.set_defaults(func=_cmd_synth)


def _quiet_opencv(verbose: bool) -> None:
    """OpenCV's own log off (on with --verbose): a frame it cannot decode is reported once, as a row's
    reason and one warning line, not also as OpenCV's multi-line ERROR from inside its TIFF reader. Set
    for this process and, through the environment, for the worker processes it starts."""
    os.environ["OPENCV_LOG_LEVEL"] = "INFO" if verbose else "SILENT"
    try:
        import cv2.utils.logging as cv_log
        cv_log.setLogLevel(cv_log.LOG_LEVEL_INFO if verbose else cv_log.LOG_LEVEL_SILENT)
    except (ImportError, AttributeError):   # pragma: no cover - an OpenCV build without its logging module
        pass


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    level = logging.DEBUG if args.verbose else (logging.ERROR if args.quiet else logging.WARNING)
    logging.basicConfig(level=level, format="dropfilm: %(levelname)s: %(message)s", stream=sys.stderr)
    _quiet_opencv(args.verbose)
    import warnings

    from dropfilm.workers import warnings_to_debug
    try:
        with warnings.catch_warnings():
            # a library's RuntimeWarning (NumPy's overflow on implausible numbers) is a debug line, not
            # printed, nor raised where a caller's filter makes warnings errors
            warnings.filterwarnings("default", category=RuntimeWarning)
            warnings_to_debug()
            return int(args.func(args) or 0)
    except InputError as exc:
        msg = " ".join(str(exc).split())
        print(f"dropfilm: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dropfilm: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # a file that could not be read or written after the checks (a disk full, a permission changed)
        if args.verbose:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dropfilm: error: {where}{exc.strerror or type(exc).__name__}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - one line for a user; the traceback with --verbose
        if args.verbose:
            raise
        msg = " ".join(str(exc).split())[:300]
        print(f"dropfilm: error: {args.command} failed ({type(exc).__name__}: {msg}); "
              f"--verbose shows where", file=sys.stderr)
        return 1
