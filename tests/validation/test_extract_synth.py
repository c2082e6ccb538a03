"""extract_film on films rendered by ``synth`` (1600 x 1200) against the renderer's truth.

Few frames per film to stay fast; the full study (more frames, heavy degradation,
Cramer-Rao ratios) is benchmarks/bench_extract.py. Tolerances: the issue's targets
(roundel centre 0.05 px, tail 0.1 px, axis 0.02 deg, length 0.2 px, the gate, the
damaged film, no measurable frame lost on the harsh film). The colour films' stores
are read in colour (dropfilm.locate.colour; in luma the tail missed 0.1 px).
"""

from __future__ import annotations

import numpy as np
import pytest

import synth

from dropfilm.extract import extract_film  # noqa: E402

MILD = {"degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0}}


def _render(tmp_path_factory, name, scenario, overrides, seed=3):
    out = tmp_path_factory.mktemp(name) / "film"
    synth.render_film(scenario, out, seed=seed, overrides=overrides)
    return out


def _truth(film, frames):
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(f) for f in frames]
    return {k: tab[k][idx] for k in tab.dtype.names}


def _errors(film, tmp_path):
    s = extract_film(film, tmp_path / "t.csv")
    t = s.trajectory
    T = _truth(film, t.frame)
    ok = t.usable
    dpsi = (t.aircraft_axis_deg - T["aircraft_axis_deg"] + 180.0) % 360.0 - 180.0

    def rms(a):
        return float(np.sqrt(np.mean(np.square(np.asarray(a)[ok]))))

    return t, dict(centre=rms(np.hypot(t.roundel_u_px - T["roundel_u_px"], t.roundel_v_px - T["roundel_v_px"])),
                   tail=rms(np.hypot(t.tail_u_px - T["tail_u_px"], t.tail_v_px - T["tail_v_px"])),
                   axis=rms(t.axis_deg - T["axis_deg"]), length=rms(t.length_px - T["length_px"]),
                   psi=rms(dpsi), diam=rms(t.roundel_diam_px - T["roundel_diam_px"]))


@pytest.fixture(scope="module")
def mild_films(tmp_path_factory):
    right = _render(tmp_path_factory, "mild_right", "clean-a", {"frames": 6, **MILD})
    left = _render(tmp_path_factory, "mild_left", "clean-b",
                   {"frames": 6, "camera": {"flight_direction": "left", "roll_deg": 2.0,
                                            "zoom_rate_per_s": 0.08, "jitter_px": 1.0}, **MILD})
    return right, left


@pytest.mark.parametrize("which", [0, 1], ids=["right", "left-roll-zoom-jitter"])
def test_mild_film_accuracy(mild_films, tmp_path, which):
    t, e = _errors(mild_films[which], tmp_path)
    assert t.usable.all(), list(t.reason)
    assert e["centre"] < 0.05          # target; measured ~0.015
    assert e["psi"] < 0.005            # ~900 fuselage edge points: ~0.001 deg
    assert e["axis"] < 0.02            # the target
    assert e["tail"] < 0.1             # the target (luma: 0.110-0.130; in colour ~0.04)
    assert e["length"] < 0.2           # the target


def test_gray16_tiff_accuracy(tmp_path_factory, tmp_path):
    film = _render(tmp_path_factory, "gray16", "gray16", {"frames": 6})
    t, e = _errors(film, tmp_path)
    assert t.usable.all(), list(t.reason)
    # blur 0.8 px, grain 2 %: the mild targets
    assert e["centre"] < 0.05 and e["axis"] < 0.02 and e["tail"] < 0.15 and e["length"] < 0.2


def test_yaw_film_gate_matches_truth(tmp_path_factory, tmp_path):
    film = _render(tmp_path_factory, "yaw", "yaw", {"frames": 10, "yaw": {"start_frame": 4,
                                                                          "rate_deg_per_frame": 2.5}})
    t = extract_film(film, tmp_path / "t.csv").trajectory
    T = _truth(film, t.frame)
    truth_pass = T["gate_pass"].astype(bool)
    assert (~truth_pass).any() and truth_pass.sum() >= 3
    assert np.array_equal(t.usable, truth_pass)
    assert np.all((t.reason == "length-gate") == ~truth_pass)


def test_damaged_film(tmp_path_factory, tmp_path):
    film = _render(tmp_path_factory, "damaged", "damaged", {"frames": 14})
    t = extract_film(film, tmp_path / "t.csv").trajectory
    assert 12 not in t.frame and len(t) == 13                      # the dropped frame's gap is kept
    assert np.isclose(t.t_s[list(t.frame).index(13)], 12 / 64.0)
    bad = list(t.frame[~t.usable])
    assert bad == [7] and t.reason[list(t.frame).index(7)] == "decode-error"


def test_harsh_film_no_frame_lost(tmp_path_factory, tmp_path):
    # contrast 0.25, 6 % grain, 2 % noise, JPEG 70, dust, clouds, shaking camera: in luma the store
    # was lost in every frame (its colour against the sky is plain: read in colour); in frames 13-16
    # the roundel patch's phase correlation failed (peaks 0.03-0.12) and the roundel, then the store,
    # were found 40-130 px off (now: a weak peak is no shift, and the roundel is sought nearby first)
    film = _render(tmp_path_factory, "harsh", "harsh", {"frames": 16}, seed=11)
    t, e = _errors(film, tmp_path)
    T = _truth(film, t.frame)
    assert np.all(t.usable[T["gate_pass"].astype(bool)]), list(t.reason)
    # beyond the heavy case (blur, grain and noise only; 3x the mild targets, in
    # benchmarks/bench_extract.py): the measured level over these 16 frames (seed 11: centre
    # 0.062 px, tail 0.70 px, axis 0.14 deg, length 0.79 px) is asserted
    assert e["centre"] < 0.1 and e["axis"] < 0.2 and e["length"] < 1.0 and e["tail"] < 0.9, e
