"""The store read in colour (dropfilm.locate.colour): Fisher's projection of the colour frame.

Unit: on a drawn patch (a neutral store band on a blue sky, one multiplicative grain field
for the three channels as film grain is, plus scan noise per channel) the projection keeps
luma's levels, leaves a blurred edge where it is, and measures it more precisely than luma
by about its contrast-to-noise gain. End to end: the same rendered colour film read with and
without its colour frames, and the harsh film (contrast 0.25, JPEG, dust) that luma loses.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dropfilm.frames import iter_frames, list_frames, to_gray
from dropfilm.locate import colour as colour_mod
from dropfilm.locate.edges import fit_erf_edges
from dropfilm.locate.store import StorePose

SKY_BGR = np.array([0.84, 0.66, 0.54])      # a mid blue sky
BODY_BGR = np.array([0.50, 0.48, 0.47])     # a neutral metal store (luma contrast ~0.25)
B = 20.0                                     # store radius, px
V_AXIS = 100.3                               # the band's axis row (subpixel)


def _patch(seed: int, *, grain=0.06, noise=0.01, blur=1.2):
    rng = np.random.default_rng(seed)
    H, W = 200, 400
    v = np.arange(H)[:, None] + 0.5 - 0.5
    # coverage of |v - V_AXIS| < B, antialiased over one pixel
    cov = np.clip(B - np.abs(v - V_AXIS) + 0.5, 0.0, 1.0) * np.ones((1, W))
    img = SKY_BGR[None, None, :] * (1 - cov[..., None]) + BODY_BGR[None, None, :] * cov[..., None]
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    g = 1.0 + grain * rng.standard_normal((H, W)).astype(np.float32)   # one grain field: all channels alike
    img = img * g[..., None] + noise * rng.standard_normal((H, W, 3)).astype(np.float32)
    return np.clip(img, 0, 1).astype(np.float32)        # float BGR in [0, 1] (full scale 1)


def _pose():
    return StorePose(tail_u=20.0, tail_v=V_AXIS, phi_deg=0.0, length=360.0, radius=B, tail_a=30.0, nose_a=30.0)


def _project(img):
    """The patch's projection, its luma and the patch in the projection (as the reader sees it)."""
    p = colour_mod.store_projection(img, _pose(), blur=1.2)
    gray = to_gray(img)
    with colour_mod.projected_in_place(gray.copy(), img, p, (0, 200, 0, 400)) as proj:
        proj = proj.copy()
    return p, gray, proj


def _bottom_edge(gray):
    """The lower edge row in every column (erf fit of the column profiles), and its mean."""
    cols = np.arange(40, 360)
    r0 = int(V_AXIS + B) - 6
    prof = gray[r0:r0 + 12, cols].T.astype(float)
    f = fit_erf_edges(prof, np.arange(12, dtype=float))
    return r0 + f.x0[f.ok]


def test_projection_keeps_luma_levels_and_gains():
    img = np.round(_patch(0) * 255.0).astype(np.uint8)          # as an 8-bit scan decodes
    p = colour_mod.store_projection(img, _pose(), blur=1.2)
    assert p is not None and p.gain > 2.0, p                # grain cancels on the neutral store
    gray = to_gray(img)
    with colour_mod.projected_in_place(gray.copy(), img, p, (0, 200, 0, 400)) as proj:
        proj = proj.copy()
    # levels: the sky's and the body's means are luma's (within the grain's noise of the means)
    sky = (slice(130, 190), slice(40, 360))
    body = (slice(90, 110), slice(40, 360))
    assert abs(proj[sky].mean() - gray[sky].mean()) < 0.01
    assert abs(proj[body].mean() - gray[body].mean()) < 0.01
    # the noise the projection leaves in the sky is smaller than luma's
    assert proj[sky].std() < gray[sky].std()


def test_projection_of_8_and_16_bit_frames_is_the_same():
    img = _patch(2)
    p8 = colour_mod.store_projection(np.round(img * 255.0).astype(np.uint8), _pose(), blur=1.2)
    p16 = colour_mod.store_projection(np.round(img * 65535.0).astype(np.uint16), _pose(), blur=1.2)
    # the same projection on the [0, 1] scale (8-bit quantisation aside)
    assert np.allclose(p8.weights * 255.0, p16.weights * 65535.0, rtol=0.05, atol=0.02)
    assert p8.sky_level == pytest.approx(p16.sky_level, abs=2e-3) and p8.gain == pytest.approx(p16.gain, rel=0.1)


def test_projection_leaves_the_edge_in_place_and_reads_it_better():
    luma_err, col_err = [], []
    for seed in range(6):
        p, gray, proj = _project(_patch(seed))
        # the true lower edge: V_AXIS + B on the pixel-centre grid (row r covers r-0.5 .. r+0.5)
        luma_err.append(_bottom_edge(gray) - (V_AXIS + B))
        col_err.append(_bottom_edge(proj) - (V_AXIS + B))
    le, ce = np.concatenate(luma_err), np.concatenate(col_err)
    # the projected edge is where the edge is: its mean over ~1900 columns within 0.03 px (noiseless:
    # 0.002 px; its standard error here ~0.005 px); luma's per-column fits, at a quarter of the
    # contrast-to-noise, carry a low-SNR bias of ~0.1 px
    assert abs(ce.mean()) < 0.03, ce.mean()
    # per column the colour edge is several times more precise (measured 0.18 against 0.78 px)
    assert np.sqrt(np.mean(ce**2)) < np.sqrt(np.mean(le**2)) / 2.5, (np.std(ce), np.std(le))


def test_grey_frames_and_neutral_scenes_stay_in_luma():
    img = _patch(1)
    assert colour_mod.store_projection(img[..., 0], _pose()) is None          # a grey frame
    # sky and store of one colour (grey on grey): the projection gains nothing over luma
    neutral = np.repeat(to_gray(img)[..., None], 3, axis=2)
    p = colour_mod.store_projection(neutral, _pose(), blur=1.2)
    assert p is None or p.gain < colour_mod.MIN_GAIN


import synth


def _read(film, use_colour: bool):
    from dropfilm.config import load_config
    from dropfilm.locate.track import FilmReader
    from dropfilm.reduce import reduce
    cfg = load_config(film / "film.toml")
    reader = FilmReader(cfg)
    ms = [reader.measure(f.frame, f.image, f.path.name, f.colour if use_colour else None).measurement
          for f in iter_frames(list_frames(film), convert=to_gray, keep_colour=True)]
    return reduce(reader.finish(ms), cfg), reader


def _errors(film, traj):
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(f) for f in traj.frame]
    ok = traj.usable
    tail = np.hypot(traj.tail_u_px - tab["tail_u_px"][idx], traj.tail_v_px - tab["tail_v_px"][idx])[ok]
    length = (traj.length_px - tab["length_px"][idx])[ok]
    return float(np.sqrt(np.mean(tail**2))), float(np.sqrt(np.mean(length**2)))


@pytest.fixture(scope="module")
def left_film(tmp_path_factory):
    film = tmp_path_factory.mktemp("colour") / "film"
    synth.render_film("clean-b", film, seed=5, overrides={
        "frames": 8, "degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0},
        "camera": {"flight_direction": "left", "roll_deg": 3.0, "zoom_rate_per_s": 0.08, "jitter_px": 1.0}})
    return film


def test_colour_film_reads_better_in_colour(left_film):
    film = left_film
    luma, r_luma = _read(film, False)
    col, r_col = _read(film, True)
    assert r_luma.store_in_colour is None and r_col.store_in_colour is True, r_col.colour_gain
    assert luma.usable.all() and col.usable.all()
    (tl, ll), (tc, lc) = _errors(film, luma), _errors(film, col)
    # measured (seed 5, 8 frames): tail 0.13 -> 0.04 px, length 0.2 -> 0.05 px; the targets 0.1 / 0.2
    assert tc < 0.1 and lc < 0.2, (tc, lc)
    assert tc < 0.75 * tl and lc < 0.75 * ll, (tl, tc, ll, lc)


def test_extract_store_colour_option(left_film, tmp_path):
    from dropfilm.cli import main
    from dropfilm.extract import extract_film
    auto = extract_film(left_film, tmp_path / "auto.csv")
    luma = extract_film(left_film, tmp_path / "luma.csv", store_colour="luma")
    assert auto.store_in_colour is True and auto.colour_gain > colour_mod.MIN_GAIN
    assert "store read in colour" in auto.text()
    assert luma.store_in_colour is None and "store read" not in luma.text()
    ref, _ = _read(left_film, False)                       # luma: the same as a reader given no colour
    assert np.array_equal(luma.trajectory.tail_u_px, ref.tail_u_px)
    assert not np.array_equal(auto.trajectory.tail_u_px, ref.tail_u_px)
    with pytest.raises(ValueError):
        extract_film(left_film, tmp_path / "x.csv", store_colour="red")
    assert main(["extract", str(left_film), "-o", str(tmp_path / "cli.csv"), "--store-colour", "luma", "-q"]) == 0
    assert (tmp_path / "cli.csv").read_text() == (tmp_path / "luma.csv").read_text()


def test_small_store_stays_in_luma(tmp_path):
    # the bundled 640 x 480 film: radius 8.4 px, under MIN_RADIUS_PX; colour would gain contrast-to-noise
    # (~2.8x) but move the mid-line (~0.15 px: the highlight inside the edge window), so luma is kept
    from pathlib import Path
    from dropfilm.extract import extract_film
    film = Path(__file__).resolve().parents[2] / "fixtures" / "clean-a"
    s = extract_film(film, tmp_path / "t.csv")
    assert s.store_in_colour is False and s.colour_gain >= colour_mod.MIN_GAIN
    assert "store read in luma" in s.text() and "radius is under" in s.text()     # (and says why)


CLOUD_BGR = np.array([0.95, 0.94, 0.93])    # a white-grey cloud


def _cloudy_patch(seed: int, *, blur=1.2):
    """The patch with clouds behind the store's lower edge: a smooth random cover (scale ~8 px)."""
    rng = np.random.default_rng(seed)
    H, W = 200, 400
    field = cv2.resize(rng.standard_normal((H // 8, W // 8)).astype(np.float32), (W, H),
                       interpolation=cv2.INTER_CUBIC)
    dens = np.clip(0.5 + 0.6 * field, 0.0, 1.0)[..., None]
    sky = SKY_BGR[None, None, :] * (1 - dens) + CLOUD_BGR[None, None, :] * dens
    v = np.arange(H)[:, None] + 0.5 - 0.5
    cov = np.clip(B - np.abs(v - V_AXIS) + 0.5, 0.0, 1.0)[..., None] * np.ones((1, W, 1))
    img = sky * (1 - cov) + BODY_BGR[None, None, :] * cov
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    # scan noise, each channel its own (no common grain, which the noise's covariance alone would
    # already turn away from along with the clouds' brightness)
    img = img + 0.01 * rng.standard_normal((H, W, 3)).astype(np.float32)
    return np.round(np.clip(img, 0, 1) * 255.0).astype(np.uint8)


def test_projection_turns_away_from_the_clouds():
    # white clouds on the blue sky change luma across the edge windows as much as the store's edge
    # does; they differ from the sky in a colour direction of their own, which the projection
    # (noise plus the sky band's structure as its within-class covariance) turns away from: the
    # edge found in the projection is several times closer to the truth than luma's
    luma_err, col_err, gains = [], [], []
    for seed in range(4):
        p, gray, proj = _project(_cloudy_patch(seed))
        truth = V_AXIS + B
        luma_err.append(np.sqrt(np.mean((_bottom_edge(gray) - truth) ** 2)))
        col_err.append(np.sqrt(np.mean((_bottom_edge(proj) - truth) ** 2)))
        gains.append(p.gain)
    assert min(gains) > 3.0, gains                           # over luma, each against noise and clouds
    assert colour_mod.use_colour(p, B)
    assert np.mean(col_err) < 0.35 * np.mean(luma_err), (luma_err, col_err)
