"""The diagnosis proved end to end on rendered film: frames -> extraction -> identification -> diagnosis.

    .venv/bin/python benchmarks/bench_diagnose_film.py [--seeds 5] [--scenarios drag,interference,...]
        [--cache DIR] [--width 1600] [--workers 1]

For every scenario and seed, synth renders a campaign of three 40-frame films
of the built-in scenario, released at three attitudes (``CAMPAIGN_THETAS``; the
same store, one flight condition, the effect concealed in every film: film.toml
says nothing of it; ``clean`` is ``clean-b``, no effect); ``dropfilm.extract``
measures each, and the full diagnosis (all candidates, the product's
output-error fitter) runs on the three extracted trajectory.csv pooled. One
film alone cannot tell an aircraft flow field that fades within the first
frames from the polynomial in alpha (the store's alpha and its separation both
grow monotonically along one drop): three release attitudes can
(``--drops 1`` shows it). The truth is synth's truth.json (effect parameters,
coefficients) and truth.csv (the visited alpha and alpha-dot).

Printed: a markdown table (what was selected first, what was reported
confounded, the key parameter against the truth, the residual RMS after
against the noise floor estimated from the frames, the C_L and C_M RMS errors
over the visited points before -> after, the time of the diagnosis) and the
pass count per scenario, with the issue's criteria:

* drag, interference, ejection: the effect selected first, key parameter within 20 %;
* frame-rate, aircraft-motion: selected with the key parameter within 20 %, or
  reported confounded; never a wrong effect claimed as significant;
* clean: nothing selected, nothing claimed.

Rendered films and extracted trajectories are cached in ``--cache`` (default
benchmarks/.cache/film-study, not committed; ~100 MB a film at 1600x1200), keyed
by scenario, seed, width and release attitude. ``--reextract`` measures the
cached frames again (after a change to the reader); delete the cache after a
change to the renderer.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

KEY = {"drag": "CD0", "interference": "dCL0", "ejection": "w0_m_s", "frame-rate": "frame_rate_hz",
       "aircraft-motion": "az_m_s2"}
SYNTH_NAME = {"clean": "clean-b"}
DEFAULT_SCENARIOS = ("clean", "drag", "interference", "ejection", "frame-rate", "aircraft-motion")
DEFAULT_CACHE = Path(__file__).resolve().parent / ".cache" / "film-study"
# Release attitudes (deg, nose-down) of the three drops of a campaign: the clean
# campaign's (fixtures clean-a/b/c); the interference scenario's store needs a
# nose-up release near -5.7 deg to stay bounded (synth/scenarios/interference.toml).
CAMPAIGN_THETAS = {"interference": (-6.0, -5.7, -5.4)}
DEFAULT_THETAS = (1.8, 2.25, 2.75)


def prepare(name: str, seed: int, drop: int, n_drops: int, cache: Path, width: int, reextract: bool = False) -> Path:
    """Render and extract one film of a campaign (cached); returns its folder (film.toml, truth.*, trajectory.csv)."""
    import synth
    from dropfilm.extract import extract_film
    thetas = CAMPAIGN_THETAS.get(name, DEFAULT_THETAS)
    theta = thetas[drop] if n_drops > 1 else thetas[len(thetas) // 2]
    d = cache / f"{name}-w{width}-s{seed}-th{theta:+.2f}"
    csv = d / "trajectory.csv"
    if csv.exists() and not reextract:
        return d
    film = d / "film"
    if not (film / "rendered").exists():
        if film.exists():
            shutil.rmtree(film)
        over = {"release": {"theta_deg": theta}}
        if width != 1600:
            over["camera"] = {"width_px": width, "height_px": width * 3 // 4}
        # each film of a campaign gets its own noise: seed * 10 + drop
        synth.render_film(SYNTH_NAME.get(name, name), film, seed=seed * 10 + drop, overrides=over)
        (film / "rendered").write_text("")
    tmp = d / "trajectory.csv.part"
    extract_film(film, tmp, progress=False)
    for f in ("film.toml", "truth.json", "truth.csv"):
        shutil.copy2(film / f, d / f)
    os.replace(tmp, csv)
    return d


def coefficient_errors(coeffs: dict, truth: dict, visited: tuple) -> tuple[float, float]:
    """RMS error of C_L and C_M over the visited (alpha, alpha-dot) against synth's true model."""
    from dropfilm.aero import PolynomialAero
    m, t = PolynomialAero.from_dict(coeffs), PolynomialAero.from_dict(truth["coefficients"])
    a, q = visited
    return (float(np.sqrt(np.mean((m.cl_of(a, q) - t.cl_of(a, q)) ** 2))),
            float(np.sqrt(np.mean((m.cm_of(a, q) - t.cm_of(a, q)) ** 2))))


def key_estimate(dg, name: str) -> float:
    """The diagnosis's estimate of the scenario's key parameter (from the selected or tested fit)."""
    key = KEY[name]
    est = dg.effect_estimates.get(name) or {}
    params = est.get("parameters", est)
    if not params:
        tested = [c for c in dg.candidates if c.id == name]
        params = tested[-1].parameters if tested else {}
    vals = [v for k, v in params.items() if k.split("@")[0] == key]
    return float(np.mean(vals)) if vals else float("nan")


def study_row(name: str, dirs: list[Path]) -> dict:
    from dropfilm.diagnose import CHANNELS, diagnose
    from dropfilm.identify import load_drops
    truth = json.loads((dirs[0] / "truth.json").read_text())
    a, q = [], []
    for d in dirs:
        tab = np.genfromtxt(d / "truth.csv", delimiter=",", names=True)
        ok = np.isfinite(tab["alpha_deg"]) & np.isfinite(tab["alpha_dot_rad_s"]) & (tab["dropped"] == 0)
        a.append(tab["alpha_deg"][ok])
        q.append(tab["alpha_dot_rad_s"][ok])
    visited = (np.concatenate(a), np.concatenate(q))
    drops = load_drops([d / "trajectory.csv" for d in dirs])
    t0 = time.perf_counter()
    dg = diagnose(drops)
    dt = time.perf_counter() - t0
    key = KEY.get(name)
    est = key_estimate(dg, name) if key else float("nan")
    true = float(truth["effects"][name][key]) if key else float("nan")
    cl0, cm0 = coefficient_errors(dg.baseline_coefficients, truth, visited)
    cl1, cm1 = coefficient_errors(dg.final_coefficients, truth, visited)
    ratio = max(dg.final_rms[c] / dg.noise[c] for c in CHANNELS)
    conf = ["/".join(c["ids"]) for c in dg.confounded]
    within = bool(np.isfinite(est) and abs(est / true - 1) <= 0.2) if key else False
    if name == "clean":
        ok_ = not dg.selected and not conf
    elif name in ("drag", "interference", "ejection"):
        ok_ = bool(dg.selected) and dg.selected[0] == name and within
    else:
        ok_ = (name in dg.selected and within) or any(c["ids"][0] == name for c in dg.confounded)
    wrong = [s for s in dg.selected if s != name]
    return dict(name=name, selected=",".join(dg.selected) or "-", confounded=";".join(conf) or "-",
                est=est, true=true, ratio=ratio, cl=(cl0, cl1), cm=(cm0, cm1), time=dt,
                frames=int(sum(len(dr) for dr in drops)), ok=ok_ and not wrong, wrong=wrong)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    ap.add_argument("--width", type=int, default=1600, help="image width, px (height 3/4 of it)")
    ap.add_argument("--workers", type=int, default=1, help="processes rendering and extracting")
    ap.add_argument("--drops", type=int, default=3, choices=(1, 3), help="films per campaign (pooled)")
    ap.add_argument("--reextract", action="store_true", help="extract the cached frames again")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    names = args.scenarios.split(",")
    jobs = [(n, s) for n in names for s in range(args.seed0, args.seed0 + args.seeds)]
    films = [(n, s, k) for n, s in jobs for k in range(args.drops)]
    args.cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        fdirs = list(pool.map(prepare, *zip(*films), [args.drops] * len(films), [args.cache] * len(films),
                              [args.width] * len(films), [args.reextract] * len(films)))
    dirs = [fdirs[i * args.drops:(i + 1) * args.drops] for i in range(len(jobs))]
    print(f"# {len(films)} films ({args.drops} per campaign) rendered and extracted (or cached) in "
          f"{time.perf_counter() - t0:.0f} s; {args.width}x{args.width * 3 // 4}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("| scenario | seed | frames used | selected | confounded | key est / true | RMS/noise after | "
          "C_L err before -> after | C_M err before -> after | time s | pass |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for (name, seed), d in zip(jobs, dirs):
        r = study_row(name, d)
        rows.append(r)
        kv = f"{r['est']:.4g} / {r['true']:.4g}" if np.isfinite(r["true"]) else "-"
        print(f"| {name} | {seed} | {r['frames']} | {r['selected']} | {r['confounded']} | {kv} | {r['ratio']:.2f} | "
              f"{r['cl'][0]:.3g} -> {r['cl'][1]:.3g} | {r['cm'][0]:.3g} -> {r['cm'][1]:.3g} | "
              f"{r['time']:.1f} | {'yes' if r['ok'] else 'NO'} |", flush=True)
    print()
    for name in names:
        rs = [r for r in rows if r["name"] == name]
        print(f"{name}: {sum(r['ok'] for r in rs)}/{len(rs)} pass; wrong effects claimed: "
              f"{sum(bool(r['wrong']) for r in rs)}; diagnosis time median {np.median([r['time'] for r in rs]):.1f} s")
    if args.json:
        from _record import Figures, write as write_record
        fig = Figures()
        fig.add("films", f"{len(films)} ({args.drops} per campaign), {args.width} x {args.width * 3 // 4}")
        for name in names:
            rs = [r for r in rows if r["name"] == name]
            fig.add(f"{name}: campaigns that pass", f"{sum(r['ok'] for r in rs)} of {len(rs)}")
            fig.add(f"{name}: wrong effects claimed", sum(bool(r["wrong"]) for r in rs))
            fig.add(f"{name}: diagnosis time, median", round(float(np.median([r["time"] for r in rs])), 1), "s")
        write_record(args.json, "bench_diagnose_film", fig, {"rows": rows}, argv=argv)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
