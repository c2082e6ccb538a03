"""The diagnosis study: concealed effects over seeds, and the speed of one diagnosis.

    .venv/bin/python benchmarks/bench_diagnose.py [--seeds 5] [--scenarios drag,ejection,...] [--speed-only] [--json PATH]

Data: tests/helpers/diagnose_scenarios.py (three drops pooled, 40 frames at 64 frames/s,
1 mm / 0.05 deg Gaussian noise; each effect implemented there independently of
dropfilm.effects). For every scenario and seed it runs the full diagnosis (all
candidates) and prints a markdown table: what was selected (first), what was
reported confounded, the key parameter against the truth, RMS before/after
against the noise floor, C_L and C_M RMS errors before/after over the visited
(alpha, alpha-dot), and the time. Then the speed target: one 40-frame film
(a single drop) diagnosed with all candidates.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _record import Figures, write as write_record  # noqa: E402
from dropfilm.diagnose import CHANNELS, diagnose  # noqa: E402
from tests.helpers.diagnose_scenarios import (KEY, SCENARIOS, coefficient_errors, key_estimate,  # noqa: E402
                                              make_scenario, quick_fit)


FIT = {"product": None, "quick": quick_fit}


def _row(name: str, seed: int, fitter: str = "product") -> dict:
    sc = make_scenario(name, seed)
    t0 = time.perf_counter()
    dg = diagnose(sc.drops, fit=FIT[fitter])
    dt = time.perf_counter() - t0
    key = KEY.get(name)
    est = key_estimate(dg, name) if key else float("nan")
    true = sc.truth.get(key, float("nan")) if key else float("nan")
    cl0, cm0 = coefficient_errors(dg.baseline_coefficients, sc)
    cl1, cm1 = coefficient_errors(dg.final_coefficients, sc)
    ratio = max(dg.final_rms[c] / dg.noise[c] for c in CHANNELS)
    conf = ["/".join(c["ids"]) for c in dg.confounded]
    if name == "clean":
        ok = not dg.selected and not conf
    elif name in ("drag", "interference", "ejection"):
        ok = bool(dg.selected) and dg.selected[0] == name and abs(est / true - 1) <= 0.2
    else:
        sel_ok = name in dg.selected and abs(est / true - 1) <= 0.2
        conf_ok = any(c["ids"][0] == name for c in dg.confounded)
        ok = (sel_ok or conf_ok) and all(s == name for s in dg.selected)
    wrong = [s for s in dg.selected if s != name]
    return dict(name=name, seed=seed, selected=",".join(dg.selected) or "-", confounded=";".join(conf) or "-",
                est=est, true=true, ratio=ratio, cl=(cl0, cl1), cm=(cm0, cm1), time=dt, ok=ok and not wrong,
                wrong=wrong)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seed0", type=int, default=0, help="first seed")
    ap.add_argument("--fitter", choices=tuple(FIT), default="product",
                    help="product: dropfilm.identify.output_error (default); quick: the tests' reference fitter")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    rows = []
    fig = Figures()
    if not args.speed_only:
        print("| scenario | seed | selected | confounded | key est / true | RMS/noise after | "
              "C_L err before -> after | C_M err before -> after | time s | pass |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name in args.scenarios.split(","):
            for seed in range(args.seed0, args.seed0 + args.seeds):
                r = _row(name, seed, args.fitter)
                rows.append(r)
                kv = f"{r['est']:.4g} / {r['true']:.4g}" if np.isfinite(r["true"]) else "-"
                print(f"| {name} | {seed} | {r['selected']} | {r['confounded']} | {kv} | {r['ratio']:.2f} | "
                      f"{r['cl'][0]:.3g} -> {r['cl'][1]:.3g} | {r['cm'][0]:.3g} -> {r['cm'][1]:.3g} | "
                      f"{r['time']:.1f} | {'yes' if r['ok'] else 'NO'} |", flush=True)
        print()
        for name in args.scenarios.split(","):
            rs = [r for r in rows if r["name"] == name]
            print(f"{name}: {sum(r['ok'] for r in rs)}/{len(rs)} pass; wrong effects claimed: "
                  f"{sum(bool(r['wrong']) for r in rs)}")
            fig.add(f"{name}: diagnoses that pass", f"{sum(r['ok'] for r in rs)} of {len(rs)}")
            fig.add(f"{name}: wrong effects claimed", sum(bool(r["wrong"]) for r in rs))
    # speed: one 40-frame film, all candidates
    # (each round's candidates in worker processes, the default, against all in this process)
    sc = make_scenario("drag", 0, thetas_deg=(2.25,))
    times, out = {}, {}
    for w in (None, 1):
        t0 = time.perf_counter()
        dg = diagnose(sc.drops, fit=FIT[args.fitter], workers=w)
        times[w], out[w] = time.perf_counter() - t0, dg.to_json()
    print(f"\nspeed ({args.fitter} fitter, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores): one "
          f"40-frame film (drag concealed), all {len(dg.candidates)} candidates, {sum(len(r) for r in dg.rounds) + 1} "
          f"fits: {times[None]:.1f} s with the default workers (target < 30 s), {times[1]:.1f} s in one process "
          f"({times[1] / times[None]:.2f}x); the same diagnosis: {out[None] == out[1]}; selected {list(dg.selected)}")
    fig.add(f"one 40-frame drop (drag concealed), {args.fitter} fitter, default workers (target < 30 s)",
            round(times[None], 1), "s")
    fig.add("the same, in one process", round(times[1], 1), "s")
    fig.add("the same diagnosis either way", "yes" if out[None] == out[1] else "no")
    fig.add("1-min load average after timing", round(os.getloadavg()[0], 2))
    fig.add("selected", ", ".join(dg.selected) or "-")
    if args.json:
        write_record(args.json, "bench_diagnose", fig, {"rows": rows}, argv=argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
