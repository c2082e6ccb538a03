"""Candidate refits that do not depend on their start, and what the diagnosis says about them.

Data: fixtures/diagnose-drag-s4, the product reader's trajectory of
`dropfilm synth D --scenario drag --seed 4 --size 800x600 --frames 36` (one drop,
C_D0 = 0.3 concealed; regenerate with the commands in fixtures/README.md). On this
drop the baseline's coefficients bend to mimic the missing axial force (C_L0 = 3.6,
truth 0.044), and a drag refit started from them stopped at its guess, C_D0 = 0.1,
with delta AICc +2.2: the global stage (the located residual projected on the
effect's sensitivities) must find it. The study over seeds 0-4 from rendered film is
benchmarks/bench_diagnose_drag_film.py.

Tolerances: C_D0 within 20 % (the issue's target; its Cramer-Rao error on this drop is
3e-4, so 20 % is far outside the noise); the projected start within 20 % too (one
Gauss-Newton step from the baseline; the drag's signature, x falling back as t^2, is
nearly linear in C_D0 over 0.6 s).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dropfilm.diagnose import (NESTED_TOLERANCE, _projection_start, diagnose, nested_excess,
                               noise_floor, per_drop_summary)
from dropfilm.effects import catalog
from dropfilm.identify import load_drops, output_error
from dropfilm.pipeline import diagnosis_headline

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "diagnose-drag-s4" / "trajectory.csv"
TRUE_CD0 = 0.3


@pytest.fixture(scope="module")
def drag_drop():
    drops = load_drops([FIXTURE])
    return drops, output_error(drops, quiet=True)


@pytest.mark.slow
def test_the_residual_projected_on_drag_starts_near_the_truth(drag_drop):
    drops, base = drag_drop
    assert base.coefficients["CL0"] > 1.0          # the baseline has bent to mimic the drag
    start, better = _projection_start(drops, base, [], catalog(drops[0].cfg)["drag"], noise_floor(drops))
    assert better
    assert start["drag.CD0"] == pytest.approx(TRUE_CD0, rel=0.2)


@pytest.mark.slow
def test_drag_on_one_film_is_found_whatever_the_start(drag_drop):
    drops, base = drag_drop
    cat = catalog(drops[0].cfg)
    dg = diagnose(drops, candidates=[cat["drag"], cat["ejection"]], baseline=base)
    assert dg.selected == ("drag",), dg.finding
    cd0 = dg.effect_estimates["drag"]["parameters"]["CD0"]
    assert cd0 == pytest.approx(TRUE_CD0, rel=0.2)
    # No failed refit left standing: every refit of every round fits at least as well as the model it nests.
    tests = [t for rnd in dg.rounds for t in rnd]
    assert tests
    for t in tests:
        assert not t.failed, (t.id, t.failed)
        assert t.nested_excess <= NESTED_TOLERANCE, (t.id, t.round, t.nested_excess)
    # the x mismatch (33 mm against 0.24 mm of noise) is explained: nothing left, and the summary says so
    assert dg.final_rms["x_m"] < 1.5 * dg.noise["x_m"]
    d = dg.to_dict()
    assert not d["unexplained"]
    assert diagnosis_headline(d) == "diagnosis: selected drag"
    # the finding says each thing once
    sentences = [s for s in re.split(r"(?<=[.;])\s+", dg.finding) if len(s) > 20]
    assert len(sentences) == len(set(sentences)), dg.finding


def test_the_headline_never_says_the_model_suffices_over_a_mismatch():
    left = {"selected": [], "confounded": [], "noise_floor": {"x_m": 0.00024, "z_m": 1e-4, "theta_deg": 0.007},
            "final": {"rms": {"x_m": 0.0328, "z_m": 1e-4, "theta_deg": 0.007}},
            "unexplained": [{"channel": "x_m", "frames": [1, 36], "shape": "t^2", "text": "..."}]}
    line = diagnosis_headline(left)
    assert "suffices" not in line
    assert "left unexplained" in line and "32.8 mm" in line and "0.24 mm" in line
    clean = dict(left, unexplained=[])
    assert diagnosis_headline(clean) == "diagnosis: selected nothing (the seed model suffices)"
    hidden = dict(clean, confounded=[{"ids": ["frame-rate", "CL0"], "text": "..."}])
    assert "suffices" not in diagnosis_headline(hidden) and "confounded" in diagnosis_headline(hidden)


def test_per_drop_parameters_are_summarised_by_mean_and_spread():
    lines = per_drop_summary({"w0_m_s@drop-a": 2.0, "w0_m_s@drop-b": 2.2, "w0_m_s@drop-c": 2.1, "CD0": 0.3},
                             {"w0_m_s": "m/s", "CD0": "-"})
    assert lines == ["w0_m_s mean 2.1 m/s, spread 0.1 m/s over 3 drops"]


def test_nested_excess_is_zero_for_the_same_fit_and_positive_for_a_worse_one(drag_drop):
    # the measure the failed-fit rule uses: a fit against itself is 0; the baseline against the drag
    # refit (which fits x to the noise) is far worse
    drops, base = drag_drop
    noise = noise_floor(drops)
    assert nested_excess(base, base, drops, noise) == pytest.approx(0.0, abs=1e-9)
    drag = output_error(drops, effects=[catalog(drops[0].cfg)["drag"]], start={"drag.CD0": 0.3}, quiet=True)
    assert nested_excess(drag, base, drops, noise) < -100
    assert nested_excess(base, drag, drops, noise) > 10


@pytest.mark.slow
def test_a_camera_error_that_could_hide_is_reported_and_one_that_cannot_is_not():
    # The camera speed rising from 57 to 63 frames/s (mean 60) while film.toml says 64, on one short drop
    # (20 frames, 1 mm / 0.05 deg): the coefficients absorb it (its standard error is several frames/s,
    # so all of 56-64 lies within 2 of them): absorbed, with a coefficient as partner. On a clean 40-frame
    # drop at 0.3 mm / 0.01 deg the same fit pins the speed to a fraction of a frame/s: nothing could hide.
    from tests.helpers.diagnose_scenarios import make_scenario
    from dropfilm.aero import COEFF_NAMES
    from dropfilm.diagnose import absorbed_by_coefficients
    cam = make_scenario("frame-rate", 1, params={"frame_rate_hz": 60.0, "drift_hz_per_s": 6.0 / (19 / 60.0)},
                        n_frames=20, thetas_deg=(2.25,))
    fr = catalog(cam.drops[0].cfg)["frame-rate"]
    fit = output_error(cam.drops, effects=[fr], quiet=True)
    absorbed = absorbed_by_coefficients(fit, fr, [fr])
    assert [a[0] for a in absorbed] == [f"frame-rate.frame_rate_hz@{cam.drops[0].name}"]
    assert all(a[1] in COEFF_NAMES or a[1] == "scale of all coefficients" for a in absorbed)
    assert absorbed[0][3:] == (56.0, 64.0)
    clean = make_scenario("clean", 1, thetas_deg=(2.25,), sigma_pos_m=3e-4, sigma_theta_deg=0.01)
    fit = output_error(clean.drops, effects=[fr], quiet=True)
    assert absorbed_by_coefficients(fit, fr, [fr]) == ()
