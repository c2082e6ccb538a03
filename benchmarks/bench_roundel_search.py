"""The roundel's whole-frame search on the first frames of ``random`` films (any marking, any fuselage).

    .venv/bin/python benchmarks/bench_roundel_search.py --seeds 240 279 [--size 1600x1200] [--json out.json]

For each seed of the inclusive range the film's first two frames are rendered (``synth --scenario random``)
and the first is searched by :func:`dropfilm.locate.roundel.locate_roundel`, as the reader's first frame
is: once with the frame's colour (the product's way on a colour film) and once on its luma alone (the
baseline, in the same process on the same frames; on a grey film the two are the same). A roundel is found
when its centre lies within FOUND_PX of the truth's. Printed per film: the error, the marking's style, its
outer ring's match with the fuselage and its ring count; then both runs' found fractions, the median error
of the found, and the mean search time per frame.

Acceptance seeds (benchmarks/bench_generalise.py's ACCEPTANCE_SEEDS) are refused: they are held out.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_generalise as bg  # noqa: E402
from _record import Figures, write as write_record  # noqa: E402
import synth  # noqa: E402
from dropfilm.frames import to_gray  # noqa: E402
from dropfilm.locate import roundel  # noqa: E402

FOUND_PX = 2.0


def search_film(seed: int, work: Path, size: tuple[int, int]) -> dict:
    """Render seed's first two frames into ``work`` and search the first with and without its colour."""
    film = work / str(seed)
    bg.render(seed, film, scenario="random", width=size[0], height=size[1], frames=2)
    truth = synth.read_truth(film)
    tu, tv = float(truth["roundel_u_px"][0]), float(truth["roundel_v_px"][0])
    path = sorted(p for p in film.iterdir() if p.name.startswith("frame_"))[0]
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    gray = to_gray(image)
    out = {"seed": seed}
    for key, colour in (("colour", image if image.ndim == 3 else None), ("luma", None)):
        t0 = time.perf_counter()
        fit, _ = roundel.locate_roundel(gray, colour=colour)
        out[f"{key}_s"] = time.perf_counter() - t0
        out[f"{key}_err_px"] = float(np.hypot(fit.u - tu, fit.v - tv)) if fit else float("inf")
    app = json.loads((film / "truth.json").read_text())["appearance"]["roundel"]
    out.update(style=app["style"], outer_match=app.get("outer_match"), rings=len(app["rings"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs=2, metavar=("FIRST", "LAST"), required=True,
                    help="an inclusive range of development seeds")
    ap.add_argument("--size", default="1600x1200", help="frame size WxH (default 1600x1200)")
    ap.add_argument("--json", type=Path, help="write the figures, the commit and the machine to this file")
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds[0], args.seeds[1] + 1))
    held = sorted(set(seeds) & set(bg.ACCEPTANCE_SEEDS))
    if held:
        ap.error(f"seeds {held[0]}-{held[-1]} are the held-out acceptance set (bench_generalise.py)")
    w, h = (int(x) for x in args.size.lower().split("x"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="roundel-search-") as tmp:
        for s in seeds:
            r = search_film(s, Path(tmp), (w, h))
            rows.append(r)
            print(f"{s}: colour {r['colour_err_px']:.3g} px, luma {r['luma_err_px']:.3g} px  "
                  f"({r['style']}, outer ring {r['outer_match']}, {r['rings']} rings)", flush=True)
    summary = {}
    for key in ("colour", "luma"):
        err = np.array([r[f"{key}_err_px"] for r in rows])
        found = err < FOUND_PX
        summary[key] = {"found": int(found.sum()), "films": len(rows),
                        "median_err_px": float(np.median(err[found])) if found.any() else float("nan"),
                        "mean_s": float(np.mean([r[f"{key}_s"] for r in rows]))}
        print(f"{key:6s}: found within {FOUND_PX:g} px on {found.sum()}/{len(rows)} films, median error of the "
              f"found {summary[key]['median_err_px']:.3f} px, {summary[key]['mean_s']:.2f} s a frame")
    if args.json:
        fig = Figures()
        for key in ("colour", "luma"):
            sm = summary[key]
            fig.add(f"{key}: films whose roundel is found within {FOUND_PX:g} px", f"{sm['found']} of {sm['films']}")
            fig.add(f"{key}: median error of the found", round(sm["median_err_px"], 3), "px")
            fig.add(f"{key}: mean search time", round(sm["mean_s"], 2), "s/frame")
        write_record(args.json, "bench_roundel_search", fig, {"films": rows, "summary": summary}, argv=argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
