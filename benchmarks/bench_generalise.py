"""Generalisation benchmark: the frame reader on films of looks it was not tuned on.

Each film is rendered by ``synth`` (scenario ``random`` by default: the store's paint, fins,
roundel rings, aircraft, sky or terrain and a degradation class all drawn from the seed) into a
temporary folder, measured by :func:`dropfilm.extract.extract_film` (what ``dropfilm extract``
runs) and compared with the film's truth.csv:

* usable fraction: frames the reader calls usable among those the truth calls usable
  (``gate_pass == 1`` and neither ``dropped`` nor ``truncated``); target >= 98 % on every film;
* false detections: frames called usable whose tail is more than 1 px from the truth; target 0;
* RMS over the frames called usable of the roundel centre's error (px, Euclidean), the tail's
  (px, Euclidean), the store axis angle's (deg) and the store length's (px); targets on a mild
  film 0.1 px, 0.2 px, 0.04 deg, 0.4 px, twice those on a heavy or a terrain film (the class is
  truth.json's ``appearance``: ``degradation`` "mild" | "heavy", ``terrain`` true | false);
* speed: the extraction's wall time against a plain ``cv2.imread`` loop over the same frame files
  in the same process, the two in turn ``--repeats`` times, medians (ratio; target <= 1.5, pooled
  as total over total).

``--campaigns`` adds three-drop campaigns: three consecutive seeds of the set (the acceptance set's
36 make 12), rendered again with the release attitudes of clean-a/b/c (``release.theta_deg`` 1.8,
2.25, 2.75, as ``--set release.theta_deg=...``), extracted, identified pooled by output-error (what
``dropfilm identify`` runs) and by the seed's equation-error method on the same trajectories. The
C_L and C_M errors over the visited (alpha, alpha-dot) against the bounds the identification
reports are bench_reader_identify.py's figures (its ``_score`` and ``pooled``); targets, pooled
over the campaigns: error within 2x the bound, and below equation-error's. Each drop has its own
seed: with one seed for all three the films share the noise's random stream (camera shake, grain)
as well as the look, their reader errors are alike, and the coefficient errors came out 0.35x the
reported bound (clean-b, 800 x 600, seeds 100 and 101) against 1.1-1.6x with a seed per drop.
The timing runs are in the per-film set only (a campaign's films are timed once, not scored).

The acceptance set (ACCEPTANCE_* below) is held out: it runs only as a whole, with its fixed
settings, when neither ``--dev`` nor ``--seeds`` is given. Development runs:

    .venv/bin/python benchmarks/bench_generalise.py --dev [--campaigns] [--json out.json]
    .venv/bin/python benchmarks/bench_generalise.py --seeds 100 101 --size 800x600 --scenario harsh --class heavy
    .venv/bin/python benchmarks/bench_generalise.py [--campaigns] --json benchmarks/results/bench_generalise.json   # the acceptance set

Films run in parallel over ``--workers`` processes (default 2), each held to one thread
(:func:`dropfilm.workers.init_film_worker`: BLAS and OpenCV on one thread, no decode-ahead
threads), so the speed ratio is a one-core figure; ``--workers 1`` runs in this process with the
product's default threading instead.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))   # bench_reader_identify, when imported from tests

import synth  # noqa: E402
from _record import Figures, write as write_record  # noqa: E402
from bench_reader_identify import _score, _truth, pooled  # noqa: E402
from dropfilm.aero import PolynomialAero  # noqa: E402
from dropfilm.extract import extract_film  # noqa: E402
from dropfilm.frames import list_frames  # noqa: E402
from dropfilm.identify import equation_error, load_drops, output_error  # noqa: E402
from dropfilm.workers import init_film_worker  # noqa: E402

# The acceptance set: held out, fixed here. 40 frames: the existing scenarios' default, written here
# so that a change of the scenario's default does not change the set.
ACCEPTANCE_SEEDS = tuple(range(9000, 9036))
ACCEPTANCE_SCENARIO = "random"
ACCEPTANCE_SIZE = (1600, 1200)
ACCEPTANCE_FRAMES = 40
ACCEPTANCE_CAMPAIGNS = 12            # the acceptance seeds in consecutive threes
DEV_SEEDS = tuple(range(100, 106))   # development films: never among the acceptance seeds
RELEASE_THETAS_DEG = (1.8, 2.25, 2.75)   # clean-a/b/c's release attitudes (synth/scenarios)

FALSE_TAIL_PX = 1.0                  # a usable frame's tail farther than this from the truth is a false detection
TARGETS = {
    "usable_fraction": 0.98,         # on every film
    "false_detections": 0,           # on every film
    "rms": {"roundel_px": 0.1, "tail_px": 0.2, "axis_deg": 0.04, "length_px": 0.4},   # a mild film
    "hard_factor": 2.0,              # the RMS targets' factor on a heavy or terrain film
    "speed_ratio": 1.5,              # extraction / decode loop, pooled
    "bound_ratio": 2.0,              # campaigns: coefficient error / reported bound, pooled
}
RMS_KEYS = ("roundel_px", "tail_px", "axis_deg", "length_px")
# A film whose first extraction takes more than this many times the speed target's time is timed
# once: a struggling reader (a full-frame search on every frame) can take minutes per film.
REPEAT_LIMIT = 3.0


# ---------------------------------------------------------------- one film

def render(seed: int, out: Path, *, scenario: str, width: int, height: int, frames: int,
           overrides: dict | None = None, images: bool = True):
    """Render one film as ``dropfilm synth OUT --scenario S --seed N --size WxH --frames F`` does
    (``overrides``: more keys, as its ``--set section.key=value``; ``images`` False: film.toml and
    the truth only)."""
    ov = {"camera": {"width_px": int(width), "height_px": int(height)}, "frames": int(frames)}
    for k, v in (overrides or {}).items():
        ov[k] = {**ov.get(k, {}), **v} if isinstance(v, dict) else v
    return synth.render_film(scenario, out, seed=seed, overrides=ov, frames=images)


def film_class(truth_json: dict, override: str = "auto") -> dict:
    """The film's degradation class and terrain flag from truth.json's ``appearance`` (a scenario
    that writes none counts as mild without terrain); ``override`` "mild" or "heavy" replaces the
    degradation (e.g. for the harsh scenario). The RMS targets' factor is TARGETS["hard_factor"]
    on a heavy or a terrain film."""
    app = truth_json.get("appearance") or {}
    degradation = override if override in ("mild", "heavy") else str(app.get("degradation", "mild"))
    terrain = bool(app.get("terrain", False))
    hard = degradation == "heavy" or terrain
    return {"degradation": degradation, "terrain": terrain,
            "factor": TARGETS["hard_factor"] if hard else 1.0, "appearance": app}


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if v.size else float("nan")


def compare(traj, truth: dict) -> dict:
    """The reader's trajectory against the film's truth columns (synth.read_truth): the usable
    fraction, the false detections and the RMS errors over the frames called usable, with the
    squared errors' sums and counts so that films can be pooled frame by frame."""
    frames = np.asarray(truth["frame"])
    row = {int(f): i for i, f in enumerate(frames)}
    truth_ok = (truth["gate_pass"] == 1) & (truth["dropped"] == 0) & (truth["truncated"] == 0)
    # the trajectory has a row per frame file on disk: a dropped frame has none (not usable)
    measured_ok = np.zeros(len(frames), bool)
    idx = np.array([row[int(f)] for f in traj.frame], int)
    measured_ok[idx[np.asarray(traj.usable, bool)]] = True
    u = np.asarray(traj.usable, bool)
    T = {k: np.asarray(truth[k])[idx][u] for k in ("roundel_u_px", "roundel_v_px", "tail_u_px", "tail_v_px",
                                                     "axis_deg", "length_px")}
    err = {
        "roundel_px": np.hypot(traj.roundel_u_px[u] - T["roundel_u_px"], traj.roundel_v_px[u] - T["roundel_v_px"]),
        "tail_px": np.hypot(traj.tail_u_px[u] - T["tail_u_px"], traj.tail_v_px[u] - T["tail_v_px"]),
        # an angle's difference wrapped to (-180, 180]: a left-flying film's axis is near 180 deg
        "axis_deg": (traj.axis_deg[u] - T["axis_deg"] + 180.0) % 360.0 - 180.0,
        "length_px": traj.length_px[u] - T["length_px"],
    }
    n_truth = int(truth_ok.sum())
    return {
        "frames": int(len(frames)), "truth_usable": n_truth, "measured_usable": int(measured_ok.sum()),
        "usable_both": int((truth_ok & measured_ok).sum()),
        "usable_fraction": float((truth_ok & measured_ok).sum() / n_truth) if n_truth else float("nan"),
        # the reader passes a frame the truth gates out (or that is not on disk whole): reported, not a target
        "extra_usable": int((measured_ok & ~truth_ok).sum()),
        "false_detections": int(np.sum(err["tail_px"] > FALSE_TAIL_PX)),
        "false_frames": [int(f) for f in np.asarray(traj.frame)[u][err["tail_px"] > FALSE_TAIL_PX]],
        "max_tail_px": float(err["tail_px"].max()) if u.any() else float("nan"),
        "rms": {k: _rms(v) for k, v in err.items()},
        "sum_sq": {k: float(np.sum(np.square(v))) for k, v in err.items()},
        "n_error": int(u.sum()),
    }


def verdict(fig: dict) -> dict:
    """Pass/fail of one film's figures against TARGETS (an RMS that is NaN, no usable frame, fails)."""
    f = fig["class"]["factor"]
    checks = {"usable_fraction": bool(fig["usable_fraction"] >= TARGETS["usable_fraction"]),
              "false_detections": fig["false_detections"] <= TARGETS["false_detections"]}
    for k in RMS_KEYS:
        checks[k] = bool(fig["rms"][k] <= f * TARGETS["rms"][k])
    return {"checks": checks, "passed": all(checks.values())}


def measure_film(seed: int, *, scenario: str, width: int, height: int, frames: int, klass: str = "auto",
                 overrides: dict | None = None, workdir: str | Path | None = None, repeats: int = 3) -> dict:
    """Render, time, extract and score one film; the figures as a JSON-ready dict.

    The film is rendered into ``workdir`` (kept, with its trajectory.csv, for a campaign) or into a
    temporary folder removed afterwards. The decode loop (cv2.imread of every frame file the product
    lists) and the extraction run ``repeats`` times in turn, in this process, on the same files; their
    times are the medians (a shared machine's load comes and goes within a film's few seconds), of
    one run where the first is far off the target (REPEAT_LIMIT)."""
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix=f"generalise-{seed}-") as tmp:
            fig = measure_film(seed, scenario=scenario, width=width, height=height, frames=frames,
                               klass=klass, overrides=overrides, workdir=Path(tmp) / "film", repeats=repeats)
        del fig["trajectory_csv"]          # removed with the folder
        return fig
    film = Path(workdir)
    t0 = time.perf_counter()
    render(seed, film, scenario=scenario, width=width, height=height, frames=frames, overrides=overrides)
    t_render = time.perf_counter() - t0
    files = [f.path for f in list_frames(film)]
    dec, ext = [], []
    summary = None
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        for p in files:
            cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        dec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        s = extract_film(film, film / "trajectory.csv")
        ext.append(time.perf_counter() - t0)
        if summary is None:             # the extraction is deterministic: the first run's figures
            summary = s
        if ext[-1] > REPEAT_LIMIT * TARGETS["speed_ratio"] * dec[-1]:
            break                       # far off the target: more runs would change no verdict, only cost
    t_decode, t_extract = statistics.median(dec), statistics.median(ext)
    truth_json = json.loads((film / "truth.json").read_text())
    fig = {"seed": int(seed), "scenario": scenario, "size": [int(width), int(height)],
           "overrides": overrides or {}, "class": film_class(truth_json, klass),
           **compare(summary.trajectory, synth.read_truth(film)),
           "store_in_colour": summary.store_in_colour, "reasons": dict(summary.reasons),
           "files": len(files), "render_s": t_render, "decode_s": t_decode, "extract_s": t_extract,
           "decode_runs_s": dec, "extract_runs_s": ext,
           "speed_ratio": t_extract / t_decode if t_decode > 0 else float("nan"),
           "trajectory_csv": str(film / "trajectory.csv"), "coefficients": truth_json.get("coefficients")}
    fig.update(verdict(fig))
    return fig


def film_task(seed: int, **kw) -> dict:
    """measure_film, with a film that raises (in the renderer or the reader) recorded as a failed film
    of no usable frame and the error's text, so that one film does not end a long run."""
    try:
        return measure_film(seed, **kw)
    except Exception as exc:  # noqa: BLE001
        nan = float("nan")
        return {"seed": int(seed), "scenario": kw.get("scenario"), "error": f"{type(exc).__name__}: {exc}",
                "class": {"degradation": "unknown", "terrain": False, "factor": 1.0, "appearance": {}},
                "frames": 0, "truth_usable": 0, "measured_usable": 0, "usable_both": 0, "usable_fraction": 0.0,
                "extra_usable": 0, "false_detections": 0, "false_frames": [], "max_tail_px": nan,
                "rms": {k: nan for k in RMS_KEYS}, "sum_sq": {k: 0.0 for k in RMS_KEYS}, "n_error": 0,
                "decode_s": 0.0, "extract_s": 0.0, "speed_ratio": nan,
                "checks": {"usable_fraction": False, "false_detections": False, **{k: False for k in RMS_KEYS}},
                "passed": False}


def campaign_task(seeds: tuple, **kw) -> dict:
    """run_campaign, with a campaign whose films raise recorded as not identified (as film_task)."""
    try:
        return run_campaign(seeds, **kw)
    except Exception as exc:  # noqa: BLE001
        return {"seeds": list(seeds), "thetas_deg": list(RELEASE_THETAS_DEG), "films": [], "ok": False,
                "error": f"{type(exc).__name__}: {exc}"}


def pool_films(figs: list[dict]) -> dict:
    """The films pooled: usable frames over all truth-usable frames, the false detections' total,
    each RMS over every usable frame of every film, the speed ratio as total over total, and how
    many films pass each target."""
    n_truth = sum(f["truth_usable"] for f in figs)
    n_err = sum(f["n_error"] for f in figs)
    dec = sum(f["decode_s"] for f in figs)
    checks = figs[0]["checks"].keys() if figs else ()
    return {
        "films": len(figs),
        "usable_fraction": sum(f["usable_both"] for f in figs) / n_truth if n_truth else float("nan"),
        "min_usable_fraction": min((f["usable_fraction"] for f in figs), default=float("nan")),
        "false_detections": sum(f["false_detections"] for f in figs),
        "extra_usable": sum(f["extra_usable"] for f in figs),
        "rms": {k: math.sqrt(sum(f["sum_sq"][k] for f in figs) / n_err) if n_err else float("nan")
                for k in RMS_KEYS},
        "decode_s": dec, "extract_s": sum(f["extract_s"] for f in figs),
        "speed_ratio": sum(f["extract_s"] for f in figs) / dec if dec > 0 else float("nan"),
        "passed_films": sum(f["passed"] for f in figs),
        "passed_by_check": {c: sum(bool(f["checks"][c]) for f in figs) for c in checks},
        "by_class": {c: sum(1 for f in figs if _class_label(f) == c) for c in sorted({_class_label(f) for f in figs})},
    }


def _class_label(fig: dict) -> str:
    c = fig["class"]
    return c["degradation"] + ("+terrain" if c["terrain"] else "")


# ---------------------------------------------------------------- one campaign

def campaigns_of(seeds) -> list[tuple]:
    """The campaigns of a set of seeds: its seeds in consecutive threes (a remainder is left out)."""
    seeds = tuple(seeds)
    return [seeds[i:i + 3] for i in range(0, len(seeds) - 2, 3)]


def run_campaign(seeds: tuple, *, scenario: str, width: int, height: int, frames: int, klass: str = "auto",
                 repeats: int = 1) -> dict:
    """Three drops, seed ``seeds[k]`` rendered with release attitude RELEASE_THETAS_DEG[k] (clean-a/b/c's),
    each extracted and scored as a film, then identified pooled by output-error and by the seed's
    equation-error method. The C_L, C_M errors over the visited (alpha, alpha-dot) of truth.csv at
    the frames the identification used, and the bounds the identification reports there, are
    bench_reader_identify's ``_score``. ``repeats``: the films' timing runs (1: the campaigns' speed is
    not a target)."""
    seeds = tuple(int(x) for x in seeds)
    with tempfile.TemporaryDirectory(prefix=f"generalise-campaign-{seeds[0]}-") as tmp:
        films, csvs = [], []
        for k, (seed, theta) in enumerate(zip(seeds, RELEASE_THETAS_DEG)):
            fig = measure_film(seed, scenario=scenario, width=width, height=height, frames=frames, klass=klass,
                               overrides={"release": {"theta_deg": theta}}, workdir=Path(tmp) / f"drop-{'abc'[k]}",
                               repeats=repeats)
            films.append(fig)
            csvs.append(Path(fig["trajectory_csv"]))
        out = {"seeds": list(seeds), "thetas_deg": list(RELEASE_THETAS_DEG), "films": films}
        coeffs = films[0]["coefficients"]
        if any(f["coefficients"] != coeffs for f in films):
            return {**out, "ok": False, "error": "the three drops' true coefficients differ: not one store"}
        true_model = PolynomialAero.from_dict(coeffs)
        # a campaign that cannot be identified (too few usable frames, a fit that fails) is a result
        # of the run, reported as such, not the end of it
        try:
            drops = load_drops(csvs)
            a, q = [], []
            for d, csv in zip(drops, csvs):
                T = _truth(csv.parent, d.frame)          # the truth at the frames the identification uses
                a.append(T["alpha_deg"])
                q.append(T["alpha_dot_rad_s"])
            a, q = np.concatenate(a), np.concatenate(q)
            t0 = time.perf_counter()
            oe = _score(output_error(drops, quiet=True), true_model, a, q)
            t_oe = time.perf_counter() - t0
            # the seed's method on the same trajectories, scored at the same points as _score does
            # (not by _score itself: its result carries no convergence flag, which _score reads)
            ee = equation_error(drops, resimulate=False, quiet=True).model
            ee_err = {"cl_rms": _rms(ee.cl_of(a, q) - true_model.cl_of(a, q)),
                      "cm_rms": _rms(ee.cm_of(a, q) - true_model.cm_of(a, q))}
        except Exception as exc:  # noqa: BLE001
            return {**out, "ok": False, "error": f"{type(exc).__name__}: {exc}"}
    return {**out, "ok": True, "output_error": oe, "identify_s": t_oe, "equation_error": ee_err}


def pool_campaigns(runs: list[dict]) -> dict:
    """Pooled over the campaigns that identified: bench_reader_identify's pooled ratios (error /
    bound, sqrt(mean err^2) / sqrt(mean bound^2), for the white and the coloured bound), the
    equation-error's pooled errors, output-error's over them, and pass/fail."""
    ok = [r for r in runs if r["ok"]]
    out = {"campaigns": len(runs), "identified": len(ok), "converged": sum(r["output_error"]["success"] for r in ok)}
    if not ok:
        return {**out, "passed": False}
    p = pooled([r["output_error"] for r in ok])
    ee = {f: float(np.sqrt(np.mean([r["equation_error"][f + "_rms"] ** 2 for r in ok]))) for f in ("cl", "cm")}
    out.update(output_error=p, equation_error={"cl_err": ee["cl"], "cm_err": ee["cm"]},
               oe_over_ee={"cl": p["cl_err"] / ee["cl"], "cm": p["cm_err"] / ee["cm"]})
    checks = {f"{f}_{b}": p[f"{f}_{b}"] <= TARGETS["bound_ratio"] for f in ("cl", "cm") for b in ("white", "coloured")}
    checks.update({f"{f}_below_ee": p[f + "_err"] < ee[f] for f in ("cl", "cm")})
    checks["all_identified"] = len(ok) == len(runs)
    checks["all_converged"] = out["converged"] == len(runs)
    out.update(checks=checks, passed=all(checks.values()))
    return out


# ---------------------------------------------------------------- running, printing, JSON

def run_parallel(fn, items, workers: int, label: str, **kw) -> list[dict]:
    """``fn(item, **kw)`` for every item (a film's seed, a campaign's seeds) over ``workers`` spawned
    one-thread processes (in this process when ``workers`` is 1), printing a line as each finishes;
    the results in the items' order (each is deterministic: the order of finishing does not matter)."""
    results: dict = {}
    t_start = time.perf_counter()

    def done(item, r):
        results[item] = r
        name = "+".join(map(str, item)) if isinstance(item, tuple) else str(item)
        print(f"  [{len(results):2d}/{len(items)}] {label} {name}: {_progress_line(r)}  "
              f"({time.perf_counter() - t_start:.0f} s, load {os.getloadavg()[0]:.1f})", flush=True)

    if workers <= 1:
        for s in items:
            done(s, fn(s, **kw))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=init_film_worker) as ex:
            futs = {ex.submit(fn, s, **kw): s for s in items}
            for fut in as_completed(futs):
                done(futs[fut], fut.result())
    return [results[s] for s in items]


def _progress_line(r: dict) -> str:
    if "films" in r:           # a campaign
        if not r["ok"]:
            return f"not identified ({r['error']})"
        o, e = r["output_error"], r["equation_error"]
        return (f"C_L err {o['cl_rms']:.4f} (bound {o['cl_white']:.4f}, EE {e['cl_rms']:.4f})  "
                f"C_M err {o['cm_rms']:.5f} (bound {o['cm_white']:.5f}, EE {e['cm_rms']:.5f})")
    if "error" in r:
        return f"FAIL: {r['error']}"
    return (f"{_class_label(r)} usable {r['usable_both']}/{r['truth_usable']} false {r['false_detections']} "
            f"tail {r['rms']['tail_px']:.3f} px  {'pass' if r['passed'] else 'FAIL'}")


def _mark(ok: bool) -> str:
    return "ok" if ok else "FAIL"


def print_films(figs: list[dict], pool: dict, workers: int) -> None:
    t = TARGETS["rms"]
    print(f"\nper film (RMS over usable frames; targets usable >= {100 * TARGETS['usable_fraction']:.0f} %, "
          f"false 0, roundel {t['roundel_px']} px, tail {t['tail_px']} px, axis {t['axis_deg']} deg, "
          f"length {t['length_px']} px on mild films, x{TARGETS['hard_factor']:g} on heavy/terrain)")
    print(f"  {'seed':>6s} {'class':14s} {'usable':>11s} {'false':>5s} {'extra':>5s} {'roundel px':>10s} "
          f"{'tail px':>8s} {'axis deg':>9s} {'length px':>9s} {'max tail':>8s} {'speed':>6s}  verdict")
    for f in figs:
        c, r = f["checks"], f["rms"]
        failed = [k for k, v in c.items() if not v]
        print(f"  {f['seed']:6d} {_class_label(f):14s} {f['usable_both']:3d}/{f['truth_usable']:<3d}"
              f"{100 * f['usable_fraction']:4.0f}% {f['false_detections']:5d} {f['extra_usable']:5d} "
              f"{r['roundel_px']:10.4f} {r['tail_px']:8.4f} {r['axis_deg']:9.5f} {r['length_px']:9.4f} "
              f"{f['max_tail_px']:8.3f} {f['speed_ratio']:5.2f}x  "
              f"{'pass' if f['passed'] else 'FAIL: ' + f.get('error', ', '.join(failed))}")
    r = pool["rms"]
    print(f"  {'pooled':>6s} {len(figs):3d} films     {100 * pool['usable_fraction']:9.2f}% "
          f"{pool['false_detections']:5d} {pool['extra_usable']:5d} {r['roundel_px']:10.4f} {r['tail_px']:8.4f} "
          f"{r['axis_deg']:9.5f} {r['length_px']:9.4f} {'':8s} {pool['speed_ratio']:5.2f}x")
    print(f"  classes: {', '.join(f'{k} {v}' for k, v in pool['by_class'].items())}; films passing every target: "
          f"{pool['passed_films']}/{pool['films']}; by target: "
          + ", ".join(f"{k} {v}/{pool['films']}" for k, v in pool["passed_by_check"].items()))
    print(f"  worst film's usable fraction {100 * pool['min_usable_fraction']:.1f} %; "
          f"extra = usable frames the truth gates out (not a target)")
    print(f"  speed: extraction {pool['extract_s']:.1f} s against the cv2.imread loop's {pool['decode_s']:.1f} s: "
          f"{pool['speed_ratio']:.2f}x (target <= {TARGETS['speed_ratio']}x) "
          f"{_mark(pool['speed_ratio'] <= TARGETS['speed_ratio'])}; medians of each film's runs, "
          + ("one thread per worker process (no decode-ahead), both cores busy with films" if workers > 1 else
             "in this process with the product's default threads (frames decoded ahead on another core)"))


def print_campaigns(runs: list[dict], pool: dict) -> None:
    print(f"\ncampaigns ({len(runs)}; release at {', '.join(map(str, RELEASE_THETAS_DEG))} deg; pooled over "
          f"{pool['identified']} identified, output-error converged in {pool['converged']})")
    if not pool["identified"]:
        print("  no campaign identified: FAIL")
        return
    print(f"  {'seeds':18s} {'usable per drop':17s} {'C_L err':>8s} {'white':>7s} {'colour':>7s} {'EE':>7s}   "
          f"{'C_M err':>8s} {'white':>8s} {'colour':>8s} {'EE':>8s}  conv  chi2/dof")
    for run in runs:
        name = "+".join(map(str, run["seeds"]))
        use = " ".join(f"{f['usable_both']}/{f['truth_usable']}" for f in run["films"])
        if not run["ok"]:
            print(f"  {name:18s} {use:17s} not identified: {run['error']}")
            continue
        o, e = run["output_error"], run["equation_error"]
        print(f"  {name:18s} {use:17s} {o['cl_rms']:8.4f} {o['cl_white']:7.4f} {o['cl_coloured']:7.4f} "
              f"{e['cl_rms']:7.4f}   {o['cm_rms']:8.5f} {o['cm_white']:8.5f} {o['cm_coloured']:8.5f} "
              f"{e['cm_rms']:8.5f}  {'yes' if o['success'] else 'NO':4s}  {o['chi2']:.2f}")
    o, e, r = pool["output_error"], pool["equation_error"], pool["oe_over_ee"]
    c = pool["checks"]
    for f, name, fmt in (("cl", "C_L", ".4f"), ("cm", "C_M", ".5f")):
        print(f"  {name}: output-error err {o[f + '_err']:{fmt}}, err/bound white {o[f + '_white']:.2f} "
              f"{_mark(c[f + '_white'])}, coloured {o[f + '_coloured']:.2f} {_mark(c[f + '_coloured'])} "
              f"(target <= {TARGETS['bound_ratio']:g}); equation-error err {e[f + '_err']:{fmt}}, "
              f"output-error / equation-error {r[f]:.2f} {_mark(c[f + '_below_ee'])} (target < 1)")
    print(f"  campaigns: {'pass' if pool['passed'] else 'FAIL'}")


def imported_from() -> dict:
    """Where dropfilm and synth were imported from (another tree than the checkout's when PYTHONPATH
    puts one first); the commit and the machine are the record's (benchmarks/_record.py)."""
    import dropfilm
    return {"dropfilm": str(Path(dropfilm.__file__).parent), "synth": str(Path(synth.__file__).parent)}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 800x600, got {text!r}") from None
    return w, h


def select_seeds(args) -> tuple[tuple, bool]:
    """The run's seeds and whether it is the acceptance set: ``--seeds``, else ``--dev``'s DEV_SEEDS,
    else ACCEPTANCE_SEEDS. Raises ValueError where an acceptance seed would run otherwise than as the
    whole acceptance set with its fixed settings (the set is held out: no look at one of its films,
    nor at the set under other settings, before it is run as the acceptance)."""
    custom = args.scenario is not None or args.size is not None or args.frames is not None
    if args.seeds:
        seeds = tuple(args.seeds)
    elif args.dev:
        seeds = DEV_SEEDS
    else:
        seeds = ACCEPTANCE_SEEDS
    acceptance = seeds == ACCEPTANCE_SEEDS and not args.dev
    held = sorted(set(seeds) & set(ACCEPTANCE_SEEDS))
    if held and not (acceptance and not custom and args.klass == "auto"):
        raise ValueError(f"seeds {held[0]}..{held[-1]} are acceptance seeds (held out): they run only as the "
                         "whole acceptance set with its fixed settings (no --dev, --seeds, --scenario, --size, "
                         "--frames, --class)")
    return seeds, acceptance


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dev", action="store_true", help=f"development seeds {DEV_SEEDS[0]}-{DEV_SEEDS[-1]} "
                                                        "instead of the acceptance set")
    ap.add_argument("--seeds", type=int, nargs="+", help="these development seeds (not acceptance seeds)")
    ap.add_argument("--scenario", help=f"synth scenario (default {ACCEPTANCE_SCENARIO})")
    ap.add_argument("--size", type=_size, help="WIDTHxHEIGHT (default %dx%d)" % ACCEPTANCE_SIZE)
    ap.add_argument("--frames", type=int, help=f"frames per film (default {ACCEPTANCE_FRAMES})")
    ap.add_argument("--class", dest="klass", choices=("auto", "mild", "heavy"), default="auto",
                    help="the films' degradation class (default auto: truth.json's appearance, mild if absent)")
    ap.add_argument("--campaigns", action="store_true", help="also run three-drop campaigns and identify them")
    ap.add_argument("--campaigns-only", action="store_true", help="the campaigns without the per-film set")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2; 1: in this process)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timing runs per film, decode loop and extraction in turn; medians (default 3)")
    ap.add_argument("--json", help="write every figure, the commit and the machine to this file")
    args = ap.parse_args(argv)

    try:
        seeds, acceptance = select_seeds(args)
    except ValueError as exc:
        ap.error(str(exc))
    if args.workers < 1 or args.repeats < 1:
        ap.error("--workers and --repeats: at least 1")
    scenario = args.scenario or ACCEPTANCE_SCENARIO
    width, height = args.size or ACCEPTANCE_SIZE
    frames = args.frames or ACCEPTANCE_FRAMES
    if scenario not in synth.list_scenarios() and not Path(scenario).is_file():
        ap.error(f"synth has no scenario {scenario!r} (known: {', '.join(synth.list_scenarios())})")
    camps = campaigns_of(seeds)
    if acceptance:
        assert len(camps) == ACCEPTANCE_CAMPAIGNS
    if (args.campaigns or args.campaigns_only) and not camps:
        ap.error("--campaigns: a campaign takes three seeds (give at least three)")
    kw = dict(scenario=scenario, width=width, height=height, frames=frames, klass=args.klass)

    print(f"bench_generalise: {'ACCEPTANCE set' if acceptance else 'development'} seeds "
          f"{', '.join(map(str, seeds)) if len(seeds) <= 8 else f'{seeds[0]}..{seeds[-1]}'} ({len(seeds)} films), "
          f"scenario {scenario}, {width}x{height}, {frames} frames, class {args.klass}, {args.workers} worker(s); "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}", flush=True)
    doc = {"acceptance": acceptance,
           "settings": {"seeds": list(seeds), **kw, "workers": args.workers, "repeats": args.repeats,
                        "campaign_seeds": [list(c) for c in camps] if (args.campaigns or args.campaigns_only) else []},
           "targets": TARGETS, "false_tail_px": FALSE_TAIL_PX, "imported_from": imported_from(),
           "load_average": list(os.getloadavg())}
    t0 = time.perf_counter()
    passed = True
    if not args.campaigns_only:
        figs = run_parallel(film_task, seeds, args.workers, "film", **kw, repeats=args.repeats)
        pool = pool_films(figs)
        print_films(figs, pool, args.workers)
        pool["passed"] = bool(pool["passed_films"] == len(figs) and pool["speed_ratio"] <= TARGETS["speed_ratio"])
        passed &= pool["passed"]
        doc.update(films=figs, pooled=pool)
    if args.campaigns or args.campaigns_only:
        print(f"\ncampaigns: seeds {'; '.join('+'.join(map(str, c)) for c in camps)}", flush=True)
        runs = run_parallel(campaign_task, camps, args.workers, "campaign", **kw)
        cpool = pool_campaigns(runs)
        print_campaigns(runs, cpool)
        passed &= cpool["passed"]
        doc.update(campaigns=runs, campaigns_pooled=cpool)
    doc["passed"] = bool(passed)
    doc["wall_s"] = time.perf_counter() - t0
    print(f"\noverall: {'PASS' if passed else 'FAIL'} ({doc['wall_s']:.0f} s)")
    if args.json:
        write_record(args.json, "bench_generalise", figures(doc), doc, argv=argv)
    return 0


def figures(doc: dict) -> Figures:
    """The pooled figures of a run, for the record (every per-film figure is in its details)."""
    fig = Figures()
    fig.add("set", "acceptance" if doc["acceptance"] else "development")
    s = doc["settings"]
    fig.add("films", f"{len(s['seeds'])} of {s['scenario']}, {s['width']} x {s['height']}, {s['frames']} frames")
    pool = doc.get("pooled")
    if pool:
        fig.add(f"usable fraction, pooled (target {TARGETS['usable_fraction']} on every film)",
                round(pool["usable_fraction"], 4))
        fig.add("usable fraction, lowest film", round(pool["min_usable_fraction"], 4))
        fig.add("false detections, all films", pool["false_detections"])
        for k in RMS_KEYS:
            name, unit = k.rsplit("_", 1)
            fig.add(f"{name} RMS error, pooled (target {TARGETS['rms'][k]} on a mild film)", round(pool["rms"][k], 4),
                    unit)
        fig.add(f"extraction / decode loop, pooled (target <= {TARGETS['speed_ratio']})", round(pool["speed_ratio"], 3))
        fig.add("films passing every target", f"{pool['passed_films']} of {pool['films']}")
    cpool = doc.get("campaigns_pooled")
    if cpool:
        fig.add("campaigns identified", f"{cpool['identified']} of {cpool['campaigns']}")
        oe = cpool.get("output_error") or {}
        for f in ("cl", "cm"):
            if f + "_err" in oe:
                fig.add(f"{f.upper()} error / white bound, pooled (target <= {TARGETS['bound_ratio']})",
                        round(oe[f + "_white"], 3))
                fig.add(f"{f.upper()} error / coloured bound, pooled", round(oe[f + "_coloured"], 3))
    fig.add("passed", "yes" if doc["passed"] else "no")
    return fig


if __name__ == "__main__":
    raise SystemExit(main())
