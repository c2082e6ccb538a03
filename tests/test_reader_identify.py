"""End to end (issue 4): rendered clean film of a campaign of three drops, extracted, then identified.

synth's clean-a/b/c (release at 1.8, 2.25, 2.75 deg; blur 0.6 px, grain 1 %, scan noise
0.3 %) at 800 x 600, 40 frames, twelve seeds; extract_film, load_drops (the reader's
per-frame sigmas become relative weights), output_error. The coefficient-function errors
(RMS over the visited (alpha, alpha-dot) of truth.csv of the identified minus the true
C_L, C_M) are compared with the bound the identification reports (the RMS over the same
points of its C_L, C_M standard deviation), pooled over the seeds as in
tests/test_identify.py. A single seed's ratio scatters (few effective degrees of freedom):
the same reader gave a C_M ratio of 1.46 pooled over seeds 0-5 and 1.99 over 0-11, so the
test pools twelve. The issue's target is 1.5x.

Measured (benchmarks/bench_reader_identify.py --seeds 12, the colour films' stores read in
colour where that helps, as extract_film does): C_L 2.19x the white and 1.91x the coloured
bound, C_M 1.99x and 1.87x (luma: C_L 1.97 / 1.67, C_M 1.87 / 1.72). The coefficient errors
themselves fell with this reader (pixel-phase bias, the bottom edge under the pylon, the sky's
gradient behind the edges, the zoom ratio from the film's roundel diameter): on seeds 0-5,
C_L 0.0419 -> 0.0311 and C_M 0.00544 -> 0.00323; but the bounds fell more (the zoom ratio's
frame-to-frame noise, 1.6e-4 of the scale, had been most of the z residual), and what is left
is the reader's bias that varies slowly with the scene behind the store (clouds drifting past
its edges: 20-50 mdeg of axis error over 5-10 frames on some films), which no white or
coloured bound computed from the residuals sees. Both targets are kept as strict xfails, and
the measured levels are asserted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("synth")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_reader_identify import campaign, pooled  # noqa: E402

SEEDS = tuple(range(12))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return [campaign(tmp_path_factory.mktemp(f"campaign{s}"), s, width=800, height=600, frames=40)
            for s in SEEDS]


def test_every_frame_read_and_identification_converges(runs):
    for r in runs:
        assert r["success"]
        for x in r["reader"]:
            assert x["n_usable"] == x["n_frames"] == 40, (r["seed"], x)
            assert x["tail_rms"] < 0.15 and x["axis_rms"] < 0.03, (r["seed"], x)


def test_measured_levels(runs):
    p = pooled(runs)
    assert p["cl_coloured"] <= 2.5 and p["cl_white"] <= 2.5, p        # measured 1.91 / 2.19 (12 seeds)
    assert p["cm_coloured"] <= 2.5 and p["cm_white"] <= 2.5, p        # measured 1.87 / 1.99
    # the bounds are not vacuous: well below the coefficients' spread over the visited points
    for r in runs:
        assert r["cl_white"] < 0.5 * r["spread"]["cl"], r
        assert r["cm_white"] < 0.1 * r["spread"]["cm"], r


@pytest.mark.xfail(strict=True, reason="C_L error 2.19x its white bound pooled over 12 seeds (1.91x the coloured "
                                       "one): the reader's slowly varying bias (clouds behind the edges); "
                                       "benchmarks/bench_reader_identify.py")
def test_cl_within_1p5_bound(runs):
    p = pooled(runs)
    assert p["cl_white"] <= 1.5 and p["cl_coloured"] <= 1.5, p


@pytest.mark.xfail(strict=True, reason="C_M error 1.99x its white bound pooled over 12 seeds (1.87x the coloured "
                                       "one): the reader's slowly varying axis bias (clouds behind the edges); "
                                       "benchmarks/bench_reader_identify.py")
def test_cm_within_1p5_bound(runs):
    p = pooled(runs)
    assert p["cm_white"] <= 1.5 and p["cm_coloured"] <= 1.5, p
