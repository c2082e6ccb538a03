"""The issue's single drag film end to end, over seeds: synth -> run (extract, identify, diagnose).

    .venv/bin/python benchmarks/bench_diagnose_drag_film.py [--seeds 0,1,2,3,4] [--workers N] [--keep DIR] [--json PATH]

For each seed: `dropfilm synth D --scenario drag --seed S --size 800x600 --frames 36`, then
`dropfilm run D -o OUT` (the command line, as a user runs it), and from OUT/diagnosis.json:

* drag selected, with C_D0 within 20 % of the truth (0.3, from synth's truth.json);
* no other effect selected;
* no refit of any round that ends worse than the model it nests (`nested_excess` above 1) or
  that failed;
* the run's summary does not say "the seed model suffices" while anything is left unexplained.

Prints a markdown table and the pass count; the test's fast version is
tests/validation/test_diagnose_global.py (seed 4's trajectory, extracted once, in fixtures/diagnose-drag-s4).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _record import Figures, write as write_record  # noqa: E402
DROPFILM = [sys.executable, "-m", "dropfilm"]


def one(seed: int, work: Path, workers: int | None) -> dict:
    film, out = work / f"drag-s{seed}", work / f"out-s{seed}"
    subprocess.run(DROPFILM + ["synth", str(film), "--scenario", "drag", "--seed", str(seed), "--size", "800x600",
                               "--frames", "36"], check=True, capture_output=True, cwd=ROOT)
    cmd = DROPFILM + ["run", str(film), "-o", str(out)] + (["--workers", str(workers)] if workers else [])
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        return dict(seed=seed, ok=False, note=res.stderr.strip().splitlines()[-1:], time=dt)
    d = json.loads((out / "diagnosis.json").read_text())
    truth = json.loads((film / "truth.json").read_text())["effects"]["drag"]["CD0"]
    est = (d["effect_estimates"].get("drag") or {}).get("parameters", {}).get("CD0", float("nan"))
    tests = [c for rnd in d["rounds"] for c in rnd]
    worse = [f"{c['id']}@{c['round']}" for c in tests
             if c.get("failed") or (c.get("nested_excess") is not None and c["nested_excess"] > 1.0)]
    headline = next((ln for ln in res.stdout.splitlines() if ln.startswith("diagnosis:")), "")
    contradiction = bool(d["unexplained"]) and "suffices" in headline
    ok = (d["selected"] == ["drag"] and abs(est / truth - 1) <= 0.2 and not worse and not contradiction)
    return dict(seed=seed, ok=ok, selected=",".join(d["selected"]) or "-", est=est, truth=truth, worse=worse,
                headline=headline, time=dt, confounded=";".join("/".join(c["ids"]) for c in d["confounded"]) or "-")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the films and outputs in this folder")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        work = a.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = [one(s, work, a.workers) for s in seeds]
    print("| seed | selected | C_D0 (truth) | confounded | refits worse than nested | summary | run s | pass |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "est" not in r:
            print(f"| {r['seed']} | run failed: {r['note']} | | | | | {r['time']:.0f} | no |")
            continue
        print(f"| {r['seed']} | {r['selected']} | {r['est']:.4f} ({r['truth']}) | {r['confounded']} | "
              f"{','.join(r['worse']) or 'none'} | {r['headline']} | {r['time']:.0f} | {'yes' if r['ok'] else 'NO'} |")
    n = sum(r["ok"] for r in rows)
    print(f"\n{n}/{len(rows)} seeds pass")
    if a.json:
        fig = Figures()
        fig.add("seeds that pass (drag selected, C_D0 within 20 %, no refit worse than nested)", f"{n} of {len(rows)}")
        for r in rows:
            fig.add(f"seed {r['seed']}: C_D0 (truth {r.get('truth', 0.3)})", round(r.get("est", float("nan")), 4))
        fig.add("run time, median", round(sorted(r["time"] for r in rows)[len(rows) // 2], 0), "s")
        write_record(a.json, "bench_diagnose_drag_film", fig, {"rows": rows}, argv=argv)
    return 0 if n == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
