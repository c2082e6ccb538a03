"""The reader on the bundled 640 x 480 films (fixtures/clean-a, -b, -c) against their truth.

At release the store still touches the pylon, whose join hides the top silhouette edge
over about half the store: the widths measured there form a second cluster (~10 px
against the cylinder's 16.8 px), and the median of all widths used to land between the
two, so that the first frames lost the store (``no-store``) or fitted the top edge on
the pylon's shading. And the store's radius is only 8.4 px here: its lit limb's shading
curves within the few body-side pixels of the edge fit, which a straight ramp fitted
with a bias of up to 0.3 px on the top edge. The fixtures have no grain and no scan
noise, so what is left is deterministic model error; the bounds below are the measured
levels (tail RMS 0.08-0.09 px, worst of frames 1-7 0.19 px; before: 0.13-0.15 and
0.26-0.35 px, and three frames lost) with about 20 % margin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf

from dropfilm.extract import extract_film
from dropfilm.locate.edges import fit_edges_shared_shape, fit_erf_edges
from dropfilm.locate.store import cylinder_width

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"


@pytest.mark.parametrize("name", ["clean-a", "clean-b", "clean-c"])
def test_fixture_release_frames_measured_and_tail_accurate(tmp_path, name):
    t = extract_film(FIXTURES / name, tmp_path / "t.csv").trajectory
    T = np.genfromtxt(FIXTURES / name / "truth.csv", delimiter=",", names=True)
    assert list(t.frame) == list(T["frame"].astype(int))
    # every frame up to 28 is measured, the release frames (store on the pylon) included
    first = t.frame <= 28
    assert np.all(t.usable[first]), [(f, r) for f, r, u in zip(t.frame, t.reason, t.usable) if not u]
    u = t.usable
    err = np.hypot(t.tail_u_px - T["tail_u_px"], t.tail_v_px - T["tail_v_px"])
    assert float(np.sqrt(np.mean(err[u] ** 2))) < 0.11
    assert float(np.max(err[u & (t.frame <= 7)])) < 0.23
    assert float(np.sqrt(np.mean((t.axis_deg - T["axis_deg"])[u] ** 2))) < 0.025
    assert float(np.sqrt(np.mean((t.length_px - T["length_px"])[u] ** 2))) < 0.1


def test_cylinder_width_prefers_the_cluster_at_the_expected_width():
    rng = np.random.default_rng(7)
    cyl = 16.85 + rng.normal(0, 0.05, 50)          # both edges on the cylinder
    pylon = 10.1 + rng.normal(0, 0.05, 56)         # top edge on a shading step under the pylon
    caps = rng.uniform(4.0, 16.0, 30)              # the caps narrow
    w = rng.permutation(np.concatenate([cyl, pylon, caps]))
    # the median of all widths (the old rule) misses the cylinder ...
    assert abs(np.median(w) - 16.85) > 0.35
    # ... the cluster nearest the expected width is the cylinder's, even when smaller
    assert abs(cylinder_width(w, 0.35, 16.84) - 16.85) < 0.05
    # with a prior 10 % off the cylinder is still found; without clusters: the median
    assert abs(cylinder_width(w, 0.35, 16.84 * 1.1) - 16.85) < 0.05
    sparse = rng.uniform(5, 15, 10)
    assert cylinder_width(sparse, 0.35, 16.8) == pytest.approx(np.median(sparse))


def _parabolic_edges(rng, x0, s, d, q, noise):
    """Profiles of a blurred step onto a parabolic far side, sampled at integer x (exact model)."""
    x = np.arange(10, dtype=float)
    y = x[None, :] - x0[:, None]
    z = y / s
    Phi = 0.5 * (1 + erf(z / np.sqrt(2)))
    phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
    a, c = 0.56, -0.19
    prof = a + c * Phi + d * (y * Phi + s * phi) + q * 0.5 * ((y * y + s * s) * Phi + y * s * phi)
    return prof + rng.normal(0, noise, prof.shape), x


def test_shared_far_side_shape_removes_the_curved_limb_bias():
    # a limb that rises 0.05 per px and curves by -0.02 per px^2 inside a 0.67 px blur (the
    # fixtures' top edge): the straight ramp (slope from each profile, then their median) is
    # biased; the pair estimated jointly over 150 profiles of spread subpixel phase is not.
    rng = np.random.default_rng(3)
    E = 150
    x0 = 5.0 + np.linspace(0, 1, E) + rng.uniform(-0.05, 0.05, E)
    prof, x = _parabolic_edges(rng, x0, 0.67, 0.06, -0.02, 0.002)
    groups, usable = np.zeros(E), np.ones(E, bool)
    free = fit_erf_edges(prof, x, ramp=True)
    straight = fit_erf_edges(prof, x, ramp=np.full(E, np.median(free.ramp)))
    shared = fit_edges_shared_shape(prof, x, groups, ramp0=np.full(E, np.median(free.ramp)), usable=usable)
    bias_straight = abs(np.mean(straight.x0 - x0))
    bias_shared = abs(np.mean(shared.x0 - x0))
    # the edge noise is ~0.01 px per profile (0.002 / 0.19 contrast): the mean of 150 to ~0.001
    assert bias_straight > 0.03
    assert bias_shared < 0.005
    assert shared.curve is not None and abs(shared.curve[0] - (-0.02)) < 0.004
    assert abs(shared.ramp[0] - 0.06) < 0.01
