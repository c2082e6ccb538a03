"""The identification's own floor in the rendered-campaign regime: the reader's errors replaced by white noise.

    .venv/bin/python benchmarks/bench_identify_floor.py [--seeds 12] [--draws 8] [--workdir DIR] [--json PATH]

For each seed the cloudy clean-a/b/c campaign of ``bench_reader_identify.py`` is rendered and read (or
taken from ``--workdir``, where an earlier run left it); then, ``--draws`` times, each drop's x, z and
theta are replaced by synth's truth at the same frames plus independent Gaussian noise of the reader's
own per-frame sigmas (its frames, times and weights kept), identified by output-error and scored as
``tests/validation/test_reader_identify.py`` scores the film: the coefficient-function errors against the white
and the coloured-residual bounds, pooled. What the film's figures add to these is the reader's; what
these are above 1 is the identification's (a nonlinear fit of 22 parameters to 3 x 40 frames) and, for
the coloured bound, the coloured-residual estimator's own bias on white residuals.

Measured (12 seeds x 8 draws): C_L 1.17x the white and 1.17x the coloured bound (error
0.0135; the film's 0.0202, 1.47x / 1.36x), C_M 1.17x / 1.15x (the film's 1.07x / 1.02x). On these
white residuals the coloured bound is 1.00x the white one; before its calibration (the hat matrix's
share of the residuals' autocovariance put back: identify.output._coloured_covariance) 0.87x, which
made the same figures 1.35x / 1.32x against it and the film's 1.53x / 1.15x.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_reader_identify import SCENARIOS, _score, _truth, campaign, pooled  # noqa: E402

from dropfilm.aero import PolynomialAero  # noqa: E402
from dropfilm.identify import load_drops, output_error  # noqa: E402
from dropfilm.workers import init_film_worker  # noqa: E402


def _film(root: Path, seed: int) -> dict:
    return campaign(root / f"seed{seed}", seed)


def _white(args) -> dict:
    root, seed, draw = args
    rng = np.random.default_rng(1000 * seed + draw)
    films = [root / f"seed{seed}" / f"{n}-{seed}" for n in SCENARIOS]
    drops = load_drops([f / "trajectory-auto.csv" for f in films])
    new, a, q = [], [], []
    for d, film in zip(drops, films):
        T = _truth(film, d.frame)
        new.append(replace(d, x_m=T["x_m"] + rng.standard_normal(len(d)) * d.sigma_x_m,
                           z_m=T["z_m"] + rng.standard_normal(len(d)) * d.sigma_z_m,
                           theta_deg=T["theta_deg"] + rng.standard_normal(len(d)) * d.sigma_theta_deg, corr=None))
        a.append(T["alpha_deg"])
        q.append(T["alpha_dot_rad_s"])
    truth = PolynomialAero.from_dict(json.loads((films[0] / "truth.json").read_text())["coefficients"])
    return _score(output_error(new, quiet=True), truth, np.concatenate(a), np.concatenate(q))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--workdir", type=Path, default=None, help="keep (and reuse) the rendered campaigns here")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.workdir or Path(tmp)
        seeds = range(args.seeds)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(2, mp_context=ctx, initializer=init_film_worker) as ex:
            films = list(ex.map(_film, [root] * len(seeds), seeds))
            white = list(ex.map(_white, [(root, s, k) for k in range(args.draws) for s in seeds]))
    fmt = lambda p: (f"C_L err {p['cl_err']:.4f}, {p['cl_white']:.2f}x white / {p['cl_coloured']:.2f}x coloured; "
                     f"C_M err {p['cm_err']:.5f}, {p['cm_white']:.2f}x / {p['cm_coloured']:.2f}x")
    print(f"film ({len(films)} campaigns):            {fmt(pooled(films))}")
    print(f"white noise of the reader's sigmas ({len(white)}): {fmt(pooled(white))}")
    ratio = np.sqrt(np.mean([r["cl_coloured"] ** 2 for r in white]) / np.mean([r["cl_white"] ** 2 for r in white]))
    print(f"coloured / white bound on the white residuals: C_L {ratio:.2f}")
    if args.json:
        from _record import Figures, write as write_record
        fig = Figures()
        for label, runs in (("film", films), ("white noise of the reader's sigmas", white)):
            p = pooled(runs)
            fig.add(f"{label} ({len(runs)}): C_L error", round(p["cl_err"], 4))
            fig.add(f"{label}: C_L error / white bound", round(p["cl_white"], 2))
            fig.add(f"{label}: C_M error", round(p["cm_err"], 5))
            fig.add(f"{label}: C_M error / white bound", round(p["cm_white"], 2))
        fig.add("coloured / white bound on the white residuals, C_L", round(float(ratio), 2))
        write_record(args.json, "bench_identify_floor", fig, {"films": films, "white": white}, argv=argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
