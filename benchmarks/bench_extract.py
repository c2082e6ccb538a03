"""Frame-reader benchmark: speed against a plain decode loop, peak memory, accuracy against truth.

Run: .venv/bin/python benchmarks/bench_extract.py [--frames 40] [--quick] [--speed-only] [--json PATH]

Films (1600 x 1200 PNG) are rendered by ``synth.render_film`` when the renderer
is installed, else drawn by the test scene of tests/helpers/scene.py (rings,
fuselage edge, limb-shaded store; supersampled, blurred, grained). Prints:
1. speed: a plain cv2.imread loop over the same files (the baseline, same run)
   and extract_film, median of 3 runs each, and their ratio (target <= 1.25);
2. peak traced memory for films of N/4 and N frames (must not grow);
3. accuracy (RMS vs truth) for mild and heavy degradation, both flight
   directions, with the Cramer-Rao reference for each figure and the ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _record import Figures, write as write_record  # noqa: E402
from dropfilm.config import config_to_toml  # noqa: E402
from dropfilm.extract import extract_film  # noqa: E402

W, H = 1600, 1200
PX_PER_M = 120.0            # store 3 m -> 360 px, roundel 0.6 m -> 72 px


def draw_film(out: Path, n: int, *, left=False, blur=1.0, grain=0.02, zoom=0.05, roll=1.5, seed=0):
    """A drawn 1600 x 1200 film (falling, pitching store; jitter; zoom drift) and its truth."""
    from tests.helpers.scene import Scene, draw, to_uint
    out.mkdir(parents=True, exist_ok=True)
    from tests.helpers.full_tank import CONFIG
    film = replace(CONFIG.film, flight_direction="left" if left else "right", roundel_diameter_m=0.6)
    (out / "film.toml").write_text(config_to_toml(replace(CONFIG, film=film)))
    rng = np.random.default_rng(seed)
    k = PX_PER_M
    truth = []
    for i in range(n):
        t = i / 64.0
        z = 1.0 + zoom * i / max(n - 1, 1)
        j = rng.normal(0.0, 1.0, 2)
        c = np.array([W / 2.0, H / 2.0])

        def P(u, v):
            return tuple(c + z * (np.array([u, v]) - c) + j)

        tail = (560.3 + 8.0 * t * k, 420.4 + 0.5 * 9.81 * t * t * k)
        theta = 2.0 + 6.0 * t                           # nose-down, deg
        roundel = (1020.37, 230.61)
        phi = roll + theta
        if left:
            tail = (W - tail[0], tail[1])
            roundel = (W - roundel[0], roundel[1])
            phi = 180.0 + roll - theta
        tu, tv = P(*tail)
        ru, rv = P(*roundel)
        fv = P(W / 2.0, 330.3)[1]
        sc = Scene(width=W, height=H, roll_deg=roll, flying_left=left, fuselage_v=fv, roundel_uv=(ru, rv),
                   roundel_r=0.3 * k * z, tail_uv=(tu, tv), store_deg=phi, length=3.0 * k * z,
                   radius=0.15 * k * z, tail_a=0.33 * k * z, nose_a=0.55 * k * z, blur=blur, grain=grain,
                   seed=seed * 1000 + i)
        cv2.imwrite(str(out / f"frame_{i + 1:04d}.png"), to_uint(draw(sc), 8))
        truth.append((ru, rv, tu, tv, sc.axis_deg, sc.length, 2 * sc.roundel_r))
    return np.array(truth)


def synth_film(out: Path, n: int, scenario: str, seed=0, overrides=None):
    import synth
    ov = {"camera": {"width_px": W, "height_px": H}, "frames": n}
    for k, v in (overrides or {}).items():
        ov[k] = {**ov.get(k, {}), **v} if isinstance(v, dict) else v
    synth.render_film(scenario, out, seed=seed, overrides=ov)


def synth_accuracy(film: Path, use_colour: bool = True):
    """Measure a synth film frame by frame (FilmReader, to see each fit's SNR and blur) vs truth.csv;
    ``use_colour``: the reader is given the colour frames (as extract_film does), else luma only."""
    from dropfilm.config import load_config
    from dropfilm.frames import iter_frames, list_frames, to_gray
    from dropfilm.locate.track import FilmReader
    from dropfilm.reduce import reduce
    cfg = load_config(film / "film.toml")
    reader = FilmReader(cfg)
    res = [reader.measure(f.frame, f.image, f.path.name, f.colour if use_colour else None)
           if f.image is not None else None
           for f in iter_frames(list_frames(film), convert=to_gray, keep_colour=use_colour)]
    ms = reader.finish([r.measurement for r in res if r is not None])
    traj = reduce(ms, cfg)
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(f) for f in traj.frame]
    T = {k: tab[k][idx] for k in tab.dtype.names}
    ok = traj.usable
    truth_pass = T["gate_pass"].astype(bool)
    rms = lambda a: float(np.sqrt(np.mean(np.square(np.asarray(a)[ok])))) if ok.any() else float("nan")  # noqa: E731
    err = dict(rc=rms(np.hypot(traj.roundel_u_px - T["roundel_u_px"], traj.roundel_v_px - T["roundel_v_px"])),
               tl=rms(np.hypot(traj.tail_u_px - T["tail_u_px"], traj.tail_v_px - T["tail_v_px"])),
               ax=rms(traj.axis_deg - T["axis_deg"]), ln=rms(traj.length_px - T["length_px"]))
    # Cramer-Rao references from the fits' own SNR and blur (white-noise formulas of the issue)
    rf = [r.roundel for r in res if r is not None and r.roundel is not None]
    sf = [r.store for r in res if r is not None and r.store is not None]
    se_r = np.median([f.blur for f in rf])
    snr_r = np.median([f.snr for f in rf])
    R = np.median([f.diameter for f in rf]) / 2
    cr_c = np.sqrt(2) * 1.06 * np.sqrt(se_r / R) / snr_r
    if sf:
        se_s = np.median([f.blur for f in sf])
        snr_s = np.median([f.snr for f in sf])
        edge = 1.88 * np.sqrt(se_s) / snr_s
        p = [f.pose for f in sf]
        n_cols = np.median([q.length - q.tail_a - q.nose_a for q in p])
        b = np.median([q.radius for q in p])
        n_lines = 2 * np.floor(0.45 * b) + 1
        cr_a = np.degrees(edge * np.sqrt(12.0 / n_cols**3) / np.sqrt(2.0))
        cr_t = np.hypot(edge / np.sqrt(n_lines), edge / np.sqrt(2 * n_cols))
        cr_l = np.sqrt(2.0) * edge / np.sqrt(n_lines)
    else:
        cr_a = cr_t = cr_l = float("nan")
    return dict(n=len(traj), usable=int(ok.sum()), lost=int(np.sum(truth_pass & ~ok)), colour=reader.store_in_colour,
                gate_agree=bool(np.array_equal(ok, truth_pass)), **err, cr=(cr_c, cr_t, cr_a, cr_l))


def tail_vertex_cr(blur: float, grain_pct: float, noise_pct: float, *, b=21.0, a=105.0, extent=0.55,
                   sky=0.59, body=0.38):
    """Cramer-Rao bound (px) of the tail's vertex along the axis for synth's image model and noise.

    The tail cap of the default synth store at 1600 px (b = 21, a = 105 px), drawn with the
    renderer's analytic coverage and shading (synth.render), blurred; noise as synth.degrade
    makes it: multiplicative grain, white at half resolution and enlarged bilinearly (so
    strongly correlated over 2 px), plus white scan noise. Pixels within |n| < extent b (short
    of the fins) and 60 px of the vertex; levels and axis known. Returns (bound with the cap's
    semi-axis a known, bound with a free).
    """
    from synth.render import coverage_from_sd, sd_box, sd_ellipse, store_highlight, store_shade
    Hh, Ww = 64, 160

    def model(sv, aa):
        v, u = np.mgrid[0:Hh, 0:Ww].astype(float)
        s, n = u - 20.0 - sv, v - Hh / 2 + 0.3
        sd = np.minimum(sd_ellipse(s - aa, n, aa, b), sd_box(s, n, aa, aa + 80.0, -b, b))
        cov = coverage_from_sd(sd)
        level = body / 0.85 * (store_shade(n / b) + store_highlight(n / b) / 0.6)
        img = sky * (1 - cov) + level * cov
        return cv2.GaussianBlur(img, (0, 0), blur) if blur > 0 else img

    h = 0.01
    v, u = np.mgrid[0:Hh, 0:Ww]
    sel = ((np.abs(v - Hh / 2) < extent * b) & (u < 80)).ravel()
    J = np.stack([((model(h, a) - model(-h, a)) / (2 * h)).ravel()[sel],
                  ((model(0, a + h) - model(0, a - h)) / (2 * h)).ravel()[sel]], 1)
    hh, ww = (Hh + 1) // 2, (Ww + 1) // 2
    B = np.zeros((int(sel.sum()), hh * ww))
    full_var = np.zeros(Hh * Ww)
    for k in range(hh * ww):
        e = np.zeros(hh * ww, np.float32)
        e[k] = 1
        col = cv2.resize(e.reshape(hh, ww), (Ww, Hh), interpolation=cv2.INTER_LINEAR).ravel().astype(float)
        full_var += col**2
        B[:, k] = col[sel]
    B /= np.sqrt(np.mean(full_var))
    B *= (model(0, a).ravel()[sel] * 0.01 * grain_pct)[:, None]
    C = B @ B.T + (0.01 * noise_pct) ** 2 * np.eye(len(B))
    F = J.T @ np.linalg.solve(C, J)
    return float(1 / np.sqrt(F[0, 0])), float(np.sqrt(np.linalg.inv(F)[0, 0]))


def have_synth() -> bool:
    try:
        import synth
        return hasattr(synth, "render_film")
    except ImportError:
        return False


def bench_speed(film: Path, repeats: int = 3):
    """Median seconds of the plain decode loop, of extract_film, and of extract_film with the edge fits
    in NumPy (edges.USE_COMPILED off: as installed without a C compiler), interleaved run by run."""
    from dropfilm.locate import edges
    files = sorted(film.glob("frame_*.png"))
    dec, ext, ext_np = [], [], []
    compiled = edges.USE_COMPILED
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            t0 = time.perf_counter()
            for f in files:
                cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            dec.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            extract_film(film, Path(tmp) / "t.csv")
            ext.append(time.perf_counter() - t0)
            if compiled:
                edges.USE_COMPILED = False
                try:
                    t0 = time.perf_counter()
                    extract_film(film, Path(tmp) / "t.csv")
                    ext_np.append(time.perf_counter() - t0)
                finally:
                    edges.USE_COMPILED = True
    return (statistics.median(dec), statistics.median(ext), len(files),
            statistics.median(ext_np) if ext_np else None)


def peak_memory(film: Path, n: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        sub = Path(tmp) / "film"
        sub.mkdir()
        (sub / "film.toml").write_text((film / "film.toml").read_text())
        for f in sorted(film.glob("frame_*.png"))[:n]:
            (sub / f.name).symlink_to(f)
        tracemalloc.start()
        extract_film(sub, Path(tmp) / "t.csv")
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak / 1e6


def accuracy(film: Path, truth: np.ndarray, blur: float, grain: float, contrast: float):
    with tempfile.TemporaryDirectory() as tmp:
        s = extract_film(film, Path(tmp) / "t.csv")
    t = s.trajectory
    ok = t.usable
    rc = np.sqrt(np.mean((t.roundel_u_px[ok] - truth[ok, 0]) ** 2 + (t.roundel_v_px[ok] - truth[ok, 1]) ** 2))
    tl = np.sqrt(np.mean((t.tail_u_px[ok] - truth[ok, 2]) ** 2 + (t.tail_v_px[ok] - truth[ok, 3]) ** 2))
    ax = np.sqrt(np.mean((t.axis_deg[ok] - truth[ok, 4]) ** 2))
    ln = np.sqrt(np.mean((t.length_px[ok] - truth[ok, 5]) ** 2))
    # Cramer-Rao references (white noise, Gaussian blur): edge sigma per row/line
    se = np.sqrt(blur**2 + 1 / 12)
    snr = contrast / max(grain, 1e-6)
    edge = 1.88 * np.sqrt(se) / snr
    R = np.median(truth[:, 6]) / 2
    cr_centre = np.sqrt(2) * 1.06 * np.sqrt(se / R) / snr               # 2-D (both coordinates)
    Lpx = np.median(truth[:, 5])
    n_cols = 0.6 * Lpx                                                    # cylinder columns per edge
    cr_axis = np.degrees(edge * np.sqrt(12.0 / n_cols**3) / np.sqrt(2.0))
    n_lines = 2 * 0.8 * 0.05 * Lpx                                        # cap lines (|n| < 0.8 b)
    cr_tail = np.hypot(edge / np.sqrt(n_lines), edge / np.sqrt(2 * n_cols))
    cr_len = np.sqrt(2.0) * edge / np.sqrt(n_lines)
    return dict(n=len(t), usable=int(ok.sum()), rc=rc, tl=tl, ax=ax, ln=ln,
                cr=(cr_centre, cr_tail, cr_axis, cr_len))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--quick", action="store_true", help="fewer frames for the accuracy films")
    ap.add_argument("--speed-only", action="store_true", help="section 1 (speed) only")
    ap.add_argument("--json", help="write the figures, the commit and the machine to this file")
    args = ap.parse_args()
    fig = Figures()
    _run(args, fig)
    if args.json:
        write_record(args.json, "bench_extract", fig)


def _run(args, fig) -> None:
    load0 = os.getloadavg()[0]          # before the films are rendered (which loads both cores)
    use_synth = have_synth()
    print(f"films: {'synth.render_film' if use_synth else 'drawn test scene'}, {W}x{H} PNG")
    with tempfile.TemporaryDirectory() as tmp:
        film = Path(tmp) / "speed"
        if use_synth:
            synth_film(film, args.frames, "clean-a", overrides={"degrade": {"blur_sigma_px": 1.0,
                                                                            "grain_percent": 3.0}})
        else:
            draw_film(film, args.frames)
        dec, ext, n, ext_np = bench_speed(film)
        from dropfilm.locate import edges
        print(f"\n1. speed (median of 3; 1-min load average {load0:.2f} before rendering, "
              f"{os.getloadavg()[0]:.2f} after timing; {os.cpu_count()} cores)")
        print(f"   decode loop (cv2.imread)  {dec:7.2f} s  {1e3 * dec / n:6.1f} ms/frame")
        how = "edge fits compiled" if edges.USE_COMPILED else "edge fits in NumPy: dropfilm.locate._erfgn not built"
        print(f"   extract_film              {ext:7.2f} s  {1e3 * ext / n:6.1f} ms/frame  ({how})")
        print(f"   ratio extract / decode    {ext / dec:7.2f}   (target <= 1.25)")
        fig.add(f"decode loop, {n} frames {W} x {H} (median of 3)", round(1e3 * dec / n, 1), "ms/frame")
        fig.add(f"extract_film, same frames ({'compiled' if edges.USE_COMPILED else 'NumPy'} edge fits)",
                round(1e3 * ext / n, 1), "ms/frame")
        fig.add("ratio extract / decode (target <= 1.25)", round(ext / dec, 2))
        fig.add("1-min load average before rendering", round(load0, 2))
        if ext_np is not None:
            print(f"   (edge fits in NumPy       {ext_np:7.2f} s  ratio {ext_np / dec:.2f}: as installed without a C compiler)")
        if args.speed_only:
            return
        m1, m2 = peak_memory(film, max(n // 4, 2)), peak_memory(film, n)
        print("\n2. peak traced memory")
        print(f"   {max(n // 4, 2):3d} frames: {m1:7.1f} MB   {n:3d} frames: {m2:7.1f} MB   ratio {m2 / m1:.2f}")
        fig.add(f"peak traced memory, {max(n // 4, 2)} frames", round(m1, 1), "MB")
        fig.add(f"peak traced memory, {n} frames", round(m2, 1), "MB")

        nf = 8 if args.quick else 16
        print(f"\n3. accuracy, {nf} frames each (RMS vs truth; CR = Cramer-Rao reference; ratio = RMS/CR)")
        print("   case                     usable lost  centre px (CR,ratio)     tail px (CR,ratio)      "
              "axis deg (CR,ratio)        length px (CR,ratio)")
        if use_synth:
            mild = {"degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0}}
            left = {"camera": {"flight_direction": "left", "roll_deg": 3.0, "zoom_rate_per_s": 0.08,
                               "jitter_px": 1.0}}
            cases = [("mild right", "clean-a", mild), ("mild left+roll", "clean-b", {**mild, **left}),
                     ("mild right 16-bit", "clean-a", {**mild, "film": {"bit_depth": 16}}),
                     ("gray16", "gray16", {}), ("heavy (harsh)", "harsh", {}),
                     ("heavy right", "clean-c", {"degrade": {"blur_sigma_px": 1.6, "grain_percent": 6.0,
                                                             "noise_percent": 2.0}})]
            for name, scen, ov in cases:
                f = Path(tmp) / name.replace(" ", "_")
                synth_film(f, nf, scen, seed=11, overrides=ov)
                # as extract_film reads it (a colour film's store in colour where that helps) and, for
                # a film read in colour, in luma only as well (the baseline, on the same frames)
                a = synth_accuracy(f)
                rows = [(name + (" [colour]" if a["colour"] else ""), a)]
                if a["colour"]:
                    rows.append((name + " [luma]", synth_accuracy(f, use_colour=False)))
                for label, a in rows:
                    cr = a["cr"]
                    _accuracy_figures(fig, label, a)
                    print(f"   {label:24s} {a['usable']:3d}/{a['n']:<3d} {a['lost']:3d}  "
                          f"{a['rc']:.4f} ({cr[0]:.4f},{a['rc'] / cr[0]:4.1f})  "
                          f"{a['tl']:.4f} ({cr[1]:.4f},{a['tl'] / cr[1]:4.1f})  "
                          f"{a['ax']:.5f} ({cr[2]:.5f},{a['ax'] / cr[2]:4.1f})  "
                          f"{a['ln']:.4f} ({cr[3]:.4f},{a['ln'] / cr[3]:4.1f})")
        else:
            cases = [("mild right", False, 1.0, 0.02), ("mild left", True, 1.0, 0.02),
                     ("heavy right", False, 2.0, 0.05), ("heavy left", True, 2.0, 0.05)]
            for name, left, blur, grain in cases:
                f = Path(tmp) / name.replace(" ", "_")
                truth = draw_film(f, nf, left=left, blur=blur, grain=grain, seed=7)
                a = accuracy(f, truth, blur, grain, contrast=0.40)
                cr = a["cr"]
                _accuracy_figures(fig, name, a)
                print(f"   {name:16s} {a['usable']:3d}/{a['n']:<3d}  -   "
                      f"{a['rc']:.4f} ({cr[0]:.4f},{a['rc'] / cr[0]:4.1f})  "
                      f"{a['tl']:.4f} ({cr[1]:.4f},{a['tl'] / cr[1]:4.1f})  "
                      f"{a['ax']:.5f} ({cr[2]:.5f},{a['ax'] / cr[2]:4.1f})  "
                      f"{a['ln']:.4f} ({cr[3]:.4f},{a['ln'] / cr[3]:4.1f})")
        print("   targets: mild 0.05 px centre, 0.1 px tail, 0.02 deg axis, 0.2 px length; heavy 3x;")
        print("   lost = frames the truth says pass the gate but the reader did not measure or gated")
        if use_synth:
            print("\n4. Cramer-Rao bound of the tail vertex along the axis with synth's correlated grain")
            print("   (the CR columns above are white-noise formulas; grain is ~2 px correlated)")
            for name, bl, gr, no in (("mild", 1.0, 3.0, 0.3), ("heavy", 1.6, 6.0, 2.0)):
                known, free = tail_vertex_cr(bl, gr, no)
                fig.add(f"tail vertex Cramer-Rao bound, {name} grain, cap shape known", round(known, 3), "px")
                fig.add(f"tail vertex Cramer-Rao bound, {name} grain, cap shape free", round(free, 3), "px")
                print(f"   {name:6s} blur {bl} grain {gr} % noise {no} %: {known:.3f} px (cap shape known), "
                      f"{free:.3f} px (free)")


def _accuracy_figures(fig, label: str, a: dict) -> None:
    fig.add(f"{label}: usable frames", f"{a['usable']} of {a['n']}")
    for key, what, unit in (("rc", "roundel centre", "px"), ("tl", "tail", "px"), ("ax", "axis", "deg"),
                            ("ln", "length", "px")):
        fig.add(f"{label}: {what} RMS error", round(float(a[key]), 5), unit)


if __name__ == "__main__":
    main()
