"""End to end (issue 4): rendered clean film of a campaign of three drops, extracted, then identified.

synth's clean-a/b/c (release at 1.8, 2.25, 2.75 deg; blur 0.6 px, grain 1 %, scan noise
0.3 %) at 800 x 600, 40 frames, twelve seeds; extract_film, load_drops (the reader's
per-frame sigmas become relative weights), output_error. The coefficient-function errors
(RMS over the visited (alpha, alpha-dot) of truth.csv of the identified minus the true
C_L, C_M) are compared with the bound the identification reports (the RMS over the same
points of its C_L, C_M standard deviation), pooled over the seeds as in
tests/identify/test_identify.py. A single seed's ratio scatters (few effective degrees of freedom):
the same reader gave a C_M ratio of 1.46 pooled over seeds 0-5 and 1.99 over 0-11, so the
test pools twelve. The issue's target is 1.5x.

Measured (benchmarks/bench_reader_identify.py --seeds 12, the colour films' stores read in
colour, as extract_film does), before the polynomial zoom below: C_L 2.25x the white and 2.18x
the coloured bound, C_M 1.25x and 1.30x. The C_M target is met since the colour projection turns away from the clouds' colour
(dropfilm.locate.colour: the sky band's structure beyond its noise in Fisher's within-class
covariance): clouds drifting past the store's edges had given luma 20-50 mdeg of axis error over
5-10 frames on some films, which no bound computed from the residuals sees; the axis error over
the 36 films went 9.8 -> 8.0 mdeg RMS and C_M's error 0.0041 -> 0.0022. C_L's error went
0.0329 -> 0.0285 but its bound fell with the residuals. The reduction's zoom and length as one
low-order polynomial over the film instead of a local line (dropfilm.reduce.film_polynomial; the
line's 25-frame average of the roundel's diameter noise wandered by ~1.5e-4 of the scale, which
moves a store 300 px from the roundel by 0.05 px, smoothly, like motion) took C_L to 0.0225:
1.84x the white and 1.88x the coloured bound; C_M to 1.02x / 1.07x. Each cap's sky slope pooled
over the neighbouring frames behind the same sky (dropfilm.locate.store.pool_sky_slopes: a gentle
cloud gradient that one frame's grain hid is then corrected) took C_L to 1.72x / 1.78x, C_M to
0.99x / 1.05x (over 65 seeds C_L 1.74x -> 1.58x). The sky behind each cap as the neighbouring
frames saw it (dropfilm.locate.background: the cloud's structure within the cap fit's window taken
out) took C_L to 1.62x / 1.71x here, C_M to 1.13x / 1.22x (over 65 seeds C_L 1.58x -> 1.48x / 1.48x,
C_M 1.21x -> 1.26x): over these twelve C_L stays above its target. The c.g.'s z and theta errors from
the reader's own error model (reduce.cg_covariance: the tail's along- and across-axis errors apart,
the across part tied to the axis angle) as the frames' weights took C_L to 1.48x / 1.55x here (its
error 0.0195 -> 0.0203; over 65 seeds 1.38x / 1.36x, the error +5 %, the bound +12 %) and C_M to
1.08x / 1.16x. Before it, what was left of C_L was in z:
with the other channels' errors replaced by white noise of their own size, z's own error alone
gives C_L 1.64x (1.31x under the clear sky; x's alone 1.01x, theta's 1.26x); three seeds (5, 6,
11) carry most of it. The coloured bound itself was found biased low: on white
errors it gave 0.87x the white bound in the coefficient functions, because the residuals of a fit
lack the part the fit absorbed (identify.output._coloured_covariance now puts the hat matrix's share
back; tests/identify/test_identify.py). With it C_L is 1.47x the white and 1.36x the coloured bound here, C_M
1.07x / 1.02x: both targets met on these twelve seeds. With the reader's errors replaced by white
noise of its own per-frame sigmas the same identification gives C_L 1.17x / 1.17x, C_M 1.17x /
1.15x (benchmarks/bench_identify_floor.py, 96 draws; 1.35x / 1.32x against the uncalibrated coloured
bound): much of what stands between C_L and the bound is the identification's own, and the reader
adds the rest. Under a clear sky (the same films with cloud cover 0, grain
and all; twelve seeds in the benchmark, the first four here) C_L is 1.25x / 1.24x and C_M 1.12x /
1.08x: the clouds add about a quarter of a bound to C_L's ratio, and the rest is there without them.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
import pytest

import synth  # noqa: F401
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_reader_identify import campaign, pooled  # noqa: E402

from dropfilm.workers import init_film_worker  # noqa: E402

SEEDS = tuple(range(12))


def _campaigns(tmp_path_factory, prefix: str, seeds=SEEDS, **kw) -> list[dict]:
    """campaign() for every seed, the seeds spread over the machine's cores (each campaign is
    independent and deterministic: the results are those of one process, in the seeds' order)."""
    dirs = [tmp_path_factory.mktemp(f"{prefix}{s}") for s in seeds]
    run = partial(campaign, width=800, height=600, frames=40, **kw)
    workers = min(os.cpu_count() or 1, 2)
    if workers < 2:
        return [run(d, s) for d, s in zip(dirs, seeds)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_film_worker) as ex:
        return list(ex.map(run, dirs, seeds))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return _campaigns(tmp_path_factory, "campaign")


def test_every_frame_read_and_identification_converges(runs):
    for r in runs:
        assert r["success"]
        for x in r["reader"]:
            assert x["n_usable"] == x["n_frames"] == 40, (r["seed"], x)
            assert x["tail_rms"] < 0.15 and x["axis_rms"] < 0.03, (r["seed"], x)


def test_measured_levels(runs):
    p = pooled(runs)
    assert p["cl_coloured"] <= 2.1 and p["cl_white"] <= 2.1, p        # measured 1.36 / 1.47 (12 seeds)
    # the bounds are not vacuous: well below the coefficients' spread over the visited points
    for r in runs:
        assert r["cl_white"] < 0.5 * r["spread"]["cl"], r
        assert r["cm_white"] < 0.1 * r["spread"]["cm"], r


def test_reported_z_theta_correlation(runs):
    """The reader's c.g. z and axis angle share the store axis's error (the long edges' line pivots
    about its centroid, 0.1 store lengths aft of the c.g.): the correlation it reports
    (trajectory.csv's corr_z_theta, reduce.cg_covariance) against the films' measured one.
    Measured on these 36 films: reported 0.52, measured 0.54 (medians; the films' measured values
    have an interquartile range of 0.45-0.60; over 195 films of 65 seeds 0.52 and 0.51)."""
    films = [x for r in runs for x in r["reader"]]
    measured = [np.corrcoef(x["z_err"], x["theta_err"])[0, 1] for x in films]
    reported = [x["corr_z_theta"] for x in films]
    assert np.median(measured) > 0.3                       # the independent-channel model is wrong
    assert abs(np.median(measured) - np.median(reported)) < 0.1, (np.median(measured), np.median(reported))


def test_cl_within_1p5_bound(runs):
    """Measured 1.47x the white and 1.36x the coloured bound (before the coloured bound's calibration,
    1.53x the coloured one). The white figure is near the line: over 65 seeds it was 1.38x."""
    p = pooled(runs)
    assert p["cl_white"] <= 1.5 and p["cl_coloured"] <= 1.5, p


def test_cm_within_1p5_bound(runs):
    p = pooled(runs)                                                   # measured 1.07 / 1.02
    assert p["cm_white"] <= 1.5 and p["cm_coloured"] <= 1.5, p


# The clear-sky comparison is a study of where the error comes from, not a target: its twelve seeds
# are benchmarks/bench_reader_identify.py --seeds 12 --store-colour auto --cloud-cover 0 --correlated;
# here the first four, the same films as the cloudy campaigns' first four under a clear sky.
CLEAR_SEEDS = SEEDS[:4]


@pytest.fixture(scope="module")
def clear_runs(tmp_path_factory):
    return _campaigns(tmp_path_factory, "clear", seeds=CLEAR_SEEDS, cloud_cover=0.0, correlated="both")


def test_clear_sky_levels(clear_runs):
    """The first four campaigns under a clear sky (cloud cover 0; the renderer draws the cloud field
    either way, so the store, the aircraft, the blur and the grain are the same film for film).
    Measured here: C_L 1.29x the white and 1.28x the coloured bound, C_M 0.92x / 0.91x (twelve seeds,
    the benchmark: C_L 1.25x / 1.24x, error 0.0161 against the cloudy films' 0.0202; C_M 1.12x /
    1.08x; with the coloured bound before its calibration, the three disjoint groups of four seeds
    gave C_L 1.14-1.32x / 1.25-1.56x). That the
    clouds add error is the twelve seeds' finding: over these four the cloudy films happen to give
    the smaller C_L error (0.0143 against 0.0160), as four seeds' scatter allows."""
    p = pooled(clear_runs)
    for r in clear_runs:
        assert r["success"]
        assert all(x["n_usable"] == x["n_frames"] == 40 for x in r["reader"]), r["reader"]
    assert p["cl_white"] <= 1.7 and p["cl_coloured"] <= 1.7, p
    assert p["cm_white"] <= 1.5 and p["cm_coloured"] <= 1.5, p


def test_clear_sky_correlated_fit(clear_runs):
    """Under a clear sky the reader's errors are what its model says (reduce.cg_covariance), and the
    fit that weighs them with their correlations (identify --correlated-errors) is the efficient one:
    measured here C_L error 0.0106 against the default fit's 0.0160 on the same films (0.66x), C_L
    0.93x / 0.90x its bound, C_M 0.73x / 0.67x (error 0.00125 against 0.00137); over the twelve seeds
    of the benchmark C_L 0.0118 against 0.0161, 1.02x / 0.98x, C_M 0.89x / 0.79x (the groups of four:
    C_L error 0.66-0.88x the default fit's). Under the clouds it is not (C_L
    1.47x / 1.49x here, 1.63x / 1.59x over 65 seeds; docs/decisions/measurement-log.md): what the clouds behind the long edges
    add is outside that model."""
    p = pooled(clear_runs)
    c = pooled([r["correlated"] for r in clear_runs])
    assert c["cl_err"] < 0.85 * p["cl_err"], (c, p)
    assert c["cm_err"] < p["cm_err"], (c, p)
    assert c["cl_white"] <= 1.5 and c["cl_coloured"] <= 1.5, c
    assert c["cm_white"] <= 1.5 and c["cm_coloured"] <= 1.5, c
