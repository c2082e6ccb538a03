"""The diagnosis end to end on measured trajectories with a concealed effect.

Data: tests/helpers/diagnose_scenarios.py (three drops pooled, 40 frames, 1 mm /
0.05 deg noise, each effect implemented there independently of
dropfilm.effects), diagnosed with the product's output-error fitter and the
whole catalog (one check with the reference fitter of that module).
One seed per scenario here (the full study, >= 5 seeds per
effect, is benchmarks/bench_diagnose.py). Tolerances:

* key parameter within 20 % (the issue's target; the Cramer-Rao errors of CD0,
  dCL0 and w0 on these data are a few %, so 20 % is > 3 sigma);
* residual RMS after within 1.5x the noise floor (the target; a correct model
  leaves the noise, RMS = floor within the ~10 % scatter of the floor estimate);
* C_L and C_M closer to the truth after than before.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dropfilm.diagnose import CHANNELS, diagnose
from dropfilm.effects import catalog
from tests.helpers.diagnose_scenarios import coefficient_errors, key_estimate, make_scenario, quick_fit

pytestmark = pytest.mark.slow

CONTRACT_KEYS = {"baseline", "mismatches", "candidates", "selected", "confounded", "final"}


def _check_contract(d: dict) -> None:
    assert CONTRACT_KEYS <= set(d)
    assert set(d["baseline"]) >= {"rms", "aicc"} and set(d["baseline"]["rms"]) == set(CHANNELS)
    for m in d["mismatches"]:
        assert set(m) >= {"channel", "frames", "text"} and m["channel"] in CHANNELS
    for c in d["candidates"]:
        assert set(c) >= {"id", "name", "explanation", "parameters", "delta_aicc", "significant"}
    for c in d["confounded"]:
        assert set(c) >= {"ids", "text"} and not set(c["ids"][:1]) & set(d["selected"])
    assert set(d["final"]) >= {"rms", "aicc"}


def _run(name, seed, ids=None, fit=None, params=None):
    """Diagnose a scenario with the candidates ``ids`` (default: the whole catalog), product fitter."""
    sc = make_scenario(name, seed, params=params)
    cat = catalog(sc.drops[0].cfg)
    cands = None if ids is None else [cat[i] for i in ids]
    return sc, diagnose(sc.drops, candidates=cands, fit=fit)


# The product's output-error fitter, all candidates (a few seconds a diagnosis);
# the study over >= 5 seeds per effect is in benchmarks/bench_diagnose.py, and on
# rendered film in benchmarks/bench_diagnose_film.py.
def test_drag_is_selected_first_and_the_fit_improves():
    sc, dg = _run("drag", 1)
    d = json.loads(dg.to_json())
    _check_contract(d)
    assert d["selected"] and d["selected"][0] == "drag", dg.finding
    # CD0 has a Cramer-Rao error ~0.001 here: 20 % is far outside the noise.
    assert key_estimate(dg, "drag") == pytest.approx(sc.truth["CD0"], rel=0.20)
    assert d["selected"] == ["drag"]               # never a wrong effect claimed
    for c in CHANNELS:
        assert dg.final_rms[c] <= 1.5 * dg.noise[c], (c, dg.final_rms[c], dg.noise[c])
    assert any(m["channel"] == "x_m" for m in d["mismatches"])   # located: x misses by cm
    cl0, cm0 = coefficient_errors(dg.baseline_coefficients, sc)
    cl1, cm1 = coefficient_errors(dg.final_coefficients, sc)
    assert cl1 < cl0
    assert "drag" in dg.finding and "delta AICc" in dg.finding


def test_the_reference_fitter_agrees_on_drag():
    # Another minimiser of the product's model (tests/helpers/diagnose_scenarios.py: known noise held,
    # its own scaling and stopping) finds the same effect: a check on the product's fitter.
    sc, dg = _run("drag", 1, ("drag", "ejection"), fit=quick_fit)
    assert dg.selected and dg.selected[0] == "drag", dg.finding
    assert key_estimate(dg, "drag") == pytest.approx(sc.truth["CD0"], rel=0.20)


def test_clean_data_selects_nothing():
    sc, dg = _run("clean", 3)
    assert dg.selected == () and not dg.confounded, dg.finding
    assert not any(c.significant for c in dg.candidates)
    assert math.isfinite(dg.baseline_aicc)


def test_a_pair_built_to_be_confounded_is_reported_so():
    # A constant aircraft acceleration az shows in z exactly as a constant extra lift
    # does (dCL0 = m az / (qbar S) = -0.84 for az = -2 m/s^2 here): the fit with
    # aircraft-motion has az correlated with CL0 beyond CONFOUNDED_R, so the
    # diagnosis must report the pair and not claim aircraft-motion.
    sc, dg = _run("aircraft-motion", 2)
    d = json.loads(dg.to_json())
    _check_contract(d)
    groups = [c["ids"] for c in d["confounded"]]
    assert any(g[0] == "aircraft-motion" and "CL0" in g for g in groups), (groups, dg.finding)
    assert "aircraft-motion" not in d["selected"]
    assert d["selected"] == []                      # never a wrong effect claimed
    assert "cannot" in dg.finding                   # said in plain words


def test_a_pitching_aircraft_is_found_about_its_own_cg():
    # The rendered study's aircraft motion: it rises (az = -3 m/s^2) and pitches nose-up
    # at 1.5 deg/s about its c.g., 0.55 m ahead of and 0.95 m above the store's release
    # c.g. Pitching about that pivot moves the store in the film by phi times the lever,
    # up to 15 mm, which a model turning about the release point leaves for drag or an
    # ejector to take. Either the effect is claimed with az within 20 % (az alone is
    # confounded with C_L0, but the pitch ties it down here) or it is reported
    # confounded with C_L0; nothing else is claimed.
    truth = {"az_m_s2": -3.0, "pitch_rate_deg_s": -1.5, "pivot_x_m": 0.55, "pivot_z_m": -0.95}
    # the candidates that took the drift before the pivot was modelled, and the effect
    sc, dg = _run("aircraft-motion", 4, ("drag", "ejection", "aircraft-motion"), params=truth)
    d = json.loads(dg.to_json())
    _check_contract(d)
    groups = [c["ids"] for c in d["confounded"]]
    test = max((t for r in dg.rounds for t in r if t.id == "aircraft-motion"), key=lambda t: -t.delta_aicc)
    if "aircraft-motion" in d["selected"]:
        assert key_estimate(dg, "aircraft-motion") == pytest.approx(-3.0, rel=0.20)
    else:
        assert any(g[0] == "aircraft-motion" and "CL0" in g for g in groups), (groups, dg.finding)
    # The pitch is in theta alone (0.05 deg of noise against 0.9 deg over 0.6 s), and the
    # pivot then follows from the 15 mm drift: both well determined either way.
    rates = [v for k, v in test.parameters.items() if k.startswith("pitch_rate_deg_s")]
    assert np.allclose(rates, -1.5, atol=0.15), rates
    lever = [np.hypot(test.parameters[f"pivot_x_m@{dr.name}"], test.parameters[f"pivot_z_m@{dr.name}"])
             for dr in sc.drops]
    assert np.allclose(lever, np.hypot(0.55, 0.95), rtol=0.25), lever
    assert set(d["selected"]) <= {"aircraft-motion"}, dg.finding
    # the fit with the effect (claimed or not) reaches the noise; without it x misses by cm
    for c in CHANNELS:
        assert test.rms[c] <= 1.5 * dg.noise[c], (c, test.rms[c], dg.noise[c])
    assert dg.baseline_rms["x_m"] > 5 * dg.noise["x_m"]


def test_ejection_start_reads_the_release_rates_off_the_film():
    # The data start for the ejector impulse: the smoothed dz/dt and dtheta/dt at release.
    # Truth w0 = 2.0 m/s, q0 = 5 deg/s (the rendered study's ejector) on 40 frames with
    # 1 mm / 0.05 deg noise. It only has to land in the right basin (the fit does the
    # rest). The end-point slope of the smoothing polynomial (degree chosen by AICc) is
    # good to a few hundredths of a m/s in w0 (a 2 m/s impulse moves z by 1.2 m), but
    # theta's end-point slope scatters by 2-3 deg/s per drop at 0.05 deg of noise: w0 to
    # 10 % per drop, q0 in the mean of the three drops to 3 deg/s (about 2 sigma).
    from dropfilm.diagnose import _ejection_start
    from dropfilm.effects import catalog
    sc = make_scenario("ejection", 3, params={"w0_m_s": 2.0, "q0_deg_s": 5.0})
    eff = catalog(sc.drops[0].cfg)["ejection"]
    v = np.array(_ejection_start(eff, sc.drops)).reshape(len(sc.drops), 2)
    np.testing.assert_allclose(v[:, 0], 2.0, rtol=0.1)
    assert abs(np.mean(v[:, 1]) - 5.0) < 3.0
    clean = make_scenario("clean", 3)
    v0 = np.array(_ejection_start(eff, clean.drops)).reshape(len(clean.drops), 2)
    assert np.all(v0[:, 0] < 0.1) and abs(np.mean(v0[:, 1])) < 3.0   # no impulse: near zero
