"""The diagnosis on single drops and small campaigns of simulated trajectories (no film).

    .venv/bin/python benchmarks/bench_diagnose_single.py [--seeds 0,1,2,3,4] [--drops 1,3]
        [--scenarios pull-up,push-over,camera-rising,camera-falling,clean] [--workers N] [--manoeuvre] [--json PATH]

Data: tests/helpers/diagnose_scenarios.py (each effect implemented there independently of
dropfilm.effects), 40 frames at a nominal 64 frames/s, white noise of 0.3 mm and 0.01 deg
(about what the product's reader achieves), one drop released at 2.25 deg or three at
1.8, 2.25, 2.75 deg. The scenarios of issue 25:

* pull-up, push-over: released in a steady manoeuvre at 2 deg/s (key: manoeuvre_deg_s);
* camera-rising: the camera speeds up from 57 to 63 frames/s over the film (mean 60,
  drift +9.2 Hz/s), film.toml says 64; camera-falling: 63 down to 57 (mean 60, -9.2 Hz/s)
  (key: the departure of frame_rate_hz from the nominal 64);
* clean: no effect.

Each passes when its effect is selected with the key parameter within 20 % (the frame rate:
of its departure from nominal), or reported confounded with a coefficient, and no wrong
effect is selected; clean passes when nothing is selected and nothing confounded. Also
counted: refits of any round that ended worse than the model they nest or failed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _record import Figures, write as write_record  # noqa: E402
from dropfilm.aero import COEFF_NAMES  # noqa: E402
from dropfilm.diagnose import NESTED_TOLERANCE, diagnose  # noqa: E402
from tests.helpers.diagnose_scenarios import make_scenario  # noqa: E402

DRIFT = 6.0 / (39.0 / 60.0)          # 6 Hz over the 39 frame intervals at a mean of 60 frames/s
SCENARIOS = {
    "pull-up": ("pull-up", {}, "aircraft-motion", "manoeuvre_deg_s", -2.0),
    "push-over": ("push-over", {}, "aircraft-motion", "manoeuvre_deg_s", 2.0),
    "camera-rising": ("frame-rate", {"frame_rate_hz": 60.0, "drift_hz_per_s": DRIFT}, "frame-rate",
                      "frame_rate_hz", 60.0),
    "camera-falling": ("frame-rate", {"frame_rate_hz": 60.0, "drift_hz_per_s": -DRIFT}, "frame-rate",
                       "frame_rate_hz", 60.0),
    "clean": ("clean", {}, None, None, None),
}
THETAS = {1: (2.25,), 3: (1.8, 2.25, 2.75)}


def row(label: str, seed: int, n_drops: int, workers: int | None, manoeuvre: bool = False) -> dict:
    name, params, eid, key, true = SCENARIOS[label]
    sc = make_scenario(name, seed, params=params, thetas_deg=THETAS[n_drops], sigma_pos_m=3e-4,
                       sigma_theta_deg=0.01)
    cands = None
    if manoeuvre:
        from dropfilm.effects import catalog
        cands = [e for e in catalog(sc.drops[0].cfg, manoeuvre=True).values() if e.modelled]
    t0 = time.perf_counter()
    dg = diagnose(sc.drops, candidates=cands, workers=workers)
    dt = time.perf_counter() - t0
    worse = sorted({f"{t.id}@{t.round}" for rnd in dg.rounds for t in rnd
                    if t.failed or (np.isfinite(t.nested_excess) and t.nested_excess > NESTED_TOLERANCE)})
    groups = [c["ids"] for c in dg.confounded]
    est = float("nan")
    if eid is not None:
        test = next((t for t in dg.candidates if t.id == eid), None)
        vals = [v for k, v in (test.parameters if test else {}).items() if k.split("@")[0] == key]
        est = float(np.mean(vals)) if vals else float("nan")
    if eid is None:
        ok = not dg.selected and not groups
    else:
        ref = 64.0 if key == "frame_rate_hz" else 0.0
        within = abs((est - ref) / (true - ref) - 1.0) <= 0.2
        selected_ok = eid in dg.selected and within
        conf_ok = any(g[0] == eid and any(p in COEFF_NAMES or p == "scale of all coefficients" for p in g[1:])
                      for g in groups)
        ok = (selected_ok or conf_ok) and all(s == eid for s in dg.selected)
    return dict(label=label, seed=seed, drops=n_drops, selected=",".join(dg.selected) or "-",
                confounded=";".join("/".join(g) for g in groups) or "-", est=est, true=true, worse=worse,
                ok=ok, time=dt)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--drops", default="1,3")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--manoeuvre", action="store_true",
                    help="aircraft-motion with the steady manoeuvre (catalog(manoeuvre=True))")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    a = ap.parse_args(argv)
    logging_quiet()
    rows = []
    print("| scenario | drops | seed | selected | confounded | key (truth) | refits worse than nested | s | pass |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label in a.scenarios.split(","):
        for nd in (int(n) for n in a.drops.split(",")):
            for seed in (int(s) for s in a.seeds.split(",")):
                r = row(label, seed, nd, a.workers, a.manoeuvre)
                rows.append(r)
                key = "-" if r["true"] is None else f"{r['est']:.3g} ({r['true']:g})"
                print(f"| {label} | {nd} | {seed} | {r['selected']} | {r['confounded']} | {key} | "
                      f"{','.join(r['worse']) or 'none'} | {r['time']:.0f} | {'yes' if r['ok'] else 'NO'} |",
                      flush=True)
    n = sum(r["ok"] for r in rows)
    print(f"\n{n}/{len(rows)} pass; refits left worse than nested: {sum(bool(r['worse']) for r in rows)} rows")
    if a.json:
        fig = Figures()
        for label in a.scenarios.split(","):
            for nd in (int(k) for k in a.drops.split(",")):
                rs = [r for r in rows if r["label"] == label and r["drops"] == nd]
                fig.add(f"{label}, {nd} drop{'s' if nd > 1 else ''}: diagnoses that pass", f"{sum(r['ok'] for r in rs)} of {len(rs)}")
        fig.add("rows with a refit left worse than nested", sum(bool(r["worse"]) for r in rows))
        write_record(a.json, "bench_diagnose_single", fig, {"rows": rows}, argv=argv)
    return 0 if n == len(rows) else 1


def logging_quiet() -> None:
    import logging
    logging.getLogger("dropfilm").setLevel(logging.ERROR)
    warnings.simplefilter("ignore")
    os.environ.setdefault("PYTHONWARNINGS", "ignore")


if __name__ == "__main__":
    sys.exit(main())
