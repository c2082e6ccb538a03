"""The diagnosis end to end on rendered film: frames -> extraction -> identification -> diagnosis.

A campaign of three films of synth's ``drag`` scenario (C_D = 0.3 concealed:
film.toml says nothing of it), released at the clean campaign's three
attitudes, rendered at 1600 x 1200 (the reader's specified resolution; the
full study over 5 seeds and every effect is benchmarks/bench_diagnose_film.py).
The product's reader measures the frames and the product's output-error fitter
runs the full diagnosis (all candidates). Tolerances are the issue's targets:

* drag selected first and nothing else claimed;
* CD0 within 20 % of the truth (its Cramer-Rao error here is ~1 %, so 20 % is
  far outside the noise);
* the residual RMS after within 1.5x the measurement error: here the error is
  known (the extracted trajectory against synth's truth), and the fit must leave
  no more than 1.5x of it. (The issue's figure is against the noise floor the
  diagnosis estimates from the frames, third differences; the reader's x error
  wanders slowly from frame to frame, which third differences do not see, so on
  some films the true x error itself is 1.5-3x that floor. The benchmark reports
  RMS / floor.)
* C_L and C_M over the visited (alpha, alpha-dot) closer to the truth after (measured C_L
  0.0129 -> 0.0031, C_M 0.0030 -> 0.00036). With the previous reader C_L did not move closer (0.0146 -> 0.0154):
  the zoom ratio's frame-to-frame noise (each frame's roundel diameter) was most of the z error
  and hid what leaving drag out does to C_L; the reader now takes the zoom from the film's
  diameter (dropfilm.reduce).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import synth
from dropfilm.aero import PolynomialAero
from dropfilm.diagnose import CHANNELS, diagnose
from dropfilm.extract import extract_film
from dropfilm.identify import load_drops

pytestmark = pytest.mark.slow

THETAS = (1.8, 2.25, 2.75)


def _render_and_extract(film, k: int, theta: float):
    """One drop of the campaign: rendered and extracted (in a worker process of the fixture's pool)."""
    synth.render_film("drag", film, seed=40 + k, overrides={"release": {"theta_deg": theta}})
    extract_film(film, film / "trajectory.csv")
    return film


@pytest.fixture(scope="module")
def drag_campaign(tmp_path_factory):
    """The three drops rendered and extracted, spread over two worker processes (each film's rendering
    and reading are deterministic and independent: the same files as one after the other)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from dropfilm.workers import init_film_worker
    root = tmp_path_factory.mktemp("drag-campaign")
    films = [root / f"drop{k + 1}" for k in range(len(THETAS))]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_film_worker) as ex:
        truths = list(ex.map(_render_and_extract, films, range(len(THETAS)), THETAS))
    return [f / "trajectory.csv" for f in truths], truths


def _visited(films):
    a, q = [], []
    for f in films:
        t = np.genfromtxt(f / "truth.csv", delimiter=",", names=True)
        ok = t["dropped"] == 0
        a.append(t["alpha_deg"][ok])
        q.append(t["alpha_dot_rad_s"][ok])
    return np.concatenate(a), np.concatenate(q)


def _measurement_error(csvs, films):
    """RMS of (extracted - true) per channel over the usable frames, each drop's mean removed
    (the fit has each drop's release position free)."""
    sq = {c: [] for c in CHANNELS}
    for csv, f in zip(csvs, films):
        m = np.genfromtxt(csv, delimiter=",", names=True, dtype=None, encoding=None)
        t = np.genfromtxt(f / "truth.csv", delimiter=",", names=True)
        row = {int(fr): i for i, fr in enumerate(t["frame"])}
        ok = m["usable"] == 1
        idx = [row[int(fr)] for fr in m["frame"][ok]]
        U = 110.0
        for c in CHANNELS:
            e = m[c][ok] - t[c][idx]
            if c == "x_m":                       # x = U t_nominal + film x (reduce) vs U t_true + ...
                e = e - U * (m["t_s"][ok] - t["t_true_s"][idx])
            sq[c].append(e - e.mean())
    return {c: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for c, v in sq.items()}


def _errors(coeffs, truth, visited):
    m, t = PolynomialAero.from_dict(coeffs), PolynomialAero.from_dict(truth)
    a, q = visited
    return (float(np.sqrt(np.mean((m.cl_of(a, q) - t.cl_of(a, q)) ** 2))),
            float(np.sqrt(np.mean((m.cm_of(a, q) - t.cm_of(a, q)) ** 2))))


@pytest.fixture(scope="module")
def drag_diagnosis(drag_campaign):
    csvs, films = drag_campaign
    truth = json.loads((films[0] / "truth.json").read_text())
    dg = diagnose(load_drops(csvs))
    visited = _visited(films)
    before = _errors(dg.baseline_coefficients, truth["coefficients"], visited)
    after = _errors(dg.final_coefficients, truth["coefficients"], visited)
    return dg, truth, before, after


def test_concealed_drag_is_found_on_rendered_film(drag_campaign, drag_diagnosis):
    csvs, films = drag_campaign
    dg, truth, (cl0, cm0), (cl1, cm1) = drag_diagnosis
    assert dg.selected and dg.selected[0] == "drag", dg.finding
    assert list(dg.selected) == ["drag"], dg.finding
    cd0 = dg.effect_estimates["drag"]["parameters"]["CD0"]
    assert cd0 == pytest.approx(truth["effects"]["drag"]["CD0"], rel=0.20)
    err = _measurement_error(csvs, films)
    for c in CHANNELS:
        assert dg.final_rms[c] <= 1.5 * err[c], (c, dg.final_rms[c], err[c], dg.noise[c], dg.finding)
        assert dg.final_rms[c] < dg.baseline_rms[c] or c != "x_m"     # drag's channel: the fit improved
    assert cm1 < cm0, (cm0, cm1)                   # measured 0.0030 -> 0.00036


def test_concealed_drag_refit_moves_cl_closer(drag_diagnosis):
    _, _, (cl0, _), (cl1, _) = drag_diagnosis
    assert cl1 < cl0, (cl0, cl1)                   # measured 0.0129 -> 0.0031
