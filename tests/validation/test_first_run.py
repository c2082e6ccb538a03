"""The first run, as a user sees it (issue 28): the README's main command on the bundled example, its
stderr, and the report it writes, checked in headless Chromium.

One run of the README's command (`dropfilm run fixtures/clean-a fixtures/clean-b fixtures/clean-c -o
OUT`, about 50 s on 2 cores: extraction, identification, diagnosis, report) serves every test here."""

from __future__ import annotations

import csv
import html
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers.browser import CHROMIUM, FLAGS

ROOT = Path(__file__).resolve().parents[2]
FILMS = ("clean-a", "clean-b", "clean-c")
CHANNELS = ("x_m", "z_m", "theta_deg")


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """The README's main command, run as a user runs it (from the repository, a fresh OUT):
    (OUT, the finished process)."""
    out = tmp_path_factory.mktemp("first") / "out"
    proc = subprocess.run([sys.executable, "-m", "dropfilm", "run", *[f"fixtures/{f}" for f in FILMS],
                           "-o", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def _page(out: Path) -> str:
    return (out / "report.html").read_text(encoding="utf-8")


def _text(fragment: str) -> str:
    return html.unescape(re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", fragment)))


def test_the_readme_command_warns_only_with_what_it_means(first_run):
    """No fit stopped at its evaluation cap; the collinearity of the regressors is one warning, said
    once, that names the flown envelope (as identification.json records it), the coefficients poorly
    determined and what is reliable."""
    out, proc = first_run
    warnings = [l for l in proc.stderr.splitlines() if "WARNING" in l]
    assert not any("did not converge" in w or "maximum number of function evaluations" in w for w in warnings)
    assert not any("collinear regressors in" in w for w in warnings)       # the old per-channel form
    assert len(warnings) == len(set(warnings)) == 1, warnings
    ident = json.loads((out / "identification.json").read_text())
    assert ident["info"]["success"] is True
    det = ident["determination"]
    (a0, a1), (q0, q1) = det["envelope"]["alpha_deg"], det["envelope"]["alpha_dot"]
    # the envelope is the frames' own (per_frame.csv), and the warning says it
    with open(out / "per_frame.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    alpha = np.array([float(r["alpha_deg"]) for r in rows])
    adot = np.array([float(r["alpha_dot_rad_s"]) for r in rows])
    assert (a0, a1, q0, q1) == (alpha.min(), alpha.max(), adot.min(), adot.max())
    w = warnings[0]
    assert f"alpha {a0:.1f}..{a1:.1f} deg and alpha-dot {q0:.2f}..{q1:.2f} rad/s" in w
    assert det["text"] in w and "reliable inside that envelope" in w
    # the coefficients it names as poorly determined are those over 25 % relative error, no others
    rel = {k: abs(ident["std_errors"][k] / v) for k, v in ident["coefficients"].items()}
    assert sorted(det["poorly_determined"]) == sorted(k for k, r in rel.items() if r > 0.25)
    assert sorted(det["not_determined"]) == sorted(k for k, r in rel.items() if r > 1.0)
    pc = sorted(100 * rel[k] for k in det["poorly_determined"])
    assert f"relative standard errors {pc[0]:.0f}-{pc[-1]:.0f} %" in w


def test_the_report_says_it_under_the_coefficients_and_draws_the_envelope(first_run):
    out, _ = first_run
    page = _page(out)
    ident = json.loads((out / "identification.json").read_text())
    i, j = page.index("<h2>Identified coefficients</h2>"), page.index("<h3>Re-simulation")
    assert html.escape(ident["determination"]["text"]) in page[i:j]
    # the figures of C_L, C_M and C_Lmax are drawn over the flown envelope and say so
    (a0, a1), (q0, q1) = ident["determination"]["envelope"]["alpha_deg"], ident["determination"]["envelope"]["alpha_dot"]
    flown = f"flown: alpha {a0:.1f}..{a1:.1f} deg, alpha-dot {q0:.2f}..{q1:.2f} rad/s"
    cap = re.search(r'<figure id="fig-cl_alpha">.*?<figcaption>(.*?)</figcaption>', page, re.S).group(1)
    assert flown in cap and "extrapolated" in cap
    assert "only where the maximum lies inside the flown envelope" in page
    for key in ("cl_alpha", "cm_alpha", "clmax"):
        assert cv2.imread(str(out / "plots" / f"{key}.png")) is not None
    # the figures as the report draws them from these records: each alpha-dot curve solid only inside the
    # flown envelope, the rest grey; and C_Lmax not drawn, since dC_L/dalpha (Eq. 9) is positive at every
    # flown point: C_L has no maximum there
    from dropfilm import plots
    from dropfilm.report import _model
    with open(out / "per_frame.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    alpha = np.array([float(r["alpha_deg"]) for r in rows])
    adot = np.array([float(r["alpha_dot_rad_s"]) for r in rows])
    model, env = _model(ident), plots.Envelope(alpha, adot)
    for kind in ("CL", "CM"):
        ax = plots.coefficient_figure(model, kind, alpha, adot).axes[0]
        levels = plots.alpha_dot_levels(adot)
        for line, lev in zip(ax.lines[:len(levels)], levels):
            assert np.all(env.contains(line.get_xdata(), lev))
        assert [c.get_label() for c in ax.collections].count(plots.EXTRAPOLATION_LABEL) == 1
    c = ident["coefficients"]
    slope = c["a1"] + 3 * c["a3"] * alpha**2 + 2 * c["a5"] * alpha * adot
    assert np.all(slope > 0)
    fig = plots.clmax_figure(model, envelope=env)
    assert np.all(np.isnan(fig.axes[0].lines[0].get_ydata()))
    assert any("do not determine C_Lmax" in t.get_text() for t in fig.axes[0].texts)


def _expected_sheet_frames(out: Path, film: str, noise: dict) -> list[int]:
    """The 12 frames of largest residual (in units of the fit's noise for the film, the largest of the
    three channels), largest first, then the first and last frame: from resim.csv and trajectory.csv."""
    with open(out / "resim.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["film"] == film]
    score = {int(r["frame"]): max(abs(float(r[f"{c}_measured"]) - float(r[f"{c}_simulated"])) / noise[c]
                                  for c in CHANNELS) for r in rows}
    worst = sorted(score, key=lambda f: -score[f])[:12]
    with open(out / film / "trajectory.csv", newline="") as fh:
        frames = [int(r["frame"]) for r in csv.DictReader(fh)]
    return worst + [f for f in (frames[0], frames[-1]) if f not in worst]


def test_a_detection_sheet_per_film_with_the_worst_frames_labelled(first_run):
    """Per film, the sheet shows the 12 frames of largest residual and the first and last, in that order,
    each a tile of crops at 2x and 4x (the frame's pixels as blocks) under its label."""
    from dropfilm import sheet
    from dropfilm.trajectory import read_trajectory_csv
    out, _ = first_run
    page = _page(out)
    ident = json.loads((out / "identification.json").read_text())
    assert "contact_sheet" not in page                                  # the thumbnails are gone
    for film in FILMS:
        expected = _expected_sheet_frames(out, film, ident["noise"][film])
        cap = re.search(rf'<figure id="fig-detections_{film}">.*?<figcaption>(.*?)</figcaption>', page, re.S).group(1)
        assert f"(frames {', '.join(map(str, expected))})" in cap, cap
        img = cv2.imread(str(out / "plots" / f"detections_{film}.png"))
        assert img is not None and img.shape[1] <= 1200                 # shown at its own scale on the page
        # the label of each tile: frame, file, usable flag and the frame's standard errors from trajectory.csv
        traj = read_trajectory_csv(out / film / "trajectory.csv")
        i = int(np.flatnonzero(traj.frame == expected[0])[0])
        res = sheet.frame_residuals({k: np.asarray(v) for k, v in _resim_cols(out, film).items()}, ident["noise"][film])
        label = " ".join(sheet.tile_label(sheet._traj_row(traj, i), res[expected[0]], 1))
        assert f"frame {expected[0]} ({traj.file[i]})  usable" in label and "rank 1" in label
        assert f"tail {traj.sigma_tail_px[i]:.2g} px" in label and f"axis {traj.sigma_axis_deg[i]:.2g} deg" in label
        # a tile's roundel crop is the frame's own pixels, each a 4x4 block, cut on whole pixels: its
        # top-left corner (outside the rings drawn) is exactly the frame's pixels enlarged
        rec = sheet.read_detections(out / film / "overlays" / "detections.json")[expected[0]]
        frame = cv2.imread(str(ROOT / "fixtures" / film / traj.file[i]))
        row = {**sheet._traj_row(traj, i), "tail_u_px": None, "tail_v_px": None}
        tile = sheet.draw_tile(frame, {**rec, "store": None}, row, None, None, None)
        r = rec["roundel"]
        half = max(r["radii"]) + sheet.ROUNDEL_MARGIN_PX
        u0, v0 = int(round(r["u"] - half)), int(round(r["v"] - half))
        label_h = 18 * 3 + 8                                  # three label lines, as draw_tile lays them out
        y, x = label_h + 6 + 18 + 4, 6                        # below the crop's title, after the gap
        z = sheet.END_ZOOM
        block = np.repeat(np.repeat(frame[v0:v0 + 4, u0:u0 + 4], z, axis=0), z, axis=1)
        np.testing.assert_array_equal(tile[y:y + 4 * z, x:x + 4 * z], block)


def _resim_cols(out: Path, film: str) -> dict:
    with open(out / "resim.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["film"] == film]
    return {k: [float(r[k]) for r in rows] for k in rows[0] if k != "film"}


def test_one_table_of_the_store_then_one_of_the_films(first_run):
    out, _ = first_run
    page = _page(out)
    assert page.count('<table class="films">') == 1 and page.count('class="kv store"') == 1
    assert page.count("199.5 kg") == 1 and page.count("110 m/s") == 1      # the store and flight said once
    films = re.search(r'<table class="films">(.*?)</table>', page, re.S).group(1)
    head = re.findall(r"<th>(.*?)</th>", films)
    assert head == ["", *FILMS]
    rows = [re.findall(r"<td>(.*?)</td>", r) for r in re.findall(r"<tr>(.*?)</tr>", films) if "<td>" in r]
    # the per-film facts, and a film.toml quantity only where the films differ in it
    facts = {"source", "frames on disk", "usable", "rejected"}
    for name, *values in rows:
        assert name in facts or len(set(values)) > 1, (name, values)
    assert {r[0] for r in rows} >= facts


def test_the_diagnosis_is_said_once(first_run):
    """The located mismatches, the finding and what is left unexplained: no clause twice."""
    from dropfilm.report import _clauses, _key
    out, _ = first_run
    page = _page(out)
    i, j = page.index("<h2>Diagnosis</h2>"), page.index("<h2>Per-frame measurements</h2>")
    section = page[i:j]
    k = section.find("<h3>Candidate physics</h3>")
    told = section[:k if k >= 0 else len(section)]
    texts = [_text(t) for t in re.findall(r"<td>[^<]*?</td>(?=</tr>)|<p class=\"finding\">.*?</p>|<li>.*?</li>", told, re.S)]
    clauses = [_key(c) for t in texts for c in _clauses(t.replace("Finding:", "")) if len(c) > 25]
    assert clauses and len(clauses) == len(set(clauses)), clauses
    diag = json.loads((out / "diagnosis.json").read_text())
    for m in diag["mismatches"]:                    # each located mismatch is there, once
        assert _text(told).count(m["text"][1:60]) == 1


def test_the_bundled_clean_films_have_nothing_to_explain(first_run):
    """The bundled 640 x 480 films are clean (no effect) and grainless: their reader's errors are slow
    (x error std 0.4-0.7 mm against a third-difference floor of 0.23 mm), and against third differences
    alone the diagnosis claimed drag and an ejector. Against the reader's own errors the model fits to
    within the noise: the run's diagnosis selects nothing, reports nothing confounded, finds no
    mismatch in x, z or theta and no significant candidate."""
    out, _ = first_run
    dg = json.loads((out / "diagnosis.json").read_text())
    assert dg["selected"] == [] and dg["confounded"] == [], dg["finding"]
    assert not [m for m in dg["mismatches"] if m["channel"] in CHANNELS], dg["mismatches"]
    assert dg["candidates"] and not any(c["significant"] for c in dg["candidates"])
    assert "within the measurement noise" in dg["finding"]


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package 'chromium'; "
                                              ".ci/run installs it) - cannot open the report in a browser")
def test_the_report_in_headless_chromium(first_run, tmp_path):
    """Every image decodes, nothing is wider than a 1280 px window, and the top of the page is written
    as report_top.png beside report.html for a person to look at."""
    out, _ = first_run
    page = out / "report.html"
    n = _page(out).count("<img ")
    common = FLAGS + [f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=15000",
                      "--window-size=1280,1600"]
    dom = subprocess.run([CHROMIUM, *common, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                         timeout=180)
    title = re.search(r"<title>(.*?)</title>", dom.stdout)
    assert title, dom.stderr[-2000:]
    assert title.group(1) == f"figures-loaded:{n}/{n}" and n >= 7
    width = int(re.search(r'data-scroll-width="(\d+)"', dom.stdout).group(1))
    assert width <= 1280, width
    shot = out / "report_top.png"
    subprocess.run([CHROMIUM, *common, f"--screenshot={shot}", page.as_uri()], capture_output=True, timeout=180)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1600, 1280) and img.std() > 10
    print(f"\nthe top of the report: {shot}")
