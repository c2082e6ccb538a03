"""Output-error against equation-error against the Cramer-Rao bound, and the speed of `dropfilm identify`.

    .venv/bin/python benchmarks/bench_identify.py [--seeds 20] [--levels good,seed] [--speed-runs 5] [--json PATH]

Accuracy: three drops simulated with SEED_TRUTH (C_L Eq. 13, C_M Eq. 12b), full tank,
theta0 = 1.8, 2.25, 2.75 deg, 40/38/36 frames at 64 fps, for each noise seed:
* "good": Gaussian noise 1 mm in x and z, 0.05 deg in theta (good image measurement);
* "seed": the seed's tolerance, uniform +-15 mm (+-0.5 mm on a print where the store is
  ~100 mm long) and +-2 deg.
For each method the RMS over the visited (alpha, alpha-dot) points of the C_L and C_M
errors, then the RMS over seeds; beside it the RMS of the Cramer-Rao bound the
output-error fit reports for the same points. Goal (issue 2): output-error within 1.2x
of the bound on both and better than equation-error on both.

Speed: `dropfilm identify` (a fresh process, output-error, pooled) on the three bundled
40-frame drops in fixtures/trajectories, median of N runs, and the in-process fit alone.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _record import Figures, write as write_record  # noqa: E402
from dropfilm.aero import cl_regressors, cm_regressors  # noqa: E402
from dropfilm.identify import equation_error, load_drops, output_error  # noqa: E402
from dropfilm.identify.known_truth import (SEED_ANGLE_HALF_WIDTH_DEG, SEED_POSITION_HALF_WIDTH_M,
                                           coefficient_function_errors, make_drops)

ROOT = Path(__file__).resolve().parents[1]
LEVELS = {
    "good": dict(sigma_position_m=1e-3, sigma_angle_deg=0.05, uniform=False),
    "seed": dict(sigma_position_m=SEED_POSITION_HALF_WIDTH_M, sigma_angle_deg=SEED_ANGLE_HALF_WIDTH_DEG,
                 uniform=True),
}


def _coloured_bound(fit, td) -> tuple[float, float]:
    """The RMS over the visited (alpha, alpha-dot) of the C_L and C_M standard deviations from the
    fit's coloured-residual covariance (``covariance_alt``, Morelli's correction), as
    coefficient_function_errors gives them from the white one."""
    a = np.concatenate([s.alpha_deg for s in td.truth])
    q = np.concatenate([s.alpha_dot for s in td.truth])
    C = np.asarray(fit.covariance_alt, float)
    out = []
    for X, blk in ((cl_regressors(a, q), slice(0, 6)), (cm_regressors(a, q), slice(6, 13))):
        out.append(float(np.sqrt(np.mean(np.einsum("...i,ij,...j->...", X, C[blk, blk], X)))))
    return tuple(out)


def accuracy(level: str, seeds) -> dict:
    """Per-method RMS coefficient-function errors over ``seeds`` at noise ``level``."""
    rows = {"oe": [], "ee": [], "bound": [], "coloured": [], "time": [], "converged": 0}
    for seed in seeds:
        td = make_drops(seed=seed, **LEVELS[level])
        t0 = time.perf_counter()
        oe = output_error(td.drops)
        rows["time"].append(time.perf_counter() - t0)
        rows["converged"] += int(oe.info["success"])
        ee = equation_error(td.drops, resimulate=False)
        e_oe = coefficient_function_errors(oe, td)
        e_ee = coefficient_function_errors(ee, td)
        rows["oe"].append((e_oe["cl_rms"], e_oe["cm_rms"]))
        rows["ee"].append((e_ee["cl_rms"], e_ee["cm_rms"]))
        rows["bound"].append((e_oe["cl_bound"], e_oe["cm_bound"]))
        rows["coloured"].append(_coloured_bound(oe, td))
    rms = lambda v: np.sqrt(np.mean(np.square(v), axis=0))
    out = {k: rms(rows[k]) for k in ("oe", "ee", "bound", "coloured")}
    out["n"] = len(rows["time"])
    out["converged"] = rows["converged"]
    out["median_fit_s"] = statistics.median(rows["time"])
    return out


def speed(runs: int) -> dict:
    csvs = sorted(str(p) for p in (ROOT / "fixtures" / "trajectories").glob("drop*/trajectory.csv"))
    exe = [sys.executable, "-m", "dropfilm", "identify", *csvs, "-q", "-o"]
    wall, cpu = [], []
    with tempfile.TemporaryDirectory() as d:
        for k in range(runs):
            t0 = time.perf_counter()
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(exe + [os.path.join(d, f"id{k}.json")], check=True, capture_output=True)
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            wall.append(time.perf_counter() - t0)
            cpu.append(c1.ru_utime - c0.ru_utime + c1.ru_stime - c0.ru_stime)
    drops = load_drops(csvs)
    fit = []
    for _ in range(runs):
        t0 = time.perf_counter()
        output_error(drops)
        fit.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import dropfilm.identify, scipy.optimize"], check=True)
    imports = time.perf_counter() - t0
    return {"cli_median_s": statistics.median(wall), "cli_all_s": wall, "cli_cpu_median_s": statistics.median(cpu), "fit_median_s": statistics.median(fit),
            "import_s": imports, "frames": [len(d) for d in drops]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--levels", default="good,seed")
    ap.add_argument("--speed-runs", type=int, default=5)
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    fig = Figures()
    details = {}
    logging.disable(logging.WARNING)       # the collinearity warnings are expected here
    print(f"# bench_identify on {os.uname().nodename}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    if args.speed_runs:
        s = speed(args.speed_runs)
        print(f"\nspeed: dropfilm identify, output-error, pooled, 3 drops of {s['frames']} frames")
        print(f"  CLI wall time median of {args.speed_runs}: {s['cli_median_s']:.2f} s  (target < 2 s)  "
              f"runs: {', '.join(f'{t:.2f}' for t in s['cli_all_s'])}")
        print(f"  CLI CPU time (user + sys) median: {s['cli_cpu_median_s']:.2f} s  (what the wall time is on an idle "
              f"machine; wall exceeds it when other processes share the 2 cores)")
        print(f"  in-process fit median: {s['fit_median_s']:.2f} s; python + imports: {s['import_s']:.2f} s")
        fig.add(f"dropfilm identify, 3 drops of {s['frames']} frames: wall time, median of {args.speed_runs} "
                "(target < 2 s)", round(s["cli_median_s"], 2), "s")
        fig.add("the same: CPU time (user + sys), median", round(s["cli_cpu_median_s"], 2), "s")
        fig.add("the fit alone, in process, median", round(s["fit_median_s"], 2), "s")
        fig.add("1-min load average after timing", round(os.getloadavg()[0], 2))
        details["speed"] = s
    for level in [l for l in args.levels.split(",") if l]:
        a = accuracy(level, range(args.seeds))
        print(f"\naccuracy at '{level}' noise ({LEVELS[level]}), {a['n']} seeds, "
              f"output-error converged in {a['converged']}/{a['n']}, median fit {a['median_fit_s']:.2f} s")
        print(f"  {'':6s} {'OE rms':>9s} {'EE rms':>9s} {'CR bound':>9s} {'OE/CR':>7s} {'EE/CR':>7s} {'OE/EE':>7s}"
              f" {'coloured':>9s} {'OE/col':>7s}")
        for j, f in enumerate(("C_L", "C_M")):
            oe, ee, cr, cc = a["oe"][j], a["ee"][j], a["bound"][j], a["coloured"][j]
            print(f"  {f:6s} {oe:9.4f} {ee:9.4f} {cr:9.4f} {oe / cr:7.2f} {ee / cr:7.2f} {oe / ee:7.2f}"
                  f" {cc:9.4f} {oe / cc:7.2f}")
        print("  goal: OE/CR <= 1.2 and OE/EE < 1 on both; 'coloured': the bound corrected for coloured residuals "
              "(std_errors_coloured), which on these white-noise drops should equal the CR bound")
        fig.add(f"'{level}' noise: output-error fits converged", f"{a['converged']} of {a['n']}")
        for j, f in enumerate(("C_L", "C_M")):
            oe, ee, cr = a["oe"][j], a["ee"][j], a["bound"][j]
            fig.add(f"'{level}' noise: {f} output-error RMS error", round(oe, 5))
            fig.add(f"'{level}' noise: {f} output-error / Cramer-Rao bound (goal <= 1.2)", round(oe / cr, 2))
            fig.add(f"'{level}' noise: {f} output-error / equation-error (goal < 1)", round(oe / ee, 2))
        details[level] = a
    if args.json:
        write_record(args.json, "bench_identify", fig, details, argv=argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
