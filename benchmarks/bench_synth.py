"""Benchmark of the synthetic film renderer (issue 3): speed and truth accuracy.

Run: .venv/bin/python benchmarks/bench_synth.py [--repeats 3] [--json PATH]

Speed: 40 frames at 1600 x 1200 (target: under 20 s, median of 3), for a mildly degraded
colour PNG film (clean-b), the heavy one (harsh, JPEG) and the 16-bit TIFF one (gray16);
the truth alone (trajectory + camera, no drawing) is the baseline in the same run.
Accuracy: every 3rd frame of noise-free 1600 x 1200 renders measured independently
(tests/helpers/synth_measure.py) against truth.csv; target 0.3 px.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import synth

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _record import Figures, write as write_record  # noqa: E402
from tests.validation.test_synth_truth import QUIET, check_film  # noqa: E402


def timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args()
    fig = Figures()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("speed: 40 frames at 1600 x 1200 (target < 20 s, median)")
        print(f"{'scenario':18s} {'median s':>9s} {'min s':>7s} {'max s':>7s} {'MB on disk':>10s}")
        for name, frames in (("truth only", False), ("clean-b", True), ("harsh", True), ("gray16", True)):
            sc = "clean-b" if name == "truth only" else name
            out = tmp / name.replace(" ", "_")
            ts = timed(lambda: synth.render_film(sc, out, seed=1, overrides={"frames": 40}, frames=frames),
                       args.repeats)
            mb = sum(p.stat().st_size for p in out.iterdir()) / 1e6
            print(f"{name:18s} {statistics.median(ts):9.2f} {min(ts):7.2f} {max(ts):7.2f} {mb:10.1f}")
            fig.add(f"render 40 frames 1600 x 1200, {name} (median of {args.repeats}; target < 20 s)",
                    round(statistics.median(ts), 2), "s")
        fig.add("1-min load average after timing", round(os.getloadavg()[0], 2))
        print()
        print("truth vs independent image measurement, 1600 x 1200, no noise (target < 0.3 px)")
        keys = ("roundel_u", "roundel_v", "roundel_diam", "tail_along", "tail_lateral", "length", "axis_deg")
        print(f"{'scenario':16s} {'frames':>6s} " + " ".join(f"{k:>12s}" for k in keys) + "   (max |error|, px; deg)")
        for name, over in (("clean-a", {}), ("clean-c", {}), ("ejection", {}), ("aircraft-motion", {}),
                           ("harsh", {"film": {"format": "png"}}), ("yaw", {})):
            out = tmp / f"acc_{name}"
            tr = synth.render_film(name, out, seed=2, overrides={"frames": 40, "degrade": QUIET, **over})
            frames = list(range(10, 41, 3))
            rows = check_film(out, tr, frames)
            worst = {k: max(abs(r[k]) for r in rows) for k in keys}
            print(f"{name:16s} {len(frames):6d} " + " ".join(f"{worst[k]:12.3f}" for k in keys))
            fig.add(f"{name}: largest truth - image error over {len(frames)} frames (target < 0.3 px)",
                    round(max(worst[k] for k in keys if k != "axis_deg"), 3), "px")
            fig.add(f"{name}: largest axis error", round(worst["axis_deg"], 3), "deg")
    if args.json:
        write_record(args.json, "bench_synth", fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
