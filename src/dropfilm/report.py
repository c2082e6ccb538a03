"""``dropfilm report OUT``: the figures and one self-contained report.html from a run's files.

Reads only the records in OUT (``run.json``, each film's ``film.toml`` copy and
``trajectory.csv``, ``identification.json``, ``per_frame.csv``, ``resim.csv``,
``diagnosis.json``, ``diagnosis_residuals.csv``, the overlay images) and never
refits anything: the C_L and C_M curves are the identified polynomials
(Eqs. 9, 11) evaluated, the re-simulation is the one identification wrote.
Writes ``OUT/plots/*.png`` and ``OUT/report.html`` (the PNGs embedded as base64,
so the page is one file). Every text that comes from a file name, a film.toml or
a record is escaped with :func:`html.escape`.

A small script in the page sets ``document.title`` to ``figures-loaded:K/N``
(K of the N images decoded) once the page has loaded, and the body's
``data-scroll-width`` to the laid-out page's width, so that a headless browser
can check that every figure shows and that nothing overflows the window.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dropfilm import __version__
from dropfilm.aero import COEFF_NAMES, PolynomialAero
from dropfilm.config import FilmConfig, load_config
from dropfilm.errors import InputError
from dropfilm.trajectory import CHANNELS, Trajectory, atomic_write_text, read_trajectory_csv

log = logging.getLogger(__name__)

OVERLAY_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class FilmRecords:
    """One film's files in OUT, read."""

    name: str
    source: str
    trajectory: Trajectory
    cfg: FilmConfig | None
    overlays: tuple = ()
    unfit_text: str = ""              # under USABLE_PERCENT usable: extract's failure summary (inspect.txt)
    unfit_image: Path | None = None   # ... and its drawing of the first frame not usable (inspect.png)
    overlay_dir: Path | None = None   # the overlays' folder in OUT (with the reader's detections.json)


@dataclass(frozen=True)
class RunRecords:
    """Everything the report shows, as read from OUT."""

    out: Path
    films: tuple
    identification: dict | None = None
    per_frame: dict = field(default_factory=dict)    # film -> column -> array
    resim: dict = field(default_factory=dict)        # film -> column -> array
    diagnosis: dict | None = None
    diag_residuals: dict = field(default_factory=dict)
    records: Path | None = None     # where run.json, the JSONs, plots/ and report.html are (None: out)


# ------------------------------------------------------------------ reading OUT
def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not valid JSON ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def _read_table(path: Path, key: str = "film") -> dict:
    """A CSV grouped by its ``key`` column: {key value: {column: array}} (numbers as float)."""
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    groups: dict = {}
    for r in rows:
        groups.setdefault(r.get(key, ""), []).append(r)
    out = {}
    for k, rs in groups.items():
        cols = {}
        for c in rs[0]:
            if c == key:
                continue
            vals = [r[c] for r in rs]
            try:
                cols[c] = np.array([float(v) if v != "" else math.nan for v in vals])
            except ValueError:
                cols[c] = np.array(vals, dtype=object)
        out[k] = cols
    return out


def _film_entries(out: Path) -> list[dict]:
    run = _read_json(out / "run.json")
    if run and run.get("films"):
        return run["films"]
    if (out / "trajectory.csv").is_file():
        return [{"name": out.resolve().name, "source": "", "trajectory": "trajectory.csv",
                 "config": "film.toml", "overlays": "overlays"}]
    entries = []
    for p in sorted(out.glob("*/trajectory.csv")):
        d = p.parent.name
        entries.append({"name": d, "source": "", "trajectory": f"{d}/trajectory.csv",
                        "config": f"{d}/film.toml", "overlays": f"{d}/overlays"})
    return entries


def _unfit_records(folder: Path, traj: Trajectory) -> tuple[str, Path | None]:
    """An unfit film's failure summary and drawing beside its trajectory.csv (``inspect.txt``,
    ``inspect.png``: :func:`dropfilm.inspect.unfit_report`), or ("", None). Only for a film under
    USABLE_PERCENT usable: files of those names beside a film fit for identification are not its."""
    from dropfilm.extract import fit_for_identification
    from dropfilm.inspect import INSPECT_IMAGE, INSPECT_TEXT
    if fit_for_identification(len(traj), int(np.count_nonzero(traj.usable))):
        return "", None
    txt, png = folder / INSPECT_TEXT, folder / INSPECT_IMAGE
    try:
        text = txt.read_text(encoding="utf-8") if txt.is_file() else ""
    except (OSError, UnicodeDecodeError):
        text = ""
    return text, png if png.is_file() else None


def read_run(out: Path, records: Path | None = None) -> RunRecords:
    """Read a run's OUT folder; :class:`InputError` when it holds no run. ``records``: the folder holding
    the run's records (run.json, identification.json, ...) when not OUT itself (a run's records before
    they are moved into OUT: :func:`dropfilm.pipeline.run_command`); the trajectories are OUT's."""
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder")
    rec = Path(records) if records is not None else out
    entries = _film_entries(rec)
    if not entries:
        raise InputError(f"{out}: no trajectory.csv or run.json here (not the output of dropfilm run)")
    films = []
    for e in entries:
        traj = read_trajectory_csv(out / e["trajectory"])
        cfg_path = out / e.get("config", "film.toml")
        cfg = load_config(cfg_path) if cfg_path.is_file() else None
        ov_dir = out / e.get("overlays", "overlays")
        overlays = tuple(sorted(p for p in ov_dir.iterdir() if p.suffix.lower() in OVERLAY_SUFFIXES)) \
            if ov_dir.is_dir() else ()
        films.append(FilmRecords(e["name"], e.get("source", ""), traj, cfg, overlays,
                                 *_unfit_records((out / e["trajectory"]).parent, traj), overlay_dir=ov_dir))
    return RunRecords(out=out, films=tuple(films), identification=_read_json(rec / "identification.json"),
                      per_frame=_read_table(rec / "per_frame.csv"), resim=_read_table(rec / "resim.csv"),
                      diagnosis=_read_json(rec / "diagnosis.json"),
                      diag_residuals=_read_table(rec / "diagnosis_residuals.csv"), records=records)


# ------------------------------------------------------------------ figures
def _model(ident: dict) -> PolynomialAero | None:
    c = ident.get("coefficients") or {}
    if any(c.get(k) is None for k in COEFF_NAMES):
        return None
    return PolynomialAero.from_dict({k: float(c[k]) for k in COEFF_NAMES})


def make_figures(run: RunRecords) -> list[tuple[str, str, Path]]:
    """Draw every figure the records allow into OUT/plots; returns (key, caption, path) each."""
    from dropfilm import plots
    pdir = (run.records or run.out) / "plots"
    made: list[tuple[str, str, Path]] = []

    def save(key, caption, fig):
        made.append((key, caption, plots.save_png(fig, pdir / f"{key}.png")))

    cfgs = {f.name: f.cfg for f in run.films}
    if run.resim:
        drops = []
        for name, cols in run.resim.items():
            cfg = cfgs.get(name) or next((c for c in cfgs.values() if c is not None), None)
            U = cfg.flight.airspeed_m_s if cfg is not None else 0.0
            drops.append({"name": name, "t_s": cols["t_s"], "airspeed_m_s": U,
                          "measured": {c: cols[f"{c}_measured"] for c in CHANNELS},
                          "simulated": {c: cols[f"{c}_simulated"] for c in CHANNELS}})
        save("trajectory", "Measured trajectory (points) and its re-simulation with the identified model "
             "(lines), with the residuals below.", plots.trajectory_figure(drops))
    model = _model(run.identification) if run.identification else None
    if model is not None:
        a = np.concatenate([c["alpha_deg"] for c in run.per_frame.values()]) if run.per_frame else np.array([])
        ad = np.concatenate([c["alpha_dot_rad_s"] for c in run.per_frame.values()]) if run.per_frame \
            else np.array([])
        env = plots.Envelope(a, ad)
        flown = f" ({env.text()})" if not env.empty else ""
        save("cl_alpha", "C_L against alpha for several alpha-dot (Eq. 9 as identified; cf. seed Fig. 7), "
             f"with the points the drops visited: solid inside the flown envelope{flown}, grey dashed where "
             "the polynomial is extrapolated beyond it.", plots.coefficient_figure(model, "CL", a, ad))
        save("cm_alpha", "C_M against alpha for several alpha-dot (Eq. 11 as identified; cf. seed Fig. 8): "
             "solid inside the flown envelope, grey dashed where extrapolated.",
             plots.coefficient_figure(model, "CM", a, ad))
        save("clmax", "C_Lmax and the alpha where it occurs against alpha-dot (cf. seed Fig. 9), over the "
             "flown alpha-dot and only where the maximum lies inside the flown envelope.",
             plots.clmax_figure(model, envelope=env) if not env.empty else plots.clmax_figure(model))
    noise = (run.identification or {}).get("noise") or {}
    for f in run.films:
        sheet_path = _detection_sheet(run, f, noise.get(f.name), pdir, len(run.films) == 1)
        if sheet_path is not None:
            path, why = sheet_path
            made.append(("detections" if len(run.films) == 1 else f"detections_{_slug(f.name)}",
                         f"Detection sheet of {f.name}: {why}", path))
        elif f.overlays:
            key = "contact_sheet" if len(run.films) == 1 else f"contact_sheet_{_slug(f.name)}"
            save(key, f"Overlays of {f.name}: the detections drawn on the frames (no detection sheet: "
                 f"{_no_sheet_reason(f)}).", plots.contact_sheet(f.overlays, title=f"Detections: {f.name}"))
    if run.diag_residuals:
        series = []
        for name, cols in run.diag_residuals.items():
            series.append({"name": name, "t_s": cols["t_s"],
                           "before": {c: cols[f"{c}_before"] for c in CHANNELS if f"{c}_before" in cols},
                           "after": {c: cols[f"{c}_after"] for c in CHANNELS if f"{c}_after" in cols}})
        save("diagnosis_residuals", "Residuals of the re-simulation before and after the physics the "
             "diagnosis selected.", plots.residuals_figure(series))
    keep = {p.name for _, _, p in made}
    for old in pdir.glob("*.png") if pdir.is_dir() else ():
        if old.name not in keep:            # a figure of an earlier run whose record is gone
            old.unlink()
    return made


SHEET_PNG_COMPRESSION = 6     # zlib level: 10 % smaller than OpenCV's default 3 at about the same speed


def _no_sheet_reason(f: FilmRecords) -> str:
    from dropfilm.extract import DETECTIONS_NAME
    if f.overlay_dir is None or not (f.overlay_dir / DETECTIONS_NAME).is_file():
        return (f"no {DETECTIONS_NAME} beside the overlays (extracted by an older dropfilm: "
                "run again with --re-extract)")
    return f"the film's frames are not at {f.source or 'its source'} any more"


def _detection_sheet(run: RunRecords, f: FilmRecords, noise: dict | None, pdir: Path,
                     single: bool) -> tuple[Path, str] | None:
    """The film's detection sheet (:mod:`dropfilm.sheet`) as plots/detections[_<film>].png and its
    caption; None where the reader's detections or the film's frames are not there."""
    from dropfilm import sheet
    from dropfilm.extract import DETECTIONS_NAME
    from dropfilm.trajectory import atomic_write_bytes
    if f.overlay_dir is None or not f.source:
        return None
    det = sheet.read_detections(f.overlay_dir / DETECTIONS_NAME)
    film_dir = Path(f.source)
    if not det or not film_dir.is_dir():
        return None
    residuals = sheet.frame_residuals(run.resim.get(f.name), noise)
    try:
        img, shown = sheet.detection_sheet(film_dir, f.trajectory, det, residuals, f.cfg,
                                           title=f"{f.name}: detections on the frame's pixels")
    except (OSError, InputError) as exc:
        log.warning("%s: no detection sheet (%s)", f.name, exc)
        return None
    import cv2
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, SHEET_PNG_COMPRESSION])
    path = pdir / ("detections.png" if single else f"detections_{_slug(f.name)}.png")
    atomic_write_bytes(path, buf.tobytes())
    n_res = min(sheet.N_WORST, len(residuals))
    why = (f"crops of the store (2x), its tail and nose (4x) and the roundel (2-4x; each frame pixel a block) with "
           f"the reader's fits drawn, for the {n_res} frames with the largest re-simulation residuals "
           f"(largest first) and the first and last frames (frames {', '.join(map(str, shown))}); each labelled "
           "with its frame, usable or its reason, its residuals in sigmas and its standard errors.")
    return path, why


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


# ------------------------------------------------------------------ HTML
def _e(v) -> str:
    return html.escape(str(v), quote=True)


def _shown(v, digits: int = 4) -> str:
    if v is None:
        return "n/a"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return _e(v)
    return "n/a" if not math.isfinite(v) else f"{v:.{digits}g}"


def _table(header, rows, cls: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>'


def _store_rows(f: FilmRecords) -> list[tuple[str, str]]:
    """The store's quantities from a film's film.toml (one store for all the films of a run)."""
    s = f.cfg.store
    return [("store length l", f"{s.length_m:g} m"), ("mass m", f"{s.mass_kg:g} kg"),
            ("c.g. from tail d", f"{s.cg_from_tail_m:g} m"), ("I_yy", f"{s.pitch_inertia_kg_m2:g} kg m^2"),
            ("reference area S", f"{s.reference_area_m2:g} m^2"), ("K_yy = sqrt(I/m)/l", f"{s.k_yy:.4g}")]


def _flight_rows(f: FilmRecords) -> list[tuple[str, str]]:
    """A film's flight and camera quantities (and mu, which takes the flight's air density)."""
    fl, fm = f.cfg.flight, f.cfg.film
    return [("mu = m/(rho S l)", f"{f.cfg.mu():.4g}"), ("airspeed U", f"{fl.airspeed_m_s:g} m/s"),
            ("air density rho", f"{fl.air_density_kg_m3:g} kg/m^3"),
            ("frame rate N", f"{fm.frame_rate_hz:g} frames/s"), ("release frame", f"{fm.release_frame}"),
            ("flight direction", fm.flight_direction), ("length gate", _gate_text(fm))]


def _frames_rows(f: FilmRecords) -> list[tuple[str, str]]:
    t = f.trajectory
    reasons = Counter(str(r) for r, u in zip(t.reason, t.usable) if not u)
    return [("source", f.source or "n/a"), ("frames on disk", f"{len(t)}"), ("usable", f"{int(t.usable.sum())}"),
            ("rejected", ", ".join(f"{k} x {n}" for k, n in sorted(reasons.items())) or "none")]


def _films_section(films) -> str:
    """One table of the store (and of what every film shares), then one table of the films: a column
    per film, only the rows in which they differ (where they come from, their frames, and any film.toml
    quantity not the same in all). A quantity of the store that differs between films is listed among
    them, marked: the films of one run should be of one store."""
    films = list(films)
    with_cfg = [f for f in films if f.cfg is not None]
    parts = []
    common, differ = [], []
    if with_cfg:
        for getter, store in ((_store_rows, True), (_flight_rows, False)):
            per = [getter(f) for f in with_cfg]
            for k, (name, value) in enumerate(per[0]):
                values = [p[k][1] for p in per]
                if all(v == value for v in values):
                    common.append((name, value))
                else:
                    differ.append((name + (" (the store's: differs between the films!)" if store else ""),
                                   {f.name: p[k][1] for f, p in zip(with_cfg, per)}))
        title = "quantity" if len(films) == 1 else "store, and what every film shares"
        parts.append(_table((title, "value"), [(_e(a), _e(b)) for a, b in common], "kv store"))
    rows = []
    per = [_frames_rows(f) for f in films]
    for k, (name, _) in enumerate(per[0]):
        rows.append((name, {f.name: p[k][1] for f, p in zip(films, per)}))
    rows += differ
    header = ("", *[f.name for f in films])
    body = [(_e(name), *[_e(vals.get(f.name, "n/a")) for f in films]) for name, vals in rows]
    parts.append(_table(header, body, "films"))
    parts += [_unfit_section(f) for f in films]
    return "\n".join(p for p in parts if p)


def _unfit_section(f: FilmRecords) -> str:
    """A film under USABLE_PERCENT usable: the verdict, extract's failure summary and the frame's
    inspection text, and the drawing of its first frame not usable (embedded)."""
    from dropfilm.extract import USABLE_PERCENT, fit_for_identification
    t = f.trajectory
    n_used = int(np.count_nonzero(t.usable))
    if fit_for_identification(len(t), n_used):
        return ""
    # (styled in place: the page's style sheet stays that of a report without an unfit film)
    parts = ['<div class="unfit" style="border-left:4px solid #b00;padding-left:.8em">'
             f"<p>{_e(f.name)}: <b>This trajectory is unfit for identification</b>: {n_used} of {len(t)} frames usable, "
             f"under the {USABLE_PERCENT} % needed.</p>"]
    if f.unfit_text:
        parts.append(f'<pre style="font-size:.8em;white-space:pre-wrap">{_e(f.unfit_text.rstrip())}</pre>')
    if f.unfit_image is not None:
        try:
            data = base64.b64encode(Path(f.unfit_image).read_bytes()).decode("ascii")
        except OSError:
            data = ""
        if data:
            cap = f"{f.name}: the first frame not usable, with what the reader found in it."
            parts.append(f'<figure id="fig-inspect-{_e(_slug(f.name))}"><img alt="{_e(cap)}" '
                         f'src="data:image/png;base64,{data}"><figcaption>{_e(cap)}</figcaption></figure>')
    return "\n".join(parts) + "</div>"


def _identification_section(ident: dict | None) -> str:
    if not ident:
        return "<p>No identification.json in this folder.</p>"
    from dropfilm.identify.result import NOT_DETERMINED_MARK
    c, se = ident.get("coefficients", {}), ident.get("std_errors", {})
    det = ident.get("determination") or {}
    undetermined = set(det.get("not_determined") or [])
    rows = [(_e(k), _shown(c.get(k), 6), _shown(se.get(k), 3),
             _shown(abs(se[k] / c[k]) * 100 if c.get(k) and se.get(k) is not None else None, 3),
             f'<b class="undetermined">{_e(NOT_DETERMINED_MARK)}</b>' if k in undetermined else "")
            for k in COEFF_NAMES]
    if not undetermined:
        rows = [r[:4] for r in rows]
    rms = ident.get("trajectory_rms", {})
    txt = (f"<p>Method: {_e(ident.get('method', '?'))}; films: {_e(', '.join(map(str, ident.get('films', []))))}; "
           f"{_e(ident.get('frames_used', '?'))} frames used. alpha in degrees, alpha-dot in rad/s (Eqs. 9, 11).</p>")
    t = _table(("coefficient", "value", "standard error", "relative (%)", "note")[:len(rows[0])], rows, "coef")
    # what the drops determine, the same sentence the command line warned with (identification.json)
    if det.get("text"):
        t += f'<p class="determination"><b>What these drops determine:</b> {_e(det["text"])}.</p>'
    info = ident.get("info") or {}
    if info.get("success") is False:
        t += (f'<p class="determination"><b>The fit did not converge</b> ({_e(info.get("message", ""))}; '
              f'{_e(info.get("evaluations", "?"))} evaluations): its coefficients and standard errors are not '
              "a minimum of the misfit and should not be used.</p>")
    # x's deviation in metres beside its travel (x - U t moves only mm without much drag: a per cent of
    # that says nothing about the fit); z's and theta's as the seed checks them, per cent of travel
    rs = [(_e(r.get("film")), _e(r.get("frames_reached")),
           *[_shown((r.get("rms") or {}).get(ch), 3) for ch in CHANNELS],
           _shown((r.get("max") or {}).get("x_m"), 3), _shown((r.get("travel") or {}).get("x_m"), 3),
           *[_shown(((r.get("percent_of_travel") or {}).get(ch) or {}).get("max"), 3) for ch in CHANNELS[1:]])
          for r in ident.get("resim", [])]
    rs.append(("all (rms)", "", *[_shown(rms.get(ch), 3) for ch in CHANNELS], "", "", "", ""))
    t2 = _table(("film", "frames reached", "rms x (m)", "rms z (m)", "rms theta (deg)",
                 "max x (m)", "travel of x - U t (m)", "max z / travel (%)", "max theta / travel (%)"), rs)
    return txt + t + "<h3>Re-simulation against the measurements</h3>" + t2


def _clauses(text: str) -> list[str]:
    """A text's clauses: split at "; " and at sentence ends, not inside parentheses."""
    out, depth, cur = [], 0, ""
    i = 0
    while i < len(text):
        ch = text[i]
        depth += (ch == "(") - (ch == ")")
        if depth == 0 and (text.startswith("; ", i) or (text.startswith(". ", i) and i > 0 and not text[i - 1].isdigit())):
            out.append(cur + (ch if ch == "." else ""))
            cur, i = "", i + 2
            continue
        cur += ch
        i += 1
    if cur.strip():
        out.append(cur)
    return [c.strip() for c in out if c.strip()]


def _key(clause: str) -> str:
    """A clause compared with the others: lower case, without a leading "located but unexplained:" and
    its end's punctuation."""
    c = clause.strip().rstrip(".;").lower()
    for head in ("located but unexplained: ", "left unexplained: "):
        if c.startswith(head):
            c = c[len(head):]
    return c


class _SaidOnce:
    """The diagnosis's texts, each clause said once: a clause already said is left out of the later
    texts (the diagnosis composes its finding and its unexplained notes from the mismatches' texts).
    The texts are taken in the order mismatches, unexplained notes, finding, so that each clause stays
    where it belongs (a located mismatch in its table, why it is unexplained in that list), and the
    finding keeps what it adds; the page shows them as mismatches, finding, unexplained."""

    def __init__(self) -> None:
        self.said: set[str] = set()

    def __call__(self, text) -> str:
        kept = []
        for c in _clauses(str(text or "")):
            k = _key(c)
            if k and k not in self.said:
                self.said.add(k)
                kept.append(c.rstrip(";"))
        out = ""
        for c in kept:
            if not out:
                out = c
            elif out.endswith("."):
                out += " " + c[:1].upper() + c[1:]
            else:
                out += "; " + c
        return out[:1].upper() + out[1:] if out else ""


def _diagnosis_section(diag: dict | None) -> str:
    if not diag:
        return "<p>No diagnosis in this run.</p>"
    base, final = diag.get("baseline") or {}, diag.get("final") or {}

    def rms_text(d):
        r = d.get("rms") or {}
        return (f"x {_shown(r.get('x_m'), 3)} m, z {_shown(r.get('z_m'), 3)} m, theta {_shown(r.get('theta_deg'), 3)} deg; "
                f"AICc {_shown(d.get('aicc'), 6)}")
    say = _SaidOnce()
    parts = [f"<p>Baseline (the seed's model): {rms_text(base)}.<br>Final: {rms_text(final)}.</p>"]
    mm = diag.get("mismatches") or []
    if mm:
        parts.append("<h3>Where the re-simulation misses</h3>")
        parts.append(_table(("channel", "frames", "what"), [(_e(m.get("channel")), _e(m.get("frames")),
                                                              _e(say(m.get("text")))) for m in mm]))
    unexplained = [(u, say(u.get("text"))) for u in diag.get("unexplained") or [] if isinstance(u, dict)]
    unexplained = [(u, t) for u, t in unexplained if t]
    finding = say(diag.get("finding"))
    if finding:
        parts.append(f'<p class="finding">Finding: {_e(finding)}</p>')
    sel = diag.get("selected") or []
    parts.append(f"<p>Selected: <b>{_e(', '.join(sel)) if sel else 'nothing'}</b>.</p>")
    if unexplained:
        parts.append('<h3>Left unexplained</h3><ul class="unexplained">' + "".join(
            f"<li>{_e(u.get('channel'))}, frames {_e(u.get('frames'))}: {_e(t)}</li>" for u, t in unexplained)
            + "</ul>")
    cands = diag.get("candidates") or []
    if cands:
        rows = [(_e(c.get("id")), _e(c.get("name")), _e(c.get("explanation")),
                 _e(", ".join(f"{k} = {_shown(v)}" for k, v in (c.get("parameters") or {}).items())),
                 _shown(c.get("delta_aicc"), 4), "yes" if c.get("significant") else "no") for c in cands]
        parts.append("<h3>Candidate physics</h3>")
        parts.append(_table(("id", "effect", "explanation", "parameters", "delta AICc", "significant"), rows))
    conf = diag.get("confounded") or []
    if conf:
        parts.append("<h3>What the data cannot tell apart</h3><ul>" + "".join(
            f"<li><b>{_e(' / '.join(map(str, c.get('ids', []))))}</b>: {_e(c.get('text'))}</li>" for c in conf)
            + "</ul>")
    return "\n".join(parts)


def _per_frame_section(f: FilmRecords, per_frame: dict) -> str:
    t = f.trajectory
    pf = per_frame.get(f.name) or (next(iter(per_frame.values())) if len(per_frame) == 1 else {})
    lookup = {}
    if pf:
        for i, fr in enumerate(pf["frame"]):
            lookup[int(fr)] = {k: pf[k][i] for k in ("alpha_deg", "alpha_dot_rad_s", "CL", "CM") if k in pf}
    rows = []
    for i in range(len(t)):
        p = lookup.get(int(t.frame[i]), {})
        cls = "" if t.usable[i] else ' class="rej"'
        rows.append((f"<span{cls}>{int(t.frame[i])}</span>", _e(t.file[i]), _shown(t.t_s[i], 4),
                     "yes" if t.usable[i] else "no", _e(t.reason[i]), _shown(t.x_m[i], 5), _shown(t.z_m[i], 4),
                     _shown(t.theta_deg[i], 4), _shown(p.get("alpha_deg"), 4), _shown(p.get("alpha_dot_rad_s"), 3),
                     _shown(p.get("CL"), 3), _shown(p.get("CM"), 3)))
    return (f"<details open><summary>{_e(f.name)}: {len(t)} frames</summary>"
            + _table(("frame", "file", "t (s)", "usable", "reason", "x (m)", "z (m)", "theta (deg)",
                      "alpha (deg)", "alpha-dot (rad/s)", "C_L", "C_M"), rows, "frames") + "</details>")


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222;padding:0 1em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}th,td{border:1px solid #ccc;padding:.2em .5em}
th{background:#f2f2f2}table.frames td{font-family:monospace}.rej{color:#b00}.undetermined{color:#b00}
p.determination{border-left:4px solid #c80;padding-left:.8em;max-width:60em}
figure{margin:1.2em 0}figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.9em;color:#444}
"""

_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.title = 'figures-loaded:' + ok + '/' + imgs.length;
  // the page's laid-out width, for a browser test that nothing overflows the window
  document.body.setAttribute('data-scroll-width', document.documentElement.scrollWidth);
});
"""


def render_html(run: RunRecords, figures: list[tuple[str, str, Path]]) -> str:
    """The report page (figures embedded as base64 PNG)."""
    names = ", ".join(f.name for f in run.films)
    figs = []
    for key, caption, path in figures:
        data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
        figs.append(f'<figure id="fig-{_e(key)}"><img alt="{_e(caption)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{_e(caption)}</figcaption></figure>")
    body = [f"<h1>dropfilm report: {_e(names)}</h1>",
            f"<p>dropfilm {_e(__version__)}; folder <code>{_e(run.out.resolve())}</code>.</p>",
            "<h2>Store and films</h2>", _films_section(run.films),
            "<h2>Identified coefficients</h2>", _identification_section(run.identification),
            "<h2>Figures</h2>", *figs,
            "<h2>Diagnosis</h2>", _diagnosis_section(run.diagnosis),
            "<h2>Per-frame measurements</h2>",
            "<p>Rejected frames are red, with their reason.</p>",
            *[_per_frame_section(f, run.per_frame) for f in run.films]]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>dropfilm report: {_e(names)}</title><style>{_CSS}</style>"
            f"<script>{_SCRIPT}</script></head>\n<body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_report(out: Path, records: Path | None = None) -> tuple[Path, list]:
    """(Re)write OUT/plots/*.png and OUT/report.html from OUT's records; returns (html path, figures).
    ``records``: the folder holding the records, and where the figures and report.html go, when not OUT
    (:func:`read_run`)."""
    run = read_run(Path(out), records)
    figures = make_figures(run)
    path = (Path(records) if records is not None else Path(out)) / "report.html"
    atomic_write_text(path, render_html(run, figures))
    return path, figures


def report_command(out: Path) -> str:
    """``dropfilm report OUT``: rewrite the figures and report.html; returns one line."""
    path, figures = write_report(Path(out))
    return f"wrote {path} with {len(figures)} figures"


def _gate_text(film) -> str:
    """The length gate as reduce.length_tolerance_px applies it."""
    from dropfilm.reduce import ASSUMED_PRINT_STORE_LENGTH_MM
    if film.print_px_per_mm is not None:
        return (f"+-{film.length_tolerance_mm:g} mm on the print "
                f"({film.length_tolerance_mm * film.print_px_per_mm:.3g} px at {film.print_px_per_mm:g} px/mm)")
    pct = 100.0 * film.length_tolerance_mm / ASSUMED_PRINT_STORE_LENGTH_MM
    return (f"+-{pct:.2g} % of the apparent length (no print_px_per_mm: a print with the store "
            f"{ASSUMED_PRINT_STORE_LENGTH_MM:g} mm long is assumed)")
