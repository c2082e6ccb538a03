"""report.html from a run's records: content, escaping, no refits, and a real browser."""

from __future__ import annotations

import dataclasses
import html
import json
import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from dropfilm.identify.known_truth import make_drops
from dropfilm.pipeline import FilmOutput, _write_run_json, identify_stage
from dropfilm.report import report_command
from tests.helpers.browser import CHROMIUM, FLAGS
from tests.helpers.report_support import HOSTILE, hostile_diagnosis, write_run_inputs

HOSTILE_NAME = 'drop<b>&"1'
EXPECTED_FIGURES = {"trajectory", "cl_alpha", "cm_alpha", "clmax", "diagnosis_residuals"}


@pytest.fixture(scope="module")
def run_out(tmp_path_factory) -> Path:
    """An OUT folder as `dropfilm run` leaves it, for two known-truth drops (one hostile name).

    Identified with the equation-error method (fast; the report does not care which
    method wrote the record); the diagnosis record is hand-written (hostile texts).
    """
    out = tmp_path_factory.mktemp("run")
    td = make_drops(seed=7, thetas_deg=(1.8, 2.75), frames=(30, 28))
    drops = [dataclasses.replace(td.drops[0], name=HOSTILE_NAME), td.drops[1]]
    names = write_run_inputs(out, drops)
    films = [FilmOutput(n, f"/films/{n}", n, 32, 30) for n in names]
    ov = out / HOSTILE_NAME / "overlays"
    ov.mkdir()
    for i in range(4):
        cv2.imwrite(str(ov / f"frame_{i + 1:04d}.png"), np.full((90, 120, 3), 40 * i, np.uint8))
    _, ident = identify_stage(out, films, method="equation-error")
    (out / "diagnosis.json").write_text(json.dumps(hostile_diagnosis()))
    rows = ["film,frame,t_s,x_m_before,x_m_after,z_m_before,z_m_after,theta_deg_before,theta_deg_after"]
    for r in ident.resim:
        for i, f in enumerate(r.frame):
            d = {c: float(r.measured[c][i] - r.simulated[c][i]) for c in ("x_m", "z_m", "theta_deg")}
            rows.append(f"{r.name},{f},{r.t_s[i]},{d['x_m']},{d['x_m'] / 2},{d['z_m']},{d['z_m'] / 2},"
                        f"{d['theta_deg']},{d['theta_deg'] / 2}")
    (out / "diagnosis_residuals.csv").write_text("\n".join(rows) + "\n")
    _write_run_json(out, films, {"diagnosis": True})
    return out


def _figures(page: str) -> list[str]:
    return re.findall(r'<figure id="fig-([^"]+)"><img alt="[^"]*" src="data:image/png;base64,', page)


def test_report_shows_every_record_escaped(run_out):
    records = {p: p.read_bytes() for p in run_out.glob("*.json")} | {p: p.read_bytes() for p in run_out.glob("*.csv")}
    text = report_command(run_out)
    page = (run_out / "report.html").read_text()
    figs = _figures(page)
    assert set(figs) == EXPECTED_FIGURES | {"contact_sheet_drop_b___1"}, figs
    assert f"with {len(figs)} figures" in text
    assert page.count("<img ") == len(figs) and "src=\"http" not in page        # self-contained
    # escaping: no raw markup from names or records, the escaped text is there
    assert "<script>alert" not in page and "<b>&" not in page
    assert html.escape(HOSTILE) in page and html.escape(HOSTILE_NAME) in page
    # coefficient table: the identified numbers, as written in identification.json
    ident = json.loads((run_out / "identification.json").read_text())
    for k in ("CL0", "a1", "CM0", "b6"):
        v, s = ident["coefficients"][k], ident["std_errors"][k]
        assert f"<td>{k}</td><td>{v:.6g}</td><td>{s:.3g}</td>" in page
    # store and flight data, the diagnosis, the rejected frames with their reason
    assert "199.5 kg" in page and "110 m/s" in page and "0.0707 m^2" in page
    assert "Selected: <b>drag</b>" in page and "delta AICc" in page
    assert page.count('<td>no</td><td>length-gate</td>') == 4
    # the report read the records and rewrote none of them
    assert all(p.read_bytes() == b for p, b in records.items())


def test_report_bad_folder(tmp_path):
    from dropfilm.errors import InputError
    with pytest.raises(InputError, match="no such output folder"):
        report_command(tmp_path / "nope")
    with pytest.raises(InputError, match="not the output of dropfilm run"):
        report_command(tmp_path)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package 'chromium'; "
                                              ".ci/run installs it) - cannot open the report in a browser")
def test_report_opens_in_headless_chromium(run_out, tmp_path):
    report_command(run_out)
    page = run_out / "report.html"
    n = len(_figures(page.read_text()))
    common = FLAGS + [f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000"]
    dom = subprocess.run([CHROMIUM, *common, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                         timeout=120)
    title = re.search(r"<title>(.*?)</title>", dom.stdout)
    assert title, dom.stderr[-2000:]
    assert title.group(1) == f"figures-loaded:{n}/{n}"                  # every figure decoded
    shot = tmp_path / "report.png"
    subprocess.run([CHROMIUM, *common, f"--screenshot={shot}", "--window-size=1280,2400", page.as_uri()],
                   capture_output=True, timeout=120)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (2400, 1280)
    assert img.std() > 10                                                # not a blank page


def test_coefficients_not_determined_are_marked(run_out):
    """The report and the run's summary mark exactly the coefficients whose standard error exceeds
    their value, and the report prints the determination sentence under the coefficients."""
    from dropfilm.pipeline import summary_text
    if not (run_out / "report.html").is_file():      # (written by the tests above in this module's folder)
        report_command(run_out)
    page = (run_out / "report.html").read_text()
    ident = json.loads((run_out / "identification.json").read_text())
    c, s = ident["coefficients"], ident["std_errors"]
    undetermined = {k for k in c if s[k] > abs(c[k])}
    assert undetermined and set(ident["determination"]["not_determined"]) == undetermined   # (these drops: a4, a5, b4)
    table = re.search(r'<table class="coef">(.*?)</table>', page, re.S).group(1)
    for row in re.findall(r"<tr>(.*?)</tr>", table):
        name = re.search(r"<td>(.*?)</td>", row)
        if name:
            assert ("not determined by these drops" in row) == (name.group(1) in undetermined), row
    assert html.escape(ident["determination"]["text"]) in page
    text = summary_text(run_out, [], ident, None)
    marked = set(re.findall(r"(\w+) = +\S+ \+- \S+ *\*", text))
    assert marked == undetermined and "* not determined by these drops" in text
