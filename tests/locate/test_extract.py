"""extract_film end to end on small drawn films with known truth (and the CLI).

Films are 640 x 480, 6-8 frames: a store falling and pitching below the
fuselage, view jitter of ~1 px, camera roll 1.5 deg, blur 1 px, grain 2 %.
film.toml gives the roundel's true diameter (0.75 m -> 80 px/m at R = 30 px),
so the store's expected size (3.0 m, 0.30 m) is 240 x 24 px as drawn.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers.full_tank import CONFIG
from tests.helpers.scene import Scene, draw, to_uint
from dropfilm.cli import main
from dropfilm.config import config_to_toml
from dropfilm.extract import extract_film
from dropfilm.trajectory import read_trajectory_csv

def _film_toml(left: bool) -> str:
    """The shared full tank's film.toml, flying left or right, with the drawn roundel's 0.75 m."""
    film = replace(CONFIG.film, flight_direction="left" if left else "right", roundel_diameter_m=0.75)
    return config_to_toml(replace(CONFIG, film=film))


def make_film(out: Path, n: int = 6, *, left=False, bits=8, colour=False, suffix=".png", yaw_deg=None,
              seed=0, blur=1.0, grain=0.02, skip=(), no_store=()):
    """Write a drawn film and return its truth (dict of per-frame arrays, frames on disk)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "film.toml").write_text(_film_toml(left))
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        f = i + 1
        j = rng.normal(0.0, 1.0, 2)                               # view jitter, px
        tu, tv = 200.3 + 4.0 * i + j[0], 250.4 + 0.8 * i * i + j[1]
        phi = 1.5 + 2.0 + 0.6 * i                                 # roll + nose-down pitch
        ru = 420.37 + j[0]
        if left:
            tu, phi, ru = 640 - tu, 180 + 1.5 - 2.0 - 0.6 * i, 640 - 420.37 + j[0]
        L = 240.0
        if yaw_deg is not None:
            L *= np.cos(np.radians(yaw_deg[i]))
        sc = Scene(roll_deg=1.5, flying_left=left, fuselage_v=150.3 + j[1], roundel_uv=(ru, 95.61 + j[1]),
                   tail_uv=(tu if f not in no_store else 5000.0, tv), store_deg=phi, length=L,
                   tail_a=26.0 * L / 240.0, nose_a=45.0 * L / 240.0, blur=blur, grain=grain, seed=seed * 100 + f)
        if f in skip:
            continue
        a = to_uint(draw(sc), bits)
        if colour:
            a = np.dstack([a, a, a])
        cv2.imwrite(str(out / f"frame_{f:04d}{suffix}"), a)
        rows.append(dict(frame=f, ru=sc.roundel_uv[0], rv=sc.roundel_uv[1], tu=tu, tv=tv, axis=sc.axis_deg,
                         length=L, psi=sc.aircraft_axis_deg))
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def _check_accuracy(traj, truth):
    assert np.all(traj.usable), list(traj.reason)
    assert _rms(np.hypot(traj.roundel_u_px - truth["ru"], traj.roundel_v_px - truth["rv"])) < 0.05
    assert _rms(np.hypot(traj.tail_u_px - truth["tu"], traj.tail_v_px - truth["tv"])) < 0.1
    assert _rms(traj.axis_deg - truth["axis"]) < 0.02
    assert _rms(traj.length_px - truth["length"]) < 0.2
    assert _rms(traj.aircraft_axis_deg - truth["psi"]) < 0.02


@pytest.mark.parametrize("left", [False, True])
def test_extract_right_and_left(tmp_path, left):
    truth = make_film(tmp_path / "film", left=left)
    s = extract_film(tmp_path / "film", tmp_path / "out" / "trajectory.csv")
    assert s.n_frames == 6 and s.n_usable == 6
    _check_accuracy(s.trajectory, truth)
    assert (tmp_path / "out" / "trajectory.csv").read_text().startswith("frame,t_s,usable,reason")
    # theta of the drawn store grows by 0.6 deg a frame, nose down, in either direction
    assert np.all(np.diff(s.trajectory.theta_deg) > 0.5)


def test_extract_16bit_colour_tiff(tmp_path):
    truth = make_film(tmp_path / "film", n=4, bits=16, colour=True, suffix=".tif")
    s = extract_film(tmp_path / "film", tmp_path / "t.csv")
    _check_accuracy(s.trajectory, truth)


def test_damaged_film_keeps_rows_and_gap(tmp_path, caplog):
    film = tmp_path / "film"
    make_film(film, n=6, skip=(5,))
    data = (film / "frame_0003.png").read_bytes()
    (film / "frame_0003.png").write_bytes(data[: len(data) // 3])        # truncated
    (film / "notes.txt").write_text("stray")
    s = extract_film(film, tmp_path / "t.csv")
    t = s.trajectory
    assert list(t.frame) == [1, 2, 3, 4, 6]                              # the gap is kept
    assert np.isclose(t.t_s[-1], 5 / 64.0)
    assert t.reason[2] == "decode-error" and not t.usable[2]
    assert t.usable[[0, 1, 3, 4]].all()
    assert any("notes.txt" in r.getMessage() for r in caplog.records)


def test_no_store_and_out_of_frame_rows(tmp_path):
    make_film(tmp_path / "film", n=5, no_store=(3,))
    s = extract_film(tmp_path / "film", tmp_path / "t.csv")
    t = s.trajectory
    assert t.reason[2] in ("no-store", "store-out-of-frame") and not t.usable[2]
    assert t.usable[[0, 1, 3, 4]].all()       # tracking recovers after the missing store


def test_yaw_film_gate(tmp_path):
    # the gate is +-0.5 % of the first frame's length (no print scale given): 1.2 px at 240 px.
    # yaw 2 deg shortens by 0.15 px (inside), 8 deg by 2.3 px and 12 deg by 5.3 px (beyond)
    yaw = [0.0, 2.0, 0.0, 8.0, 12.0, 2.0]
    make_film(tmp_path / "film", n=6, yaw_deg=yaw)
    t = extract_film(tmp_path / "film", tmp_path / "t.csv").trajectory
    beyond = np.array([240 * (1 - np.cos(np.radians(y))) > 1.2 for y in yaw])
    assert np.all((t.reason == "length-gate") == beyond)
    assert np.all(t.usable == ~beyond)


def test_cli_extract(tmp_path, capsys):
    make_film(tmp_path / "film", n=3)
    assert main(["extract", str(tmp_path / "film"), "-o", str(tmp_path / "t.csv"), "-q",
                 "--overlays", str(tmp_path / "qa")]) == 0
    assert "3 usable" in capsys.readouterr().out
    qa = sorted(p for p in (tmp_path / "qa").iterdir() if p.name != "detections.json")
    assert [p.suffix for p in qa] == [".jpg"] * 3
    assert all(cv2.imread(str(p)) is not None for p in qa)        # real images, decodable
    # beside them the reader's geometry of each frame (docs/formats.md), as the trajectory measured it
    det = json.loads((tmp_path / "qa" / "detections.json").read_text())
    traj = read_trajectory_csv(tmp_path / "t.csv")
    assert [r["frame"] for r in det["frames"]] == [int(f) for f in traj.frame]
    for r, l in zip(det["frames"], traj.length_px):
        assert r["store"] is not None and r["roundel"] is not None and len(r["roundel"]["radii"]) >= 1
        assert abs(r["store"]["length"] - l) < 1.0          # the frame's own fit; the film's refit moves it < 1 px
    assert main(["extract", str(tmp_path / "nope"), "-o", str(tmp_path / "t.csv")]) == 2


def test_peak_memory_independent_of_frame_count(tmp_path):
    # the frames are streamed: tracing the extraction of 20 and of 32 frames must give the same peak
    # (the frames decoded ahead, at most frames.DECODE_MAX_DEPTH, the store regions of the last
    # 2 BG_FRAMES + 1 frames that the caps' sky is looked up in, the tracker's state, and the fits the
    # film's refit uses, ~20 kB a frame); both films are longer than what is held at once (measured: 10.2 and
    # 10.3-10.9 MB; with 6 and 14 frames the ring was not yet full in the shorter film: 8.0 and 9.3 MB)
    import tracemalloc
    from dropfilm import frames
    from dropfilm.locate import background
    peaks = []
    for n in (20, 32):
        assert n > frames.DECODE_MAX_DEPTH + 2 * background.BG_FRAMES + 2
        make_film(tmp_path / f"f{n}", n=n)
        tracemalloc.start()
        extract_film(tmp_path / f"f{n}", tmp_path / f"t{n}.csv")
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.15 * peaks[0]


def test_measure_frame_single_image(tmp_path):
    truth = make_film(tmp_path / "film", n=1, bits=16, colour=True)
    from dropfilm.config import load_config
    from dropfilm.extract import measure_frame
    img = cv2.imread(str(tmp_path / "film" / "frame_0001.png"), cv2.IMREAD_UNCHANGED)
    m = measure_frame(img, load_config(tmp_path / "film" / "film.toml"))
    assert m.reason == ""
    assert np.hypot(m.tail_u_px - truth["tu"][0], m.tail_v_px - truth["tv"][0]) < 0.3   # one frame: ~3 sigma
    assert abs(m.axis_deg - truth["axis"][0]) < 0.05
