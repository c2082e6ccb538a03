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
