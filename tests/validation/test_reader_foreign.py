"""The reader on film it was not tuned on: fixtures/foreign-1 (another renderer: a light metal tank
with a dorsal fin and a dark band, a saffron/white/green roundel on a grey fuselage, cumulus), and
the faults found on such film: an outer ring of the fuselage's luma, a wrong size prior."""

from __future__ import annotations

import csv
import dataclasses
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dropfilm.config import load_config
from dropfilm.frames import list_frames, to_gray
from dropfilm.locate import roundel as roundel_mod
from dropfilm.locate.track import FilmReader

FIX = Path(__file__).resolve().parents[2] / "fixtures"
FOREIGN = FIX / "foreign-1"


def _truth(film: Path) -> dict[int, dict[str, float]]:
    with open(film / "truth.csv", newline="") as f:
        return {int(r["frame"]): {k: float(v) for k, v in r.items()} for r in csv.DictReader(f)}


def _read(film: Path, cfg=None):
    """Every frame of a film through one FilmReader and its film-level refit, as extract does."""
    cfg = cfg or load_config(film / "film.toml")
    reader = FilmReader(cfg)
    out = []
    for fr in list_frames(film):
        image = cv2.imread(str(fr.path), cv2.IMREAD_UNCHANGED)
        out.append(reader.measure(fr.frame, to_gray(image), fr.path.name,
                                  image if image.ndim == 3 else None).measurement)
    return reader, reader.finish(out)


def _errors(film: Path, rows):
    truth = _truth(film)
    usable = [m for m in rows if not m.reason]
    tail = np.array([np.hypot(m.tail_u_px - truth[m.frame]["tail_u_px"], m.tail_v_px - truth[m.frame]["tail_v_px"])
                     for m in usable])
    axis = np.array([m.axis_deg - truth[m.frame]["axis_deg"] for m in usable])
    return usable, tail, axis


@pytest.fixture(scope="module")
def foreign():
    return _read(FOREIGN)


def test_foreign_film_every_frame_usable_axis_within_target(foreign):
    _, rows = foreign
    usable, tail, axis = _errors(FOREIGN, rows)
    assert len(usable) == len(rows) == 12, [m.reason for m in rows]
    assert np.max(tail) < 1.0                      # no false detection
    assert np.sqrt(np.mean(axis ** 2)) < 0.04      # issue target: 0.04 deg RMS


@pytest.mark.xfail(reason="tail 0.27 px RMS on foreign-1 (target 0.2): the pointed tail cap is read "
                          "0.1-0.4 px aft, length 0.85 px long", strict=True)
def test_foreign_film_tail_within_target(foreign):
    _, rows = foreign
    _, tail, _ = _errors(FOREIGN, rows)
    assert np.sqrt(np.mean(tail ** 2)) < 0.2


def test_outer_ring_of_the_fuselage_luma_is_read_in_colour():
    """The saffron outer ring has a tenth of the white ring's luma step against the grey fuselage: read in
    luma alone the diameter was the white ring's (64 px). The truth's outer diameter: the roundel is 0.6 m
    and the store 3.0 m in one plane, so 0.2 of the store's apparent length."""
    image = cv2.imread(str(FOREIGN / "frame_0001.jpg"))
    fit, fractions = roundel_mod.locate_roundel(to_gray(image), colour=image)
    truth = _truth(FOREIGN)[1]
    assert fit.diameter == pytest.approx(0.2 * truth["length_px"], abs=0.3)
    assert len(fractions) == 3
    assert np.hypot(fit.u - truth["roundel_u_px"], fit.v - truth["roundel_v_px"]) < 0.1


@pytest.mark.parametrize("diameter_m, says", [(0.9, "is the roundel's outer ring read?"), (0.45, "")])
def test_wrong_size_prior_is_not_exclusive(tmp_path, diameter_m, says):
    """roundel_diameter_m = 0.9 where the roundel is 0.6 m: the store expected two thirds of its size. The
    narrow search finds nothing there, the whole frame is searched, and the disagreement is said.
    roundel_diameter_m = 0.45: the store expected 4/3 of its size, and so shorter than the roundel implies,
    as a part of a store would be: a size prior that ranks such bodies low takes a longer false one (a
    211 px fit, pylon and store, for the 168 px store). The store is kept and the disagreement said."""
    film = tmp_path / "film"
    shutil.copytree(FIX / "clean-a", film)
    cfg = load_config(film / "film.toml")
    cfg = dataclasses.replace(cfg, film=dataclasses.replace(cfg.film, roundel_diameter_m=diameter_m))
    reader, rows = _read(film, cfg)
    usable, tail, _ = _errors(film, rows)
    assert len(usable) == len(rows)
    assert np.sqrt(np.mean(tail ** 2)) < 0.1
    assert reader.prior_disagreement is not None
    assert f"roundel_diameter_m = {diameter_m:g}" in reader.prior_disagreement
    assert says in reader.prior_disagreement


def test_hint_measures_the_store_it_points_at():
    """A person's hint on the first frame (tail and nose clicked to a few px, the roundel's centre): the
    store is fitted from it, not searched for, and every frame is measured as without it."""
    from dropfilm.config import Hint
    truth = _truth(FOREIGN)[1]
    cfg = load_config(FOREIGN / "film.toml")
    rng = np.random.default_rng(7)
    click = lambda u, v: (u + float(rng.normal(0, 2.0)), v + float(rng.normal(0, 2.0)))  # noqa: E731
    phi = np.radians(truth["axis_deg"])
    nose = (truth["tail_u_px"] + truth["length_px"] * np.cos(phi), truth["tail_v_px"] + truth["length_px"] * np.sin(phi))
    hint = Hint(frame=1, tail_px=click(truth["tail_u_px"], truth["tail_v_px"]), nose_px=click(*nose),
                roundel_px=click(truth["roundel_u_px"], truth["roundel_v_px"]))
    reader, rows = _read(FOREIGN, dataclasses.replace(cfg, hint=hint))
    usable, tail, axis = _errors(FOREIGN, rows)
    assert len(usable) == 12
    assert np.max(tail) < 1.0 and np.sqrt(np.mean(axis ** 2)) < 0.04


def test_hint_reads_every_frame_where_the_automatic_search_fails(tmp_path):
    """A film whose film.toml gives a reference area that is not the body's section (0.4 m2 where the body's
    is 0.0707: a finned store's may be its fins'), so that every store the search finds disagrees with
    film.toml's proportions and none is taken. The hint's clicks (to 2 px) start the fit at a ladder of radii
    (the fit most starts converge to is kept) and every frame is then tracked and measured."""
    import synth
    from dropfilm.config import Hint
    film = tmp_path / "film"
    synth.render_film("clean-b", film, seed=3, overrides={"camera": {"width_px": 800, "height_px": 600},
                                                           "frames": 12})
    toml = (film / "film.toml").read_text()
    assert "reference_area_m2 = 0.0707" in toml
    (film / "film.toml").write_text(toml.replace("reference_area_m2 = 0.0707", "reference_area_m2 = 0.4"))
    cfg = load_config(film / "film.toml")
    _, rows = _read(film, cfg)
    assert not [m for m in rows if not m.reason]          # the automatic search finds no store it takes
    truth = _truth(film)[1]
    rng = np.random.default_rng(11)
    click = lambda u, v: (u + float(rng.normal(0, 2.0)), v + float(rng.normal(0, 2.0)))  # noqa: E731
    phi = np.radians(truth["aircraft_axis_deg"] + truth["axis_deg"])
    nose = (truth["tail_u_px"] + truth["length_px"] * np.cos(phi), truth["tail_v_px"] + truth["length_px"] * np.sin(phi))
    hint = Hint(frame=1, tail_px=click(truth["tail_u_px"], truth["tail_v_px"]), nose_px=click(*nose))
    _, rows = _read(film, dataclasses.replace(cfg, hint=hint))
    usable, tail, axis = _errors(film, rows)
    assert len(usable) == 12
    # (synth's clean film at 800 x 600: the tail to ~0.05 px RMS, the axis to ~0.01 deg)
    assert np.max(tail) < 0.2 and np.sqrt(np.mean(tail ** 2)) < 0.1 and np.sqrt(np.mean(axis ** 2)) < 0.04


@pytest.mark.parametrize("rings, agrees", [((0.6, 0.4, 0.2), True), ((0.6, 0.3), False)])
def test_reader_says_when_the_rings_disagree_with_film_toml(rings, agrees):
    cfg = load_config(FOREIGN / "film.toml")
    cfg = dataclasses.replace(cfg, film=dataclasses.replace(cfg.film, roundel_rings_m=rings))
    reader = FilmReader(cfg)
    image = cv2.imread(str(FOREIGN / "frame_0001.jpg"))
    reader.measure(1, to_gray(image), "frame_0001.jpg", image)
    assert (reader.rings_disagreement == "") is agrees
    if not agrees:
        assert "roundel_rings_m = [0.6, 0.3]" in reader.rings_disagreement


def test_store_lighter_than_the_sky_above_and_darker_below_is_found(tmp_path):
    """A store lit from above (``random`` seed 113: light grey, its upper limb lighter than the dark blue sky
    and its lower limb darker; bands; cruciform fins; flying left): its limbs' edges are of opposite signs,
    which the fit had taken for two different bodies (no-store on every frame). Its tail is an ogive among
    cruciform fins, which the ellipse's rounded vertex overshot by 2.9 px; read as an ogive, 0.3 px."""
    import synth
    import json
    synth.render_film("random", tmp_path / "film", seed=113, overrides={"frames": 3})
    look = json.loads((tmp_path / "film" / "truth.json").read_text())["appearance"]
    assert look["store"]["paint"]["tone"] == "both"
    reader, rows = _read(tmp_path / "film")
    usable, tail, axis = _errors(tmp_path / "film", rows)
    assert len(usable) == 3
    assert reader.opposite_limbs
    assert np.max(tail) < 1.0 and np.sqrt(np.mean(tail ** 2)) < 0.6 and np.sqrt(np.mean(axis ** 2)) < 0.02


@pytest.mark.parametrize("seed", [120])
def test_roundel_of_other_rings_than_the_model_is_found_among_stencils(tmp_path, seed):
    """``random`` seed 120 (an outer ring of the fuselage's shade, stencils): the ring model's best match
    was a letter 820 px away. The search's places, by the model and by one circle, are verified by their
    concentric boundaries."""
    import synth
    synth.render_film("random", tmp_path / "film", seed=seed, overrides={"frames": 2})
    truth = _truth(tmp_path / "film")[1]
    path = next(p for p in (tmp_path / "film").iterdir() if p.name.startswith("frame_"))
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    fit, _ = roundel_mod.locate_roundel(to_gray(image), colour=image if image.ndim == 3 else None)
    assert np.hypot(fit.u - truth["roundel_u_px"], fit.v - truth["roundel_v_px"]) < 0.1


@pytest.mark.parametrize("seed", [210, 226, 228, 231])
def test_roundel_found_in_colour_and_by_its_whole_circles(tmp_path, seed):
    """``random`` films at 1600 x 1200 whose roundel the search missed: an outer ring of the fuselage's
    luma (210: two rings; 228), four rings (226), a dark marking on a dark fuselage outscored by a
    stencil's strong edges (231). The search sees colour edges as well as luma's, proposes the places
    most like the rings in shape whatever their contrast, and counts a boundary only where every quarter
    of the circle sees it (a stencil's lines, a letter's arcs pass for rings in a median)."""
    import synth
    synth.render_film("random", tmp_path / "film", seed=seed,
                      overrides={"frames": 2, "camera": {"width_px": 1600, "height_px": 1200}})
    truth = _truth(tmp_path / "film")[1]
    path = next(p for p in sorted((tmp_path / "film").iterdir()) if p.name.startswith("frame_"))
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    fit, _ = roundel_mod.locate_roundel(to_gray(image), colour=image if image.ndim == 3 else None)
    assert fit, fit
    # (the roundel's target on a heavy film: 0.2 px RMS)
    assert np.hypot(fit.u - truth["roundel_u_px"], fit.v - truth["roundel_v_px"]) < 0.2
