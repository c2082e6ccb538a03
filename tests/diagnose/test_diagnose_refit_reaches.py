"""A refit the minimiser accepts reaches every frame integrated alone, as the diagnosis reads it.

Data: fixtures/diagnose-drag-s1 (see tests/diagnose/test_diagnose_refit_starts.py). Round 1
selects drag from the projected start, and the working model it leaves has a stiff pitch
(C_M0 7.9, b1 10.0, b4 -2811 against the baseline's 0.17, 0.13, -0.9) that only just
reaches every frame within the fit's integrator cap (3000 evaluations). Round 2 refits it
with the aircraft's motion, from the model itself with the motion at "absent"
(``_StartFits.from_nested``, which reproduces it exactly). The fit's batch of perturbed models,
integrated together, reached every frame; its solution integrated alone, as the fit reports
it and the diagnosis reads it, gave up at the first frame: the refit counted as ending worse
than the model it nests (excess inf), and on the whole film (benchmarks/bench_diagnose_drag_film.py,
seeds 0 and 1) the aircraft-motion refit was reported as failed. The first pass is now refitted
with each trial integrated alone where that happens (identify.output._refit_alone).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dropfilm.diagnose import _projection_start, noise_floor
from dropfilm.diagnose.selection import NESTED_TOLERANCE, _reaches
from dropfilm.diagnose.starts import _default_fit, _StartFits
from dropfilm.effects import catalog, ordered
from dropfilm.identify import load_drops, output_error

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "diagnose-drag-s1" / "trajectory.csv"


def test_the_refit_from_a_stiff_working_model_reaches_every_frame_and_ends_no_worse():
    drops = load_drops([FIXTURE])
    noise = noise_floor(drops)
    base = output_error(drops, quiet=True)
    cat = catalog(drops[0].cfg, reference_cm=tuple(np.asarray(base.estimate[6:13], float)))
    drag, motion = cat["drag"], cat["aircraft-motion"]
    start, _ = _projection_start(drops, base, [], drag, noise)
    working = output_error(drops, effects=[drag], start=start, quiet=True)
    assert working.coefficients["b4"] < -1000          # the case: a stiff pitch
    assert _reaches(working, drops, noise)
    run = _StartFits(drops, _default_fit, ordered([drag, motion]), working, [drag], motion, noise)
    fit = run.from_nested(working)
    assert fit is not None
    assert _reaches(fit, drops, noise)                 # integrated alone, as reported
    assert run.excess_of(fit, working) <= NESTED_TOLERANCE
