"""benchmarks/bench_generalise.py on small development films (never the held-out acceptance seeds).

One clean-b film (seed 3, 640 x 480, 12 frames), rendered, timed, extracted and scored by the
benchmark's per-film function: its figures are computed, in range, and as accurate as the reader
is on synth's own look (a tail RMS of 0.12 px on this film, ~0.04 px at 800 x 600 and 40 frames;
the test asks < 0.5 px, so that a reader or a comparison gone wrong fails it). The comparison is checked on a trajectory with a
planted 2 px tail error, and the JSON the command line writes for the same film on its keys.
A three-drop campaign (seeds 3-5, 20 frames) checks the identification figures are computed, and
a random film's truth (no frames) that its class is read from truth.json's appearance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import bench_generalise as bg  # noqa: E402

import synth  # noqa: E402
from dropfilm.trajectory import read_trajectory_csv  # noqa: E402

FILM = dict(scenario="clean-b", width=640, height=480, frames=12)
SEED = 3


@pytest.fixture(scope="module")
def film(tmp_path_factory):
    """The per-film figures, with the rendered film and its trajectory.csv kept for the tests."""
    folder = tmp_path_factory.mktemp("generalise") / "film"
    return bg.measure_film(SEED, **FILM, workdir=folder, repeats=1), folder


def test_film_figures(film):
    fig, _ = film
    assert 0.0 <= fig["usable_fraction"] <= 1.0
    assert fig["truth_usable"] == fig["frames"] == 12
    assert fig["usable_fraction"] == 1.0 and fig["false_detections"] == 0, fig
    assert fig["class"] == {"degradation": "mild", "terrain": False, "factor": 1.0, "appearance": {}}
    r = fig["rms"]
    assert all(math.isfinite(r[k]) and r[k] >= 0 for k in bg.RMS_KEYS), r
    # the reader on synth's own look: well inside these (measured 0.010 px, 0.12 px, 0.016 deg, 0.12 px)
    assert r["tail_px"] < 0.5 and r["roundel_px"] < 0.3 and r["axis_deg"] < 0.1 and r["length_px"] < 1.0, r
    assert fig["max_tail_px"] < bg.FALSE_TAIL_PX
    assert fig["decode_s"] > 0 and fig["extract_s"] > 0
    assert fig["speed_ratio"] == pytest.approx(fig["extract_s"] / fig["decode_s"])
    assert fig["passed"] == all(fig["checks"].values())
    assert set(fig["checks"]) == {"usable_fraction", "false_detections", *bg.RMS_KEYS}


def test_compare_sees_a_planted_error(film):
    """A 2 px tail error on one usable frame is a false detection and raises the tail RMS by the
    expected amount; a frame no longer called usable lowers the usable fraction."""
    _, folder = film
    truth = synth.read_truth(folder)
    traj = read_trajectory_csv(folder / "trajectory.csv")
    base = bg.compare(traj, truth)
    moved = dataclasses.replace(traj, tail_u_px=traj.tail_u_px.copy())
    moved.tail_u_px[5] += 2.0
    got = bg.compare(moved, truth)
    assert got["false_detections"] == 1 and got["false_frames"] == [int(traj.frame[5])]
    assert got["sum_sq"]["tail_px"] > base["sum_sq"]["tail_px"] + 3.0     # (2 + e)^2 - e^2 with |e| < 0.25
    lost = dataclasses.replace(traj, usable=traj.usable.copy())
    lost.usable[0] = False
    assert bg.compare(lost, truth)["usable_fraction"] == pytest.approx(11 / 12)


def test_a_film_that_raises_is_a_failed_film():
    fig = bg.film_task(SEED, scenario="no-such-scenario", width=640, height=480, frames=12, repeats=1)
    assert not fig["passed"] and "no-such-scenario" in fig["error"]
    pool = bg.pool_films([fig])
    assert pool["passed_films"] == 0 and pool["films"] == 1


def test_film_class():
    assert bg.film_class({})["factor"] == 1.0
    assert bg.film_class({"appearance": {"degradation": "heavy"}})["factor"] == 2.0
    assert bg.film_class({"appearance": {"degradation": "mild", "terrain": True}})["factor"] == 2.0
    assert bg.film_class({}, "heavy") == {"degradation": "heavy", "terrain": False, "factor": 2.0, "appearance": {}}


def test_film_class_of_a_random_film(tmp_path):
    """The class as the random scenario writes it (truth.json's appearance; the truth only, no frames)."""
    if "random" not in synth.list_scenarios():
        pytest.skip("synth has no random scenario")
    bg.render(SEED, tmp_path, scenario="random", width=640, height=480, frames=12, images=False)
    doc = json.loads((tmp_path / "truth.json").read_text())
    c = bg.film_class(doc)
    assert c["degradation"] == doc["appearance"]["degradation"] in ("mild", "heavy")
    assert c["terrain"] is bool(doc["appearance"]["terrain"])
    assert c["factor"] == (2.0 if c["degradation"] == "heavy" or c["terrain"] else 1.0)


def test_acceptance_seeds_held_out():
    """The acceptance seeds run only as the whole set with its fixed settings (checked without running)."""
    def ns(**kw):
        return argparse.Namespace(**{"dev": False, "seeds": None, "scenario": None, "size": None, "frames": None,
                                     "klass": "auto", **kw})
    assert bg.select_seeds(ns()) == (bg.ACCEPTANCE_SEEDS, True)
    assert bg.select_seeds(ns(dev=True)) == (bg.DEV_SEEDS, False)
    for bad in (ns(seeds=[9000]), ns(dev=True, seeds=[100, 9035]), ns(scenario="clean-b"), ns(size=(800, 600)),
                ns(frames=12), ns(klass="heavy")):
        with pytest.raises(ValueError, match="held out"):
            bg.select_seeds(bad)
    assert not set(bg.DEV_SEEDS) & set(bg.ACCEPTANCE_SEEDS) and SEED not in bg.ACCEPTANCE_SEEDS
    camps = bg.campaigns_of(bg.ACCEPTANCE_SEEDS)
    assert len(camps) == bg.ACCEPTANCE_CAMPAIGNS and sorted(s for c in camps for s in c) == list(bg.ACCEPTANCE_SEEDS)


def test_json_written(tmp_path, capsys):
    out = tmp_path / "g.json"
    assert bg.main(["--seeds", str(SEED), "--scenario", FILM["scenario"], "--size", "640x480", "--frames", "12",
                    "--workers", "1", "--repeats", "1", "--json", str(out)]) == 0
    record = json.loads(out.read_text())            # the benchmarks' record (benchmarks/_record.py)
    assert record["benchmark"] == "bench_generalise" and "--json" in record["command"]
    assert {"cpu", "cores", "python", "numpy", "opencv"} <= set(record["machine"])
    assert record["commit"]["hash"] is None or len(record["commit"]["hash"]) == 40
    assert any(f["name"].startswith("usable fraction, pooled") for f in record["figures"])
    doc = record["details"]
    assert {"acceptance", "settings", "targets", "imported_from", "films", "pooled", "passed", "wall_s"} <= set(doc)
    assert doc["acceptance"] is False and doc["settings"]["seeds"] == [SEED]
    (f,) = doc["films"]
    assert {"seed", "class", "usable_fraction", "false_detections", "rms", "speed_ratio", "decode_s",
            "extract_s", "passed"} <= set(f)
    assert set(doc["pooled"]["rms"]) == set(bg.RMS_KEYS)
    assert doc["pooled"]["usable_fraction"] == f["usable_fraction"]
    assert "pooled" in capsys.readouterr().out


def test_campaign_figures():
    run = bg.run_campaign((3, 4, 5), scenario="clean-b", width=640, height=480, frames=20)
    assert run["ok"], run.get("error")
    assert [f["seed"] for f in run["films"]] == [3, 4, 5]
    o, e = run["output_error"], run["equation_error"]
    assert o["success"]
    for v in (o["cl_rms"], o["cm_rms"], o["cl_white"], o["cm_white"], e["cl_rms"], e["cm_rms"]):
        assert math.isfinite(v) and v > 0
    pool = bg.pool_campaigns([run])
    assert set(pool["checks"]) == {"cl_white", "cl_coloured", "cm_white", "cm_coloured", "cl_below_ee",
                                   "cm_below_ee", "all_identified", "all_converged"}
    assert pool["output_error"]["cl_white"] == pytest.approx(o["cl_rms"] / o["cl_white"])
    assert np.isclose(pool["oe_over_ee"]["cm"], o["cm_rms"] / e["cm_rms"])
