"""A fit that stops at its evaluation cap is not a result (issue 28): the minimisation is continued from
where it stopped and ends where an uncapped one does; one still stopped by the cap says so plainly."""

from __future__ import annotations

import logging

import numpy as np

import dropfilm.identify.output as out_mod
from dropfilm.identify.known_truth import make_drops


def test_a_capped_minimisation_is_continued_to_the_same_minimum(monkeypatch, caplog):
    td = make_drops(seed=3, sigma_position_m=1e-3, sigma_angle_deg=0.05)
    ref = out_mod.output_error(td.drops, quiet=True)
    assert ref.info["success"] and ref.info["continued"] == 0
    # a cap of 8 evaluations: the first pass (about 15 from these starts) stops at it and is continued
    monkeypatch.setattr(out_mod, "MAX_EVALUATIONS", 8)
    capped = out_mod.output_error(td.drops, quiet=True)
    assert capped.info["success"] and capped.info["continued"] >= 1
    # the same minimum: within 1 % of a standard error in every coefficient (ftol's stopping rule
    # leaves about 0.02 standard deviations along any direction: see output.FTOL)
    np.testing.assert_array_less(np.abs(capped.estimate[:13] - ref.estimate[:13]), 0.01 * ref.std[:13])
    # without continuations, a cap of 4 leaves the fit where it stopped: said plainly, even for a quiet fit
    monkeypatch.setattr(out_mod, "MAX_EVALUATIONS", 4)
    monkeypatch.setattr(out_mod, "MAX_CONTINUATIONS", 0)
    with caplog.at_level(logging.WARNING, logger="dropfilm.identify.output"):
        stopped = out_mod.output_error(td.drops, quiet=True)
    assert not stopped.info["success"]
    said = [m for m in caplog.messages if "did not converge" in m]
    assert len(said) == 1 and "after 4 evaluations" in said[0] and "should not be used" in said[0]
