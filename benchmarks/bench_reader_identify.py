"""End to end on rendered film: a campaign of three drops, extracted then identified.

For each seed the clean-a/b/c scenarios (release at 1.8, 2.25, 2.75 deg) are rendered
by ``synth`` at the given size, read by :func:`dropfilm.extract.extract_film`, loaded by
:func:`dropfilm.identify.load_drops` (the reader's per-frame sigmas become the fit's
relative weights) and identified by :func:`dropfilm.identify.output_error`. The
coefficient-function error is the RMS over the visited (alpha, alpha-dot) of truth.csv
of the identified C_L and C_M minus the true ones (truth.json "coefficients"); the
bounds are the RMS over the same points of the C_L, C_M standard deviation the
identification reports, from ``covariance`` (Cramer-Rao, white residuals with the
reader's per-frame sigmas as relative weights, scaled by the residual noise) and from
``covariance_alt`` (corrected for coloured residuals). The ratio is pooled over seeds
as sqrt(mean err^2) / sqrt(mean bound^2), as tests/identify/test_identify.py does.

    .venv/bin/python benchmarks/bench_reader_identify.py --seeds 4 --size 1600x1200 [--store-colour both] [--json PATH]

Each campaign is read twice by default: as extract_film does (``auto``: colour films'
stores in their colour projection where it helps) and in luma (the baseline), from the
same rendered frames.

Also reports the reader's per-frame tail sigma against its actual error (the
optimism factor of the weights) and the timing with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import synth
from dropfilm.aero import PolynomialAero, cl_regressors, cm_regressors
from dropfilm.extract import extract_film
from dropfilm.identify import load_drops, output_error

SCENARIOS = ("clean-a", "clean-b", "clean-c")


def _truth(film: Path, frames) -> dict:
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(f) for f in frames]
    return {k: tab[k][idx] for k in tab.dtype.names}


def campaign(workdir: Path, seed: int, *, width: int = 800, height: int = 600, frames: int = 40,
             degrade: dict | None = None, store_colour: str = "auto", cloud_cover: float | None = None,
             correlated: bool | str = False) -> dict:
    """Render (unless already rendered in ``workdir``), extract and identify one campaign; errors,
    bounds and reader diagnostics. ``store_colour``: extract_film's (auto: colour where it helps).
    ``cloud_cover``: the scenes' cloud cover instead of the scenarios' (0: a clear sky).
    ``correlated``: identify with the reader's per-frame channel correlations (output_error's);
    "both": the default fit, and the correlated one's figures under the key "correlated"."""
    workdir = Path(workdir)
    csvs, truths, reader = [], [], []
    for k, name in enumerate(SCENARIOS):
        film = workdir / f"{name}-{seed}"
        ov = {"camera": {"width_px": width, "height_px": height}, "frames": frames}
        if degrade:
            ov["degrade"] = dict(degrade)
        if cloud_cover is not None:
            ov["scene"] = {"cloud_cover": float(cloud_cover)}
        if not (film / "truth.csv").exists():
            synth.render_film(name, film, seed=1000 * seed + k, overrides=ov)
        out = film / f"trajectory-{store_colour}.csv"
        s = extract_film(film, out, store_colour=store_colour)
        t = s.trajectory
        T = _truth(film, t.frame)
        u = t.usable
        err_tail = np.hypot(t.tail_u_px - T["tail_u_px"], t.tail_v_px - T["tail_v_px"])[u]
        # sigma_tail_px is per coordinate: the 2-D error's expected square is 2 sigma^2
        reader.append(dict(film=name, n_usable=int(u.sum()), n_frames=len(t), in_colour=s.store_in_colour,
                           tail_rms=float(np.sqrt(np.mean(err_tail**2))),
                           tail_sigma_rms=float(np.sqrt(np.mean(2 * t.sigma_tail_px[u] ** 2))),
                           axis_rms=float(np.sqrt(np.mean((t.axis_deg - T["axis_deg"])[u] ** 2))),
                           axis_sigma_rms=float(np.sqrt(np.mean(t.sigma_axis_deg[u] ** 2))),
                           # the c.g.'s z and the axis angle's errors, and the correlation the reader gives them
                           z_err=(t.z_m - T["z_m"])[u].tolist(), theta_err=(t.theta_deg - T["theta_deg"])[u].tolist(),
                           corr_z_theta=float(np.median(t.corr_z_theta[u]))))
        csvs.append(out)
        truths.append(T)
    drops = load_drops(csvs)
    coeffs = json.loads((workdir / f"{SCENARIOS[0]}-{seed}" / "truth.json").read_text())["coefficients"]
    true_model = PolynomialAero.from_dict(coeffs)
    # the visited (alpha, alpha-dot): the truth at the frames the identification used
    a, q = [], []
    for d, T in zip(drops, truths):
        sel = np.isin(T["frame"], d.frame)
        a.append(T["alpha_deg"][sel])
        q.append(T["alpha_dot_rad_s"][sel])
    a, q = np.concatenate(a), np.concatenate(q)
    out = _score(output_error(drops, quiet=True, correlated=correlated is True), true_model, a, q)
    if correlated == "both":
        out["correlated"] = _score(output_error(drops, quiet=True, correlated=True), true_model, a, q)
    return dict(seed=seed, reader=reader, **out)


def _score(ident, true_model, a, q) -> dict:
    """Coefficient-function errors over the visited points, beside the white and coloured bounds."""
    m = ident.model
    el = m.cl_of(a, q) - true_model.cl_of(a, q)
    em = m.cm_of(a, q) - true_model.cm_of(a, q)
    Xl, Xm = cl_regressors(a, q), cm_regressors(a, q)

    def fstd(C):
        sl = np.sqrt(np.einsum("...i,ij,...j->...", Xl, C[:6, :6], Xl))
        sm = np.sqrt(np.einsum("...i,ij,...j->...", Xm, C[6:13, 6:13], Xm))
        return sl, sm

    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))
    wl, wm = fstd(ident.covariance)
    cl_, cm_ = fstd(ident.covariance_alt)
    spread = {"cl": float(np.std(true_model.cl_of(a, q))), "cm": float(np.std(true_model.cm_of(a, q)))}
    return dict(cl_rms=rms(el), cm_rms=rms(em), cl_white=rms(wl), cm_white=rms(wm),
                cl_coloured=rms(cl_), cm_coloured=rms(cm_), spread=spread,
                success=bool(ident.info["success"]), chi2=ident.info["chi2_per_dof"], noise=ident.noise)


def pooled(runs: list[dict]) -> dict:
    """Pooled ratios sqrt(mean err^2) / sqrt(mean bound^2) for both bounds."""
    out = {}
    for f in ("cl", "cm"):
        err = np.sqrt(np.mean([r[f + "_rms"] ** 2 for r in runs]))
        for b in ("white", "coloured"):
            bound = np.sqrt(np.mean([r[f + "_" + b] ** 2 for r in runs]))
            out[f"{f}_{b}"] = float(err / bound)
        out[f + "_err"] = float(err)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--store-colour", choices=("auto", "luma", "both"), default="both",
                    help="how the store is read (extract_film's store_colour); both: auto, with luma as the "
                         "baseline, on the same rendered films (default)")
    ap.add_argument("--cloud-cover", type=float, default=None,
                    help="the scenes' cloud cover instead of the scenarios' 0.35 (0: a clear sky, which shows "
                         "how much of the error the clouds behind the store's outline cause)")
    ap.add_argument("--correlated", action="store_true",
                    help="also identify with the reader's per-frame channel correlations (identify "
                         "--correlated-errors) and report it beside the default fit")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))
    modes = ("auto", "luma") if args.store_colour == "both" else (args.store_colour,)
    runs = {m: [] for m in modes}
    print(f"campaign {SCENARIOS} at {w}x{h}, {args.frames} frames, seeds "
          f"{args.first_seed}..{args.first_seed + args.seeds - 1}"
          f"{'' if args.cloud_cover is None else f', cloud cover {args.cloud_cover:g}'}; load {os.getloadavg()}")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            for mode in modes:
                t0 = time.perf_counter()
                r = campaign(Path(tmp), seed, width=w, height=h, frames=args.frames, store_colour=mode,
                             cloud_cover=args.cloud_cover, correlated="both" if args.correlated else False)
                runs[mode].append(r)
                rd = "; ".join(f"{x['film']} {x['n_usable']}/{x['n_frames']}"
                               f"{' colour' if x['in_colour'] else ''} tail {x['tail_rms']:.3f} "
                               f"(sigma {x['tail_sigma_rms']:.3f}) axis {x['axis_rms']:.4f} "
                               f"(sigma {x['axis_sigma_rms']:.4f})" for x in r["reader"])
                print(f"seed {seed} [{mode}]: C_L err {r['cl_rms']:.4f} bound white {r['cl_white']:.4f} coloured "
                      f"{r['cl_coloured']:.4f}; C_M err {r['cm_rms']:.5f} bound white {r['cm_white']:.5f} coloured "
                      f"{r['cm_coloured']:.5f}; ok={r['success']} chi2/dof {r['chi2']:.2f}  "
                      f"[{time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.2f}]")
                print(f"   reader: {rd}")
                sys.stdout.flush()
    for mode in modes:
        if args.correlated:
            p = pooled([r["correlated"] for r in runs[mode]])
            print(f"[{mode}, --correlated-errors] pooled over {len(runs[mode])} seeds: C_L err {p['cl_err']:.4f}, "
                  f"err/bound white {p['cl_white']:.2f} coloured {p['cl_coloured']:.2f}; C_M err {p['cm_err']:.5f}, "
                  f"err/bound white {p['cm_white']:.2f} coloured {p['cm_coloured']:.2f}")
        p = pooled(runs[mode])
        print(f"[{mode}] pooled over {len(runs[mode])} seeds: C_L err {p['cl_err']:.4f}, err/bound white "
              f"{p['cl_white']:.2f} coloured {p['cl_coloured']:.2f}; C_M err {p['cm_err']:.5f}, err/bound white "
              f"{p['cm_white']:.2f} coloured {p['cm_coloured']:.2f} (target <= 1.5)")
    if len(modes) == 2:
        a, b = pooled(runs["auto"]), pooled(runs["luma"])
        print(f"auto / luma pooled coefficient error: C_L {a['cl_err'] / b['cl_err']:.2f}, "
              f"C_M {a['cm_err'] / b['cm_err']:.2f}")
    if args.json:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _record import Figures, write as write_record
        fig = Figures()
        fig.add("campaigns", f"{args.seeds} of 3 drops, {w} x {h}, {args.frames} frames")
        for mode in modes:
            p = pooled(runs[mode])
            fig.add(f"[{mode}] C_L error, pooled", round(p["cl_err"], 4))
            fig.add(f"[{mode}] C_L error / white bound (target <= 1.5)", round(p["cl_white"], 2))
            fig.add(f"[{mode}] C_M error, pooled", round(p["cm_err"], 5))
            fig.add(f"[{mode}] C_M error / white bound (target <= 1.5)", round(p["cm_white"], 2))
        write_record(args.json, "bench_reader_identify", fig, {"runs": runs}, argv=argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
