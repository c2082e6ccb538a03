"""The global stage fits the warm and the projected start both, whichever starts better.

Data: fixtures/diagnose-drag-s1, the product reader's trajectory (at 9af086e) of
`dropfilm synth D --scenario drag --seed 1 --size 800x600 --frames 36` (one drop,
C_D0 = 0.3 concealed). The baseline bends its coefficients to mimic the missing axial
force (C_L0 = 3.5, truth 0.044). The located residual projected on drag's
sensitivities starts at C_D0 0.299 but, its one Gauss-Newton step moving every
coefficient at once, at a larger weighted sum of squares than the warm start (the
baseline with C_D0 at its guess, 0.1). The warm fit stops at C_D0 0.13, -2 ln L 3.9
below the baseline: within NESTED_TOLERANCE of it, so the retry from the other starts
never ran, and the whole diagnosis (`dropfilm run`) missed drag in round 1 and selected
the ejector instead. Fitted from the projected start too, the refit ends at 0.299.

Tolerance: C_D0 within 20 % (the issue's target; its Cramer-Rao error on this drop is
under 1e-3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dropfilm.diagnose import _projection_start, noise_floor
from dropfilm.diagnose.starts import _default_fit, _fit_from_starts
from dropfilm.effects import catalog
from dropfilm.identify import load_drops, output_error

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "diagnose-drag-s1" / "trajectory.csv"
TRUE_CD0 = 0.3


def test_the_drag_refit_finds_the_drag_when_the_projected_start_starts_worse():
    drops = load_drops([FIXTURE])
    noise = noise_floor(drops)
    base = output_error(drops, quiet=True)
    assert base.coefficients["CL0"] > 1.0          # the baseline has bent to mimic the drag
    drag = catalog(drops[0].cfg)["drag"]
    start, better = _projection_start(drops, base, [], drag, noise)
    assert start["drag.CD0"] == pytest.approx(TRUE_CD0, rel=0.2)
    assert not better                              # the case: by where it starts, the warm start looks better
    fit, reference, note, excess = _fit_from_starts(drops, _default_fit, [drag], base, drag, noise)
    assert not note
    cd0 = float(np.asarray(fit.estimate)[list(fit.param_names).index("drag.CD0")])
    assert cd0 == pytest.approx(TRUE_CD0, rel=0.2)
    assert excess < -100                           # x fitted to its noise: far below the baseline
