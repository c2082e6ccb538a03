"""The figures: they draw the records' numbers (checked against closed forms), as PNG."""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm import plots
from dropfilm.aero import SEED_TRUTH


def test_clmax_curve_matches_the_seed_numbers():
    """seed-notes: with Eq. 13, C_Lmax = 4.68 at 25.8 deg (alpha-dot 0) and 7.57 at 18.1 deg
    (alpha-dot -4.6 rad/s). The notes round to 0.1 deg and 0.01: tolerances half a unit."""
    a, c = plots.clmax_curve(SEED_TRUTH, [0.0, -4.6])
    np.testing.assert_allclose(a, [25.8, 18.1], atol=0.05)
    np.testing.assert_allclose(c, [4.68, 7.57], atol=0.005)


@pytest.mark.parametrize("kind", ["CL", "CM"])
def test_coefficient_figure_draws_the_model(kind):
    rng = np.random.default_rng(3)
    alpha, adot = rng.uniform(0, 25, 30), rng.uniform(-4, 1, 30)
    fig = plots.coefficient_figure(SEED_TRUTH, kind, alpha, adot)
    f = SEED_TRUTH.cl_of if kind == "CL" else SEED_TRUTH.cm_of
    lines = fig.axes[0].lines[:-1]                     # the last line is the C=0 axis
    levels = plots.alpha_dot_levels(adot)
    assert len(lines) == len(levels) and 0.0 in levels
    for line, lev in zip(lines, levels):
        x, y = line.get_data()
        np.testing.assert_allclose(y, f(x, lev), rtol=1e-12)       # exactly the polynomial
    pts = fig.axes[0].collections[0].get_offsets()
    np.testing.assert_allclose(pts[:, 1], f(alpha, adot), rtol=1e-12)
    png = plots.png_bytes(fig)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_trajectory_figure_residuals_are_simulated_minus_measured():
    t = np.arange(10) / 64.0
    meas = {"x_m": 110 * t + 0.01 * t, "z_m": 4.9 * t**2, "theta_deg": 2 + t}
    sim = {"x_m": 110 * t, "z_m": 4.9 * t**2 + 0.002, "theta_deg": 2 + 1.1 * t}
    fig = plots.trajectory_figure([{"name": "f", "t_s": t, "airspeed_m_s": 110.0, "measured": meas,
                                    "simulated": sim}])
    res_axes = fig.axes[3:6]
    for ax, c in zip(res_axes, plots.CHANNELS):
        np.testing.assert_allclose(ax.lines[0].get_ydata(), sim[c] - meas[c], atol=1e-12)
    # the top row shows x - U t, not the 110 m/s straight line
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), 0.01 * t, atol=1e-12)


def test_contact_sheet_and_atomic_save(tmp_path):
    import cv2
    paths = []
    for i in range(30):
        p = tmp_path / f"overlay_{i:04d}.png"
        cv2.imwrite(str(p), np.full((60, 80, 3), 8 * i, np.uint8))
        paths.append(p)
    (tmp_path / "overlay_0030.png").write_bytes(b"not an image")
    fig = plots.contact_sheet(paths + [tmp_path / "overlay_0030.png"], max_images=12)
    shown = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert len(shown) == 12 and shown[0] == "overlay_0000.png" and shown[-1] == "overlay_0030.png"
    out = plots.save_png(fig, tmp_path / "plots" / "sheet.png")
    assert cv2.imread(str(out)) is not None
    assert not list((tmp_path / "plots").glob("*.part"))


def test_envelope_is_the_hull_of_the_flown_points():
    """A square of flown points: inside and on its edge is flown, beyond a corner is not; points on
    one line fall back to their bounding box."""
    a, q = np.meshgrid(np.linspace(0, 10, 6), np.linspace(-1, 1, 5))
    env = plots.Envelope(a.ravel(), q.ravel())
    assert env.contains([5.0, 0.0, 10.0, 10.01, -0.01], [0.0, -1.0, 1.0, 0.0, 0.5]).tolist() == \
        [True, True, True, False, False]
    diag = plots.Envelope([0, 1, 2], [0, 0.1, 0.2])                 # collinear: the box
    assert diag.contains([1.0, 2.5], [0.05, 0.1]).tolist() == [True, False]
    assert not plots.Envelope([np.nan], [0.0]).contains(0.0, 0.0)


def test_coefficient_figure_greys_what_was_not_flown():
    """Points along a thin band of (alpha, alpha-dot) as a drop flies it (alpha-dot rising with
    alpha): each level's solid line lies inside the band's hull, and the grey dashed extrapolation
    covers the rest of the drawn alpha grid, labelled as such."""
    rng = np.random.default_rng(5)
    alpha = np.sort(rng.uniform(-7, 5, 60))
    adot = 0.14 * alpha + rng.normal(0, 0.05, 60)
    env = plots.Envelope(alpha, adot)
    fig = plots.coefficient_figure(SEED_TRUTH, "CL", alpha, adot)
    ax = fig.axes[0]
    levels = plots.alpha_dot_levels(adot)
    grid = plots._alpha_grid(alpha)
    grey = [c for c in ax.collections if c.get_label() == plots.EXTRAPOLATION_LABEL]
    assert len(grey) == 1
    segs = grey[0].get_segments()
    for line, lev in zip(ax.lines[:len(levels)], levels):
        x, y = line.get_data()
        assert np.all(env.contains(x, lev))                          # solid only where flown
        np.testing.assert_allclose(y, SEED_TRUTH.cl_of(x, lev), rtol=1e-12)
        assert len(x) < len(grid)                                   # a thin band: most of it is not flown
    # every grid point not inside is on a grey segment (the segments also hold their inside neighbours)
    grey_x = np.concatenate([s[:, 0] for s in segs])
    outside = sum(int(np.sum(~env.contains(grid, lev))) for lev in levels)
    assert len(grey_x) >= outside and outside > 0


def test_clmax_shown_only_where_its_maximum_was_flown():
    """With Eq. 13's C_L the maximum lies at 25.8 deg at alpha-dot 0 (test above): an envelope of
    alpha -7..5 deg does not reach it (nothing drawn, the axes say so); one of 0..30 deg over
    alpha-dot -1..1 does, and every point drawn is a maximum inside it, over the flown alpha-dot only."""
    low = plots.Envelope([-7, 5, 5, -7], [-0.8, -0.8, 0.9, 0.9])
    fig = plots.clmax_figure(SEED_TRUTH, envelope=low)
    assert np.all(np.isnan(fig.axes[0].lines[0].get_ydata()))
    assert any("do not determine C_Lmax" in t.get_text() for t in fig.axes[0].texts)
    assert fig.axes[0].get_xlim() == (-0.8, 0.9)
    wide = plots.Envelope([0, 30, 30, 0], [-1, -1, 1, 1])
    fig = plots.clmax_figure(SEED_TRUTH, envelope=wide)
    q, c = fig.axes[0].lines[0].get_data()
    a = fig.axes[1].lines[0].get_ydata()
    shown = np.isfinite(c)
    assert shown.sum() > 100 and q.min() == -1 and q.max() == 1
    np.testing.assert_allclose(c[shown], plots.clmax_curve(SEED_TRUTH, q[shown])[1], rtol=1e-12)
    assert np.all(wide.contains(a[shown], q[shown]))
