"""The diagnosis end to end on measured trajectories with a concealed effect.

Data: tests/diagnose_scenarios.py (three drops pooled, 40 frames, 1 mm /
0.05 deg noise, each effect implemented there independently of
dropfilm.effects). One seed per scenario here (the full study, >= 5 seeds per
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
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from diagnose_scenarios import coefficient_errors, key_estimate, make_scenario  # noqa: E402

from dropfilm.diagnose import CHANNELS, diagnose  # noqa: E402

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


@pytest.fixture(scope="module")
def results():
    return {}


def _run(name, seed=0):
    sc = make_scenario(name, seed)
    return sc, diagnose(sc.drops)


@pytest.mark.parametrize("name", ["drag", "interference", "ejection"])
def test_concealed_effect_is_selected_first_with_its_parameter(name):
    sc, dg = _run(name, seed=1)
    d = json.loads(dg.to_json())
    _check_contract(d)
    assert d["selected"] and d["selected"][0] == name, dg.finding
    est = key_estimate(dg, name)
    true = sc.truth[next(iter(sc.truth))]
    assert est == pytest.approx(true, rel=0.20)
    wrong = [c["id"] for c in d["candidates"] if c["significant"] and c["id"] != name]
    assert not wrong
    for c in CHANNELS:
        assert dg.final_rms[c] <= 1.5 * dg.noise[c], (c, dg.final_rms[c], dg.noise[c])
    assert d["mismatches"]                         # the baseline's miss was located
    cl0, cm0 = coefficient_errors(dg.baseline_coefficients, sc)
    cl1, cm1 = coefficient_errors(dg.final_coefficients, sc)
    assert cl1 < cl0 and cm1 < cm0
    assert name in dg.finding and "delta AICc" in dg.finding


@pytest.mark.parametrize("name", ["frame-rate", "aircraft-motion"])
def test_camera_and_aircraft_selected_or_confounded(name):
    sc, dg = _run(name, seed=2)
    d = json.loads(dg.to_json())
    _check_contract(d)
    wrong = [s for s in d["selected"] if s != name]
    assert not wrong, dg.finding
    if name in d["selected"]:
        assert key_estimate(dg, name) == pytest.approx(sc.truth[next(iter(sc.truth))], rel=0.20)
    else:
        groups = [c["ids"] for c in d["confounded"] if c["ids"][0] == name]
        assert groups, dg.finding
        assert len(groups[0]) >= 2 and "would separate" in json.dumps(d["confounded"]) or "would" in d["confounded"][0]["text"]


def test_clean_data_selects_nothing():
    sc, dg = _run("clean", seed=3)
    assert dg.selected == () and not dg.confounded, dg.finding
    assert not any(c.significant for c in dg.candidates)
    assert math.isfinite(dg.baseline_aicc)
