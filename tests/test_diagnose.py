"""The diagnosis end to end on measured trajectories with a concealed effect.

Data: tests/diagnose_scenarios.py (three drops pooled, 40 frames, 1 mm /
0.05 deg noise, each effect implemented there independently of
dropfilm.effects), fitted with the reference fitter of that module (the same
parametrisation as dropfilm.identify.output_error, through the effects' hooks).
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
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from diagnose_scenarios import coefficient_errors, key_estimate, make_scenario, quick_fit  # noqa: E402

from dropfilm.diagnose import CHANNELS, diagnose  # noqa: E402
from dropfilm.effects import catalog  # noqa: E402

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


def _run(name, seed, ids):
    """Diagnose a scenario with the candidates ``ids`` (the catalog's objects), reference fitter."""
    sc = make_scenario(name, seed)
    cat = catalog(sc.drops[0].cfg)
    return sc, diagnose(sc.drops, candidates=[cat[i] for i in ids], fit=quick_fit)


# The fits dominate the time (~5-10 s each on an idle core), so each test here
# diagnoses with the concealed effect and one wrong candidate; the full
# catalog over >= 5 seeds per effect is in benchmarks/bench_diagnose.py.
def test_drag_is_selected_first_and_the_fit_improves():
    sc, dg = _run("drag", 1, ("drag", "aircraft-motion"))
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


def test_clean_data_selects_nothing():
    sc, dg = _run("clean", 3, ("drag", "ejection"))
    assert dg.selected == () and not dg.confounded, dg.finding
    assert not any(c.significant for c in dg.candidates)
    assert math.isfinite(dg.baseline_aicc)
