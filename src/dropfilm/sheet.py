"""The detection sheet: for one film, crops of the store and of the roundel with what the reader fitted
drawn on the frame's own pixels, for the frames a person should check first.

Which frames (:func:`pick_frames`): the :data:`N_WORST` usable frames with the largest re-simulation
residuals (resim.csv, each channel in units of the fit's noise for the film, identification.json's
``noise``; the largest of the three ranks the frame), largest first, then the film's first and last
frames on disk. Each tile (:func:`draw_tile`) holds

- the whole store at :data:`STORE_ZOOM` (its fitted silhouette, the axis, the tail as a square and the
  nose as a circle, the c.g. as a cross: :func:`dropfilm.inspect._draw_found`, the drawing ``inspect``
  makes), and beside it the tail and the nose at :data:`END_ZOOM`, pixels as blocks;
- the roundel at up to :data:`END_ZOOM` (2x at least) with its fitted rings and centre;
- a label: frame, file, usable or its reason, the residuals in sigmas and the frame's standard errors
  from trajectory.csv (tail, axis, length, roundel).

The fitted geometry is the reader's, recorded at extraction beside the overlays
(:data:`dropfilm.extract.DETECTIONS_NAME`); the pixels are read from the film folder the run names
(run.json's ``source``). The trajectory's tail (after the film's refit of the caps) is drawn as a green
cross, so that it can be compared with the frame's own fit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from dropfilm import inspect as insp
from dropfilm.extract import MeasuredFrame
from dropfilm.frames import is_colour, list_frames, read_frame, to_gray

N_WORST = 12              # frames with the largest residuals on a sheet
STORE_ZOOM = 2            # the whole store: 2x (a 170 px store is 340 px on the sheet)
END_ZOOM = 4              # the ends and the roundel: 4x, each frame pixel a 4x4 block
END_HALF_PX = 14          # frame px either side of an end in its crop
STORE_MARGIN_PX = 12      # frame px around the store's silhouette in its crop
MAX_STORE_CROP_PX = 280   # the store crop's longest side at most (frame px), about its middle
ROUNDEL_MARGIN_PX = 8
ROUNDEL_CROP_PX = 320     # the roundel crop's target width on the sheet (its zoom 2-4x): the tile stays
                          # under the report's 1200 px column with the store crop at its widest
FINAL_TAIL_COLOUR = (0, 220, 0)
CHANNEL_SYMBOL = {"x_m": "x", "z_m": "z", "theta_deg": "theta"}


def read_detections(path: Path) -> dict[int, dict]:
    """detections.json: frame -> record; {} when the file is missing or unreadable."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return {int(r["frame"]): r for r in data.get("frames", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def frame_residuals(resim: dict | None, noise: dict | None) -> dict[int, dict[str, float]]:
    """Per usable frame: measured - re-simulated in each channel over the film's noise (sigmas)."""
    if not resim or "frame" not in resim:
        return {}
    out: dict[int, dict[str, float]] = {}
    for i, fr in enumerate(resim["frame"]):
        row = {}
        for c in CHANNEL_SYMBOL:
            m, s = resim.get(f"{c}_measured"), resim.get(f"{c}_simulated")
            sig = (noise or {}).get(c)
            if m is None or s is None or not sig:
                continue
            d = (float(m[i]) - float(s[i])) / float(sig)
            if math.isfinite(d):
                row[c] = d
        if row and math.isfinite(float(fr)):
            out[int(fr)] = row
    return out


def pick_frames(frames_on_disk, residuals: dict[int, dict[str, float]], n: int = N_WORST) -> list[int]:
    """The ``n`` frames with the largest residual (the largest |sigma| of the channels), largest first,
    then the first and the last frame on disk (where not among them)."""
    ranked = sorted(residuals, key=lambda f: (-max(abs(v) for v in residuals[f].values()), f))[:n]
    frames = list(frames_on_disk)
    for f in (frames[:1] + frames[-1:]) if frames else []:
        if f not in ranked:
            ranked.append(f)
    return ranked


# ------------------------------------------------------------------ drawing
def _result_of(rec: dict | None):
    """A FrameResult-like object from a detections record, for :func:`dropfilm.inspect._draw_found`."""
    from dropfilm.locate.store import StorePose
    if rec is None:
        return None
    ok = lambda d, keys: d is not None and all(d.get(k) is not None for k in keys)   # noqa: E731
    roundel = edge = store = None
    r = rec.get("roundel")
    if ok(r, ("u", "v")):
        roundel = SimpleNamespace(u=r["u"], v=r["v"], radii=tuple(x for x in r.get("radii") or () if x is not None))
    e = rec.get("edge")
    if ok(e, ("u0", "v0", "u1", "v1")) and e["u1"] != e["u0"]:
        slope = (e["v1"] - e["v0"]) / (e["u1"] - e["u0"])
        edge = SimpleNamespace(u_span=(e["u0"], e["u1"]),
                               v_at=lambda u, e=e, k=slope: e["v0"] + k * (np.asarray(u, float) - e["u0"]))
    s = rec.get("store")
    if ok(s, ("tail_u", "tail_v", "phi_deg", "length", "radius")):
        pose = StorePose(s["tail_u"], s["tail_v"], s["phi_deg"], s["length"], s["radius"],
                         s.get("tail_a") if s.get("tail_a") is not None else math.nan,
                         s.get("nose_a") if s.get("nose_a") is not None else math.nan)
        store = SimpleNamespace(pose=pose)
    return SimpleNamespace(roundel=roundel, edge=edge, store=store, candidates=())


def _crop(mf, res, cfg, centre, half_w, half_h, zoom, title):
    """A crop of the frame about ``centre`` (frame px) at ``zoom`` with the fit drawn, titled."""
    u0, v0 = int(round(centre[0] - half_w)), int(round(centre[1] - half_h))
    view = insp._View(u0, v0, int(2 * half_w + 1), int(2 * half_h + 1), zoom)
    img = view.render(insp.frame_bgr(mf))
    insp._draw_found(img, view, MeasuredFrame(mf.frame, mf.file, mf.measurement, res, mf.image, mf.colour),
                     cfg, label=False)
    return img, view, title


def _titled(img: np.ndarray, title: str) -> np.ndarray:
    out = np.full((img.shape[0] + insp.LINE_H + 4, img.shape[1], 3), insp.PANEL_COLOUR, np.uint8)
    out[insp.LINE_H + 4:] = img
    cv2.putText(out, title, (4, insp.LINE_H - 2), insp.FONT, 0.42, insp.TEXT_COLOUR, 1, cv2.LINE_AA)
    return out


def _fmt(v, digits=2, unit=""):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return "n/a"
    return f"{v:.{digits}g}{unit}" if math.isfinite(v) else "n/a"


def tile_label(row: dict, residual: dict[str, float] | None, rank: int | None) -> list[str]:
    """The tile's label lines: frame and file, usable or reason, residuals in sigmas, standard errors."""
    verdict = "usable" if row.get("usable") else f"NOT usable: {row.get('reason') or 'not measured'}"
    head = f"frame {row['frame']} ({row.get('file', '')})  {verdict}"
    if residual:
        res = "residual " + "  ".join(f"{CHANNEL_SYMBOL[c]} {v:+.1f} sigma" for c, v in residual.items())
        res += f"  (rank {rank} of the film's largest)" if rank is not None else ""
    else:
        res = "residual: not in the fit" + (" (first/last frame)" if rank is None else "")
    sig = (f"sigmas: tail {_fmt(row.get('sigma_tail_px'), 2, ' px')}, axis {_fmt(row.get('sigma_axis_deg'), 2, ' deg')}, "
           f"length {_fmt(row.get('sigma_length_px'), 2, ' px')}, roundel {_fmt(row.get('sigma_roundel_px'), 2, ' px')}")
    return [head, res, sig]


def draw_tile(image: np.ndarray, rec: dict | None, row: dict, cfg, residual, rank) -> np.ndarray:
    """One frame's tile (8-bit BGR): the label over the store (2x), its tail and nose (4x) and the roundel (4x).

    ``image``: the decoded frame as :func:`dropfilm.frames.read_frame` returns it; ``rec``: its detections
    record; ``row``: its trajectory.csv row (frame, file, usable, reason, tail_u_px, tail_v_px, sigmas)."""
    colour = image if is_colour(image) else None
    grey = to_gray(image)
    mf = MeasuredFrame(int(row["frame"]), str(row.get("file", "")), SimpleNamespace(reason=row.get("reason")),
                       None, grey, colour)
    res = _result_of(rec)
    crops = []
    final_tail = (row.get("tail_u_px"), row.get("tail_v_px"))
    if res is not None and res.store is not None:
        p = res.store.pose
        pts = insp.capsule_points(p)
        lo, hi = pts.min(axis=0) - STORE_MARGIN_PX, pts.max(axis=0) + STORE_MARGIN_PX
        half = np.minimum((hi - lo) / 2, MAX_STORE_CROP_PX / 2)
        crops.append(_crop(mf, res, cfg, (lo + hi) / 2, half[0], half[1], STORE_ZOOM, f"store {STORE_ZOOM}x"))
        for name, pt in (("tail", p.point(0.0)), ("nose", p.point(p.length))):
            crops.append(_crop(mf, res, cfg, pt, END_HALF_PX, END_HALF_PX, END_ZOOM, f"{name} {END_ZOOM}x"))
    elif row.get("tail_u_px") is not None and insp._finite(*final_tail):
        crops.append(_crop(mf, res, cfg, final_tail, 40, 40, STORE_ZOOM, "tail (no fit recorded) 2x"))
    if res is not None and res.roundel is not None:
        r = res.roundel
        half = (max(res.roundel.radii) if res.roundel.radii else 16.0) + ROUNDEL_MARGIN_PX
        # 4x up to a roundel ROUNDEL_CROP_PX wide on the sheet, 2x at least (a large roundel on a big scan)
        z = int(np.clip(round(ROUNDEL_CROP_PX / (2 * half + 1)), 2, END_ZOOM))
        crops.append(_crop(mf, res, cfg, (r.u, r.v), half, half, z, f"roundel {z}x"))
    elif row.get("roundel_u_px") is not None and insp._finite(row.get("roundel_u_px"), row.get("roundel_v_px")):
        crops.append(_crop(mf, res, cfg, (row["roundel_u_px"], row["roundel_v_px"]), 24, 24, END_ZOOM,
                           "roundel (no fit recorded)"))
    panels = []
    for img, view, title in crops:
        if insp._finite(*final_tail):
            insp._cross(img, view, final_tail, 10, FINAL_TAIL_COLOUR)
        panels.append(_titled(img, title))
    if not panels:
        blank = np.full((60, 320, 3), insp.OUTSIDE_COLOUR, np.uint8)
        cv2.putText(blank, "nothing found in this frame", (8, 36), insp.FONT, 0.5, insp.TEXT_COLOUR, 1, cv2.LINE_AA)
        panels.append(blank)
    gap = 6
    lines = tile_label(row, residual, rank)
    label_h = insp.LINE_H * len(lines) + 8
    w = sum(p.shape[1] for p in panels) + gap * (len(panels) + 1)
    h = max(p.shape[0] for p in panels) + label_h + 2 * gap
    tile = np.full((h, w, 3), insp.PANEL_COLOUR, np.uint8)
    for i, t in enumerate(lines):
        cv2.putText(tile, t, (gap, 4 + insp.LINE_H * (i + 1) - 4), insp.FONT, 0.45,
                    (120, 200, 255) if (i == 0 and not row.get("usable")) else insp.TEXT_COLOUR, 1, cv2.LINE_AA)
    x = gap
    for p in panels:
        tile[label_h + gap:label_h + gap + p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    return tile


def legend_lines() -> list[tuple[str, tuple]]:
    return [("roundel: fitted rings and centre", insp.ROUNDEL_COLOUR), ("aircraft reference edge", insp.EDGE_COLOUR),
            ("store: fitted silhouette (edges), axis, tail (square), nose (circle), c.g. (x)", insp.STORE_COLOUR),
            ("tail as in trajectory.csv (after the film's refit of the caps)", FINAL_TAIL_COLOUR)]


def detection_sheet(film_dir: Path, traj, detections: dict[int, dict], residuals: dict[int, dict[str, float]],
                    cfg, *, title: str = "") -> tuple[np.ndarray, list[int]]:
    """The film's sheet (8-bit BGR): a title and legend, then one tile per picked frame, stacked.
    Returns (image, the frames shown in order). :class:`OSError` when the film folder is gone."""
    files = {f.frame: f for f in list_frames(film_dir)}
    frames = [int(f) for f in traj.frame]
    picked = pick_frames(frames, residuals)
    ranked = sorted(residuals, key=lambda f: -max(abs(v) for v in residuals[f].values()))
    rows = {int(traj.frame[i]): _traj_row(traj, i) for i in range(len(traj))}
    tiles = []
    for f in picked:
        row = rows.get(f)
        if row is None or f not in files:
            continue
        try:
            image = read_frame(files[f].path)
        except Exception as exc:  # noqa: BLE001 - a frame that cannot be read is a tile that says so
            blank = np.full((50, 600, 3), insp.PANEL_COLOUR, np.uint8)
            cv2.putText(blank, f"frame {f}: cannot be read ({type(exc).__name__})", (8, 30), insp.FONT, 0.5,
                        insp.TEXT_COLOUR, 1, cv2.LINE_AA)
            tiles.append(blank)
            continue
        rank = ranked.index(f) + 1 if f in ranked[:N_WORST] else None
        tiles.append(draw_tile(image, detections.get(f), row, cfg, residuals.get(f), rank))
    head = insp._panel([(title or "Detections", None)] + legend_lines())
    width = max([head.shape[1]] + [t.shape[1] for t in tiles])
    parts = [head] + tiles
    out = np.full((sum(p.shape[0] for p in parts) + 4 * len(parts), width, 3), insp.PANEL_COLOUR, np.uint8)
    y = 0
    for p in parts:
        out[y:y + p.shape[0], :p.shape[1]] = p
        y += p.shape[0] + 4
    return out, [f for f in picked if f in rows and f in files]


def _traj_row(traj, i: int) -> dict:
    """Row i of a :class:`~dropfilm.trajectory.Trajectory` as the tile's label needs it (None for NaN)."""
    def num(name):
        arr = getattr(traj, name, None)
        if arr is None:
            return None
        v = float(arr[i])
        return v if math.isfinite(v) else None
    return {"frame": int(traj.frame[i]), "file": str(traj.file[i]), "usable": bool(traj.usable[i]),
            "reason": str(traj.reason[i] or ""), "tail_u_px": num("tail_u_px"), "tail_v_px": num("tail_v_px"),
            "roundel_u_px": num("roundel_u_px"), "roundel_v_px": num("roundel_v_px"),
            "sigma_tail_px": num("sigma_tail_px"), "sigma_axis_deg": num("sigma_axis_deg"),
            "sigma_length_px": num("sigma_length_px"), "sigma_roundel_px": num("sigma_roundel_px")}
