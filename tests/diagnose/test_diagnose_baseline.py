"""The diagnosis's baseline is an output-error fit, whatever identification it is handed."""

from __future__ import annotations

from pathlib import Path

from dropfilm.diagnose import diagnose
from dropfilm.identify import equation_error, load_drops, output_error

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "diagnose-drag-s4" / "trajectory.csv"


def test_an_equation_error_baseline_is_refitted_by_output_error():
    """`dropfilm run --method equation-error` hands the diagnosis an equation-error fit. Its candidates
    are output-error refits compared with the baseline's re-simulation, so the baseline must be the
    output-error minimum: the diagnosis fits its own, once."""
    drops = load_drops([FIXTURE])
    ee = equation_error(drops)
    assert ee.method == "equation-error"
    calls = []

    def fit(d, effects=(), start=None):
        calls.append(tuple(effects))
        return output_error(d, effects=effects, start=start, quiet=True)

    dg = diagnose(drops, candidates=[], fit=fit, baseline=ee)
    assert calls == [()]
    assert dg.baseline_fit.method == "output-error"
    # and an output-error baseline handed in is used as it is
    calls.clear()
    dg2 = diagnose(drops, candidates=[], fit=fit, baseline=dg.baseline_fit)
    assert calls == [] and dg2.baseline_fit is dg.baseline_fit
