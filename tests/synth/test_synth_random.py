"""synth's random looks (synth.appearance, ``randomize`` and the ``random`` scenario).

The look is drawn from the seed without rendering (:func:`synth.appearance.appearance_for_seed`),
so its spread is checked on many seeds cheaply; the truth's exactness for the new shapes is
checked on single undegraded frames at 1600 x 1200 against the drawing itself: the store's
body of revolution by the coverage mask the renderer returns (fins excluded), the roundel's
outer edge by the difference of the frame with and without its outer ring.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from scipy.optimize import minimize_scalar

import synth
from synth.appearance import BACKGROUNDS, FIN_LAYOUTS, STORE_TONES, TIP_SHAPES, appearance_for_seed, luma
from synth.film import render_frame
from synth.render import _tip_radius

SMALL = {"camera": {"width_px": 640, "height_px": 480}, "frames": 3}
QUIET = {"blur_sigma_px": 0.0, "grain_percent": 0.0, "noise_percent": 0.0, "flicker_percent": 0.0,
         "vignetting": 0.0, "dust_per_frame": 0, "scratches": 0}
# a still camera with the store's axis level at release: the axis is a pixel row's direction in frame 1
LEVEL = {"camera": {"width_px": 1600, "height_px": 1200, "roll_deg": 0.0, "jitter_px": 0.0, "jitter_roll_deg": 0.0,
                    "zoom_rate_per_s": 0.0},
         "frames": 2, "release": {"theta_deg": 0.0}, "degrade": QUIET, "film": {"color": True}}
SEEDS = range(20)                 # development seeds (never the held-out 9000-9100)
MANY = range(200)                 # the looks' consistency, checked on more of them (cheap: no rendering)


def _first_seed(pred, seeds=range(1000)):
    """The first development seed whose look satisfies ``pred`` (deterministic: the looks are)."""
    for s in seeds:
        look = appearance_for_seed(s)
        if pred(look):
            return s, look
    raise AssertionError("no seed with that look")


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_seed_same_bytes_and_the_same_look(tmp_path):
    a = synth.render_film("random", tmp_path / "a", seed=21, overrides=SMALL)
    b = synth.render_film("random", tmp_path / "b", seed=21, overrides=SMALL)
    fa, fb = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert fa == fb and a.files == b.files and len(a.files) == 3
    look = json.loads(fa["truth.json"])["appearance"]
    assert look == appearance_for_seed(21) == appearance_for_seed(21)
    # the look says the format, and the frames are written in it
    ext = look["film"]["format"]
    assert all(name.endswith("." + ext) for name in a.files)


def test_different_seeds_different_looks_and_every_category_shows():
    looks = [appearance_for_seed(s) for s in SEEDS]
    blobs = [json.dumps(lk, sort_keys=True) for lk in looks]
    assert len(set(blobs)) == len(blobs)
    seen: dict[str, set] = {}

    def note(key, value):
        seen.setdefault(key, set()).add(value)
    for lk in looks:
        st, sh, paint, rd, ac = lk["store"], lk["store"]["shape"], lk["store"]["paint"], lk["roundel"], lk["aircraft"]
        note("degradation", lk["degradation"])
        note("terrain", lk["terrain"])
        note("background", lk["background"]["kind"])
        note("flight", lk["flight_direction"])
        note("format", (lk["film"]["format"], lk["film"]["bit_depth"]))
        note("tone", paint["tone"])
        note("finish", paint["finish"])
        note("fins", sh["fins"])
        note("nose", sh["nose"])
        note("tail", sh["tail"])
        note("bands", bool(paint["bands"]))
        note("stripes", bool(paint["stripes"]))
        note("stencils", bool(paint["stencils"]))
        az = paint["light"]["azimuth_deg"]
        note("light", "above" if 45 <= az <= 135 else "below" if -135 <= az <= -45 else "front/back")
        note("rings", len(rd["rings"]))
        note("low_visibility", rd["low_visibility"])
        note("outer_match", rd["outer_match"])
        note("fuselage", ac["tone"])
        note("aircraft_stencils", bool(ac["stencils"]))
        note("other_stores", bool(ac["other_stores"]))
        note("pylon", ac["pylon"]["shape"])
        if sh["fins"] != "none":
            # rooted in the last third of the 3 m store
            assert sh["fin"]["root_le_m"] <= 1.0 + 1e-9
    want = {"degradation": {"mild", "heavy"}, "terrain": {True, False}, "background": set(BACKGROUNDS),
            "flight": {"left", "right"}, "format": {("png", 8), ("jpg", 8), ("tif", 16)},
            "tone": set(STORE_TONES), "finish": {"matt", "metallic"}, "fins": set(FIN_LAYOUTS),
            "nose": set(TIP_SHAPES), "tail": set(TIP_SHAPES), "bands": {True, False}, "stripes": {True, False},
            "stencils": {True, False}, "light": {"above", "below", "front/back"}, "rings": {2, 3, 4},
            "low_visibility": {True, False}, "outer_match": {"none", "luma", "near"},
            "fuselage": {"lighter", "darker"}, "aircraft_stencils": {True}, "other_stores": {True, False},
            "pylon": {"trapezoid", "swept", "rounded"}}
    for key, values in want.items():
        assert values <= seen[key], (key, values - seen[key])


def test_the_look_is_plain_json_and_its_classes_are_consistent():
    for s in MANY:
        lk = appearance_for_seed(s)
        assert json.loads(json.dumps(lk)) == lk
        assert lk["terrain"] == (lk["background"]["kind"] == "terrain")
        heavy = lk["degradation"] == "heavy"
        blur = lk["degrade"]["blur_sigma_px"]
        assert (1.3 <= blur <= 1.8) if heavy else (0.6 <= blur <= 1.0)
        assert (lk["camera"]["jitter_px"] > 0) == heavy
        assert lk["film"]["bit_depth"] == (16 if lk["film"]["format"] == "tif" else 8)
        rings = [r["diameter_m"] for r in lk["roundel"]["rings"]]
        assert rings[0] == 0.6 and all(a > b for a, b in zip(rings, rings[1:])) and 2 <= len(rings) <= 4
        if lk["roundel"]["outer_match"] != "none" or lk["roundel"]["low_visibility"]:
            # "nearly matches": a few per cent of the fuselage's luma (low visibility: up to about 12 %)
            assert abs(lk["roundel"]["outer_luma_contrast"]) < (0.13 if lk["roundel"]["low_visibility"] else 0.1)


def test_truth_json_carries_the_look_and_the_scenario_follows_it(tmp_path):
    tr = synth.render_film("random", tmp_path / "r", seed=33, frames=False)
    doc = json.loads((tmp_path / "r" / "truth.json").read_text())
    look = doc["appearance"]
    assert look == appearance_for_seed(33)
    assert doc["degrade"] == look["degrade"]
    assert tr.config.film.flight_direction == look["flight_direction"]
    assert {k: doc["camera"][k] for k in look["camera"]} == look["camera"]
    # a scenario without randomize writes no look
    synth.render_film("clean-b", tmp_path / "c", seed=33, frames=False)
    assert "appearance" not in json.loads((tmp_path / "c" / "truth.json").read_text())


def test_randomize_changes_the_look_not_the_trajectory(tmp_path):
    plain = synth.render_film("harsh", tmp_path / "p", seed=5, frames=False)
    rand = synth.render_film("harsh", tmp_path / "q", seed=5, frames=False, randomize=True)
    # the physics' columns are the same to the bit (the look's camera moves the pixel columns only)
    for col in ("t_s", "t_true_s", "x_m", "z_m", "theta_deg", "alpha_deg", "alpha_dot_rad_s", "CL", "CD", "CM"):
        np.testing.assert_array_equal(plain.table[col], rand.table[col], err_msg=col)
    assert "appearance" in json.loads((tmp_path / "q" / "truth.json").read_text())
    # an explicit override of a key the look sets wins, and the look says so
    tr = synth.render_film("random", tmp_path / "o", seed=5, frames=False,
                           overrides={"degrade": {"blur_sigma_px": 0.0}})
    doc = json.loads((tmp_path / "o" / "truth.json").read_text())
    assert doc["degrade"]["blur_sigma_px"] == 0.0 and doc["appearance"]["overridden"] == ["degrade.blur_sigma_px"]
    assert tr.n_frames == 40


def _tip_errors(look, flight):
    """The body's tips measured on the renderer's body mask (frame 1, level axis) minus the truth's (px).

    The column sums of the coverage are the body's chord at each column; near each tip they are
    fitted with the tip's known profile (ellipsoid or tangent ogive, its length and radius from
    the look), the tip's column the only unknown, over 3 px to half the tip's length behind it
    (the last 3 px, supersampled at an ogive's point, are left out of the fit).
    """
    look = {**look, "flight_direction": flight}
    masks: dict = {}
    _, tab, _ = render_frame("random", 1, 7, overrides=LEVEL, appearance=look, masks=masks)
    body = masks["body"].astype(float)
    assert masks["fins"].max() > 0.99 or look["store"]["shape"]["fins"] == "none"
    k, sgn = tab["px_per_m"][0], (1.0 if flight == "right" else -1.0)
    tail_u, tail_v, L = tab["tail_u_px"][0], tab["tail_v_px"][0], tab["length_px"][0]
    assert tab["axis_deg"][0] == 0.0 and abs(tab["aircraft_axis_deg"][0] % 180.0) < 1e-9
    chord = body.sum(axis=0)
    u = np.arange(body.shape[1], dtype=float)
    shp = look["store"]["shape"]
    R = 0.5 * shp["diameter_m"]
    out = {}
    for end, tip_truth, Le, kind, ahead in (("nose", tail_u + sgn * L, shp["nose_length_m"], shp["nose"], sgn),
                                            ("tail", tail_u, shp["tail_length_m"], shp["tail"], -sgn)):
        def cost(tip):
            behind = ahead * (tip - u)                              # px behind the tip
            r, _ = _tip_radius(Le - behind / k, Le, R, kind)
            sel = (behind > 3.0) & (behind < 0.5 * Le * k)
            return float(np.sum((chord[sel] - 2.0 * k * r[sel]) ** 2))
        out[end] = minimize_scalar(cost, bracket=(tip_truth - 1.0, tip_truth + 1.0), tol=1e-12).x - tip_truth
    rows = np.arange(body.shape[0], dtype=float)
    mid = slice(int(min(tail_u, tail_u + sgn * L) + 0.4 * L), int(min(tail_u, tail_u + sgn * L) + 0.6 * L))
    out["axis_v"] = float(((body[:, mid] * rows[:, None]).sum(0) / body[:, mid].sum(0)).mean() - tail_v)
    out["length"] = (out["nose"] - out["tail"]) * sgn
    return out


@pytest.mark.parametrize("nose, tail, fins, flight", [
    ("ogive", "ellipsoidal", "dorsal", "right"),
    ("ellipsoidal", "ogive", "cruciform", "left"),
])
def test_the_truths_tips_and_length_are_the_bodys_for_new_shapes(nose, tail, fins, flight):
    """The truth's tail tip, nose tip and length against the drawn body of revolution: 0.1 px."""
    _, look = _first_seed(lambda lk: (lk["store"]["shape"]["nose"], lk["store"]["shape"]["tail"],
                                      lk["store"]["shape"]["fins"]) == (nose, tail, fins)
                          and lk["background"]["kind"] != "terrain")
    err = _tip_errors(look, flight)
    print(nose, tail, fins, flight, {k: round(v, 4) for k, v in err.items()})
    for key in ("nose", "tail", "length", "axis_v"):
        assert abs(err[key]) < 0.1, (key, err[key])


def _circle(u, v):
    """Algebraic circle fit u^2 + v^2 + a u + b v + c = 0: centre (u, v), radius, residuals."""
    A = np.stack([u, v, np.ones_like(u)], -1)
    a, b, c = np.linalg.lstsq(A, -(u**2 + v**2), rcond=None)[0]
    cu, cv = -a / 2, -b / 2
    r = np.sqrt(cu**2 + cv**2 - c)
    return cu, cv, r, np.hypot(u - cu, v - cv) - r


def test_the_roundels_outer_diameter_is_the_truths_for_a_low_contrast_outer_ring():
    """The outer edge measured on the frame's difference with and without the outer ring (there
    the fuselage's paint): a circle fitted to the edge's 50 % crossings along 720 rays gives the
    truth's centre and roundel_diam_px to 0.1 px, though the ring differs from the fuselage by a
    few per cent of luma only. Each ray's crossing is of half its own level just inside the edge;
    rays where a mark under the ring (a panel line, a stencil) changes that level by 20 %, or
    whose crossing is off the circle by 0.3 px, are left out (at most a quarter of them)."""
    seed, look = _first_seed(lambda lk: lk["roundel"]["outer_match"] in ("near", "luma")
                             and abs(lk["roundel"]["outer_luma_contrast"]) < 0.05
                             and (lk["roundel"]["rings"][0]["diameter_m"] - lk["roundel"]["rings"][1]["diameter_m"])
                             * 0.5 * 140.0 > 5.0
                             and lk["background"]["kind"] != "terrain")
    with_ring, tab, _ = render_frame("random", 1, seed, overrides=LEVEL, appearance=look)
    bare = {**look, "roundel": {**look["roundel"], "rings": look["roundel"]["rings"][1:]}}
    without, _, _ = render_frame("random", 1, seed, overrides=LEVEL, appearance=bare)
    fus = look["aircraft"]["fuselage_rgb"]
    assert abs(luma(look["roundel"]["rings"][0]["rgb"]) / luma(fus) - 1.0) < 0.05
    k = tab["px_per_m"][0]
    R_px = 0.5 * look["roundel"]["rings"][0]["diameter_m"] * k
    r_in = 0.5 * look["roundel"]["rings"][1]["diameter_m"] * k
    D = (with_ring - without).astype(float)
    cu, cv = tab["roundel_u_px"][0], tab["roundel_v_px"][0]
    uu, vv = np.meshgrid(np.arange(D.shape[1]), np.arange(D.shape[0]))
    rr = np.hypot(uu - cu, vv - cv)
    direction = np.median(D[(rr > r_in + 1.5) & (rr < R_px - 1.5)], axis=0)
    proj = D @ (direction / np.linalg.norm(direction))
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    radii = np.linspace(R_px - 3.0, R_px + 3.0, 601)
    pu = cu + np.cos(ang)[:, None] * radii[None, :]
    pv = cv + np.sin(ang)[:, None] * radii[None, :]
    prof = map_coordinates(proj, [pv.ravel(), pu.ravel()], order=1).reshape(pu.shape)
    inside = prof[:, radii < R_px - 2.0].mean(axis=1)
    plain = np.abs(inside / np.median(inside) - 1.0) < 0.2       # no mark under the ring just inside the edge
    edge = np.array([np.interp(0.5, (p / lvl)[::-1], radii[::-1]) for p, lvl in zip(prof, inside)])
    eu, ev = cu + np.cos(ang) * edge, cv + np.sin(ang) * edge
    fu, fv, r, res = _circle(eu[plain], ev[plain])
    keep = plain.copy()
    keep[plain] = np.abs(res) < 0.3
    assert keep.mean() > 0.75
    fu, fv, r, _ = _circle(eu[keep], ev[keep])
    print("roundel", seed, look["roundel"]["outer_match"], look["roundel"]["outer_luma_contrast"], keep.mean(),
          round(fu - cu, 4), round(fv - cv, 4), round(2 * r - tab["roundel_diam_px"][0], 4))
    assert abs(fu - cu) < 0.1 and abs(fv - cv) < 0.1
    assert abs(2 * r - tab["roundel_diam_px"][0]) < 0.1
    assert tab["roundel_diam_px"][0] == pytest.approx(look["roundel"]["rings"][0]["diameter_m"] * k)


def test_cli_synth_randomize_and_list(tmp_path, capsys):
    from dropfilm.cli import main
    assert main(["synth", "--list"]) == 0
    assert any(line.startswith("random ") for line in capsys.readouterr().out.splitlines())
    out = tmp_path / "film"
    assert main(["synth", str(out), "--scenario", "clean-a", "--seed", "12", "--randomize", "--size", "320x240",
                 "--frames", "2", "-q"]) == 0
    doc = json.loads((out / "truth.json").read_text())
    assert doc["scenario"] == "clean-a" and doc["appearance"] == appearance_for_seed(12)
    assert len([p for p in out.iterdir() if p.name.startswith("frame_")]) == 2
