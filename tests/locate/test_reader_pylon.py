"""The tail point across the axis while the store still hangs under the pylon (the fixtures).

In the first frames of the bundled fixtures the store is just below the pylon, whose outline
lies in the columns of the store's top edge. A limb shape (far-side slope and curvature of the
edge fits, one per edge) estimated from one such frame's columns was misled by the pylon and
moved the top edge by +0.2-0.3 px, the tail point across the axis by +0.1-0.15 px (2-3 mm at
18 mm/px), a slow error (it fades as the store leaves the pylon) that a downstream diagnosis
took for physics. The reader now refits every frame's edges with the film's limb shape
(FilmReader.finish; :func:`dropfilm.locate.store.film_edge_shape`, :func:`refit_edges`).

Measured, the mean across-axis tail error of frames 1-6 less that of the clear frames (9 on),
against the clear frames' frame-to-frame scatter (px):

    fixture   old     film shape   + phase bias, bottom edge over the cylinder   clear-frame std (now)
    clean-a   0.108   0.031        -0.010                                        0.005
    clean-b   0.147   0.009        -0.016                                        0.004
    clean-c   0.091   0.011        -0.010                                        0.004

(The pixel-phase correction brought the clear frames' scatter down 2-4x, which tightened the
tolerance below to its floor; the pylon frames' offset was 0.022 px on clean-a with the phase
correction alone, and fell within it once the bottom edge was fitted over the whole cylinder and
the top edge's columns next to the pylon were left out: dropfilm.locate.store._axis_from_edges.)

Tolerance: the pylon frames' mean offset from the clear frames within 3 of the clear frames'
per-frame standard deviations (a single frame's precision; a mean of six frames within it
leaves nothing a diagnosis could see beyond the film's own scatter), with a floor of 0.02 px
(0.36 mm at 18 mm/px) for a film whose clear frames scatter less than that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dropfilm.extract import extract_film

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
PYLON_FRAMES = range(1, 7)       # the store still under the pylon
CLEAR_FROM = 9                   # the store clear of the pylon
K_SIGMA = 3.0
FLOOR_PX = 0.02


def _across_errors(film: str, tmp_path: Path):
    out = tmp_path / f"{film}.csv"
    extract_film(FIXTURES / film, out)
    got = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    truth = np.genfromtxt(FIXTURES / film / "truth.csv", delimiter=",", names=True)
    idx = [list(truth["frame"]).index(f) for f in got["frame"]]
    T = {k: truth[k][idx] for k in truth.dtype.names}
    phi = np.radians(T["aircraft_axis_deg"] + T["axis_deg"])          # flying right: image angle
    du, dv = got["tail_u_px"] - T["tail_u_px"], got["tail_v_px"] - T["tail_v_px"]
    return got["frame"], got["usable"] == 1, -np.sin(phi) * du + np.cos(phi) * dv


@pytest.mark.parametrize("film", ["clean-a", "clean-b", "clean-c"])
def test_tail_across_axis_under_pylon(film, tmp_path):
    frames, usable, across = _across_errors(film, tmp_path)
    pylon = np.isin(frames, list(PYLON_FRAMES)) & usable
    clear = (frames >= CLEAR_FROM) & usable
    assert np.count_nonzero(pylon) == len(PYLON_FRAMES)
    assert np.count_nonzero(clear) >= 15
    scatter = float(np.std(across[clear], ddof=1))
    offset = float(np.mean(across[pylon]) - np.mean(across[clear]))
    tol = max(K_SIGMA * scatter, FLOOR_PX)
    assert abs(offset) < tol, (film, offset, scatter, across[pylon])
