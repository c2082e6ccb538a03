"""Batch speed-up: `dropfilm batch` on N rendered films with 1 worker and with 2 workers.

Both timings are measured in this run, on this machine, on the same films (the
1-worker run is the baseline of the ratio). Each run writes into a fresh OUT, so
nothing is skipped. Target (issue 5): 2 workers at least 1.7x faster than 1 on 8 films.

    .venv/bin/python benchmarks/bench_batch.py [--films 8] [--frames 40] [--repeat 1]

A batch worker is one process on one core (dropfilm.batch._init_worker turns off
OpenCV's threads and the reader's decode-ahead thread): the films are the
parallel work. A third line times the fastest one-process alternative, the
films extracted one after another in this process with decode-ahead on (what
`dropfilm extract` does, ~1.4 cores), and the 2-worker speed-up over it is
printed too, so that neither baseline flatters the other.

The ratio is only meaningful on an otherwise idle machine with at least 2 cores:
the script prints the load average before and after so that a low ratio caused by
other work on the machine can be recognised.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _record import Figures, write as write_record  # noqa: E402

SCENARIOS = ("clean-a", "clean-b", "clean-c")


def render(root: Path, n_films: int, frames: int) -> float:
    import synth
    t0 = time.perf_counter()
    for i in range(n_films):
        synth.render_film(SCENARIOS[i % len(SCENARIOS)], root / f"film_{i:02d}", seed=100 + i,
                          overrides={"frames": frames})
    return time.perf_counter() - t0


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_batch(root: Path, out: Path, workers: int) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the worker processes) of one batch run."""
    from dropfilm.batch import batch_command
    c0, t0 = _children_cpu_s(), time.perf_counter()
    text, n_failed = batch_command(root, out, workers=workers, progress=False)
    dt, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    if n_failed:
        raise SystemExit(f"benchmark films failed:\n{text}")
    return dt, cpu


def timed_sequential(root: Path, out: Path, n_films: int) -> tuple[float, float]:
    """(wall s, CPU s of this process) extracting the films one by one here, decode-ahead on."""
    from dropfilm.extract import extract_film
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    for i in range(n_films):
        (out / f"film_{i:02d}").mkdir(parents=True, exist_ok=True)
        extract_film(root / f"film_{i:02d}", out / f"film_{i:02d}" / "trajectory.csv", progress=False)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return dt, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--films", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=1, help="timings per worker count (the best is kept)")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        load0 = os.getloadavg()
        t_render = render(tmp / "root", args.films, args.frames)
        times, cpus = {}, {}
        for workers in (1, 2):
            runs = []
            for r in range(args.repeat):
                out = tmp / f"out_w{workers}_r{r}"
                runs.append(timed_batch(tmp / "root", out, workers))
            times[workers], cpus[workers] = min(runs)
        seq = min(timed_sequential(tmp / "root", tmp / f"out_seq_r{r}", args.films) for r in range(args.repeat))
        differ = [f"film_{i:02d}" for i in range(args.films)
                  if len({(tmp / o / f"film_{i:02d}" / "trajectory.csv").read_bytes()
                          for o in ("out_w1_r0", "out_w2_r0", "out_seq_r0")}) != 1]
        load1 = os.getloadavg()
        speedup = times[1] / times[2]
        print(f"# dropfilm batch speed-up; {args.films} films x {args.frames} frames (1600x1200 PNG); "
              f"{os.cpu_count()} CPUs; load average before {load0[0]:.2f}, after {load1[0]:.2f}")
        print(f"# rendering the films took {t_render:.1f} s (not timed below)")
        print("# cores_used = worker CPU seconds / wall seconds (2.0 is the most 2 workers can get)")
        print(f"{'workers':>8s} {'wall_s':>8s} {'s_per_film':>10s} {'worker_cpu_s':>12s} {'cores_used':>10s} "
              f"{'speedup':>8s}")
        for w in (1, 2):
            print(f"{w:>8d} {times[w]:>8.2f} {times[w] / args.films:>10.2f} {cpus[w]:>12.2f} "
                  f"{cpus[w] / times[w]:>10.2f} {times[1] / times[w]:>8.2f}")
        print(f"{'seq':>8s} {seq[0]:>8.2f} {seq[0] / args.films:>10.2f} {seq[1]:>12.2f} "
              f"{seq[1] / seq[0]:>10.2f} {seq[0] / times[2]:>8.2f}   <- one process, decode-ahead on; "
              "speedup column = its time / 2-worker time")
        print(f"# outputs identical with 1 worker, 2 workers and one process: {not differ}"
              + (f" (differ: {', '.join(differ)}; was the source edited during the run?)" if differ else ""))
        print(f"# target: speed-up >= 1.70 with 2 workers: {'met' if speedup >= 1.7 else 'NOT met'} "
              f"({speedup:.2f}); over one process with decode-ahead: {seq[0] / times[2]:.2f}")
        if args.json:
            fig = Figures()
            fig.add(f"{args.films} films x {args.frames} frames 1600 x 1200, 1 worker", round(times[1], 2), "s")
            fig.add("the same, 2 workers", round(times[2], 2), "s")
            fig.add("the same, one process with decode-ahead", round(seq[0], 2), "s")
            fig.add("speed-up with 2 workers (target >= 1.70)", round(speedup, 2))
            fig.add("outputs identical with 1 worker, 2 workers and one process", "no" if differ else "yes")
            fig.add("1-min load average before", round(load0[0], 2))
            write_record(args.json, "bench_batch", fig)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
