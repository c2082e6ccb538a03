"""Physically implausible film.toml values are refused with one line naming the key and the range
(issue 27, finding 5): frame_rate_hz 1-100000, airspeed 1-1000 m/s, density 0.01-2 kg/m^3, the store's
quantities positive and finite, release_frame within the film's frame numbers (a warning before the
first frame: a film that starts late). A fuzz run over values near and beyond the ranges: every case is
a result or one line with exit status 2, and nothing a library prints reaches the terminal."""

from __future__ import annotations

import logging
import math
import shutil
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from dropfilm.cli import main
from dropfilm.config import parse_config
from dropfilm.errors import ConfigError
from tests.helpers.standin import make_film

ROOT = Path(__file__).resolve().parents[2]
DROP = ROOT / "fixtures" / "trajectories" / "drop1"
GOOD = tomllib.loads((DROP / "film.toml").read_text())

RANGES = {("film", "frame_rate_hz"): (1.0, 100000.0), ("flight", "airspeed_m_s"): (1.0, 1000.0),
          ("flight", "air_density_kg_m3"): (0.01, 2.0)}
POSITIVE = [("store", k) for k in ("length_m", "mass_kg", "pitch_inertia_kg_m2", "reference_area_m2")] + \
           [("film", "length_tolerance_mm"), ("film", "print_px_per_mm")]


def _with(section: str, key: str, value) -> dict:
    data = {s: dict(t) for s, t in GOOD.items()}
    data[section][key] = value
    return data


@pytest.mark.parametrize("section, key, value, words", [
    ("film", "frame_rate_hz", 1e308, "between 1 and 100000"),
    ("film", "frame_rate_hz", 0.5, "between 1 and 100000"),
    ("flight", "airspeed_m_s", 1001.0, "between 1 and 1000 m/s"),
    ("flight", "airspeed_m_s", 0.9, "between 1 and 1000 m/s"),
    ("flight", "air_density_kg_m3", 1112.0, "between 0.01 and 2 kg/m^3"),   # g/m^3 for kg/m^3
    ("flight", "air_density_kg_m3", 0.001, "between 0.01 and 2 kg/m^3"),
    ("film", "release_frame", 2**63 - 1, "release_frame"),
    ("store", "mass_kg", -1.0, "positive"),
    ("film", "print_px_per_mm", 0.0, "positive"),
])
def test_an_implausible_value_names_its_key_and_range(section, key, value, words):
    with pytest.raises(ConfigError) as e:
        parse_config(_with(section, key, value), "x/film.toml")
    msg = str(e.value)
    assert "\n" not in msg and key in msg and words in msg and "x/film.toml" in msg


def test_the_bounds_themselves_are_accepted():
    for (section, key), (lo, hi) in RANGES.items():
        for v in (lo, hi):
            parse_config(_with(section, key, v))


def _numbers():
    """Values around and beyond every range's bounds, and the extremes of a float."""
    edges = [0.0, -0.0, 1e-300, 0.001, 0.0099, 0.01, 0.5, 0.99, 1.0, 2.0, 2.01, 999.0, 1000.0, 1000.5,
             99999.0, 100000.0, 100001.0, 1e308, -1.0, math.inf, -math.inf, math.nan]
    return st.one_of(st.sampled_from(edges), st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(min_value=-2**64, max_value=2**64))


KEYS = list(RANGES) + POSITIVE + [("film", "release_frame"), ("store", "cg_from_tail_m")]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(picks=st.lists(st.tuples(st.sampled_from(KEYS), _numbers()), min_size=1, max_size=3))
def test_fuzz_the_parser_gives_a_config_or_one_line(picks):
    data = {s: dict(t) for s, t in GOOD.items()}
    for (section, key), value in picks:
        data[section][key] = int(value) if key == "release_frame" and isinstance(value, float) \
            and math.isfinite(value) and value == int(value) else value
    try:
        cfg = parse_config(data, "fuzz/film.toml")
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("fuzz/film.toml: [")
        assert any(key in msg for _, key in KEYS)
        return
    for (section, key), (lo, hi) in RANGES.items():
        assert lo <= getattr(getattr(cfg, section), key) <= hi
    s = cfg.store
    assert all(math.isfinite(v) and v > 0 for v in (s.length_m, s.mass_kg, s.pitch_inertia_kg_m2,
                                                       s.reference_area_m2))


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(value=st.sampled_from([1e308, 0.0, 100001.0, -5.0, math.inf, math.nan]),
       key=st.sampled_from([("film", "frame_rate_hz"), ("flight", "airspeed_m_s"),
                            ("flight", "air_density_kg_m3"), ("store", "mass_kg")]))
@example(value=1e308, key=("film", "frame_rate_hz"))       # (LAPACK printed its DLASCL complaint)
def test_fuzz_identify_refuses_implausible_values_in_one_line(tmp_path_factory, capfd, value, key):
    assume(key != ("store", "mass_kg") or value <= 0 or not math.isfinite(value))   # (1e308 kg: positive)
    d = tmp_path_factory.mktemp("drop") / "drop1"
    shutil.copytree(DROP, d)
    text = (d / "film.toml").read_text()
    section, name = key
    lines = [ln if not ln.startswith(f"{name} =") else f"{name} = {value!r}"
             for ln in text.splitlines()]
    (d / "film.toml").write_text("\n".join(lines) + "\n")
    capfd.readouterr()
    assert main(["identify", str(d / "trajectory.csv"), "-o", str(d / "i.json"), "-q"]) == 2
    got = capfd.readouterr()
    assert got.out == ""
    err = got.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dropfilm: error: ") and name in err[0], err


@pytest.mark.parametrize("key, value", [("airspeed_m_s", 1000.0), ("pitch_inertia_kg_m2", 1e300)])
def test_plausible_but_extreme_values_identify_without_library_chatter(tmp_path, capfd, key, value):
    """At the edge of the ranges the fit runs; NumPy's overflow warnings are not printed."""
    d = tmp_path / "drop1"
    shutil.copytree(DROP, d)
    text = "\n".join(ln if not ln.startswith(f"{key} =") else f"{key} = {value!r}"
                     for ln in (d / "film.toml").read_text().splitlines()) + "\n"
    (d / "film.toml").write_text(text)
    capfd.readouterr()
    status = main(["identify", str(d / "trajectory.csv"), "-o", str(d / "i.json"), "-q",
                   "--method", "equation-error"])
    got = capfd.readouterr()
    assert status in (0, 2)
    for chatter in ("RuntimeWarning", "DLASCL", "On entry to", "encountered"):
        assert chatter not in got.out and chatter not in got.err
    if status == 2:
        assert len(got.err.strip().splitlines()) == 1


def test_release_frame_after_the_last_frame_is_refused_before_the_extraction(tmp_path, capsys):
    film = make_film(tmp_path / "film", 9, seed=0)
    text = (film / "film.toml").read_text().replace("release_frame = 1", "release_frame = 500")
    (film / "film.toml").write_text(text)
    for argv in (["extract", str(film), "-o", str(tmp_path / "t.csv")], ["run", str(film), "-o", str(tmp_path / "o")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "release_frame" in err[0] and "1-9" in err[0], err
    assert not (tmp_path / "t.csv").exists() and not (tmp_path / "o").exists()


def test_release_frame_before_the_first_frame_is_a_warning(tmp_path, caplog):
    from dropfilm.config import load_config
    from dropfilm.extract import check_release_frame
    from dropfilm.frames import list_frames
    film = make_film(tmp_path / "film", 5, seed=0)
    for p in sorted(film.glob("frame_*.png")):            # the film starts at frame 11
        p.rename(film / f"frame_{int(p.stem[-4:]) + 10:04d}.png")
    cfg = load_config(film / "film.toml")
    with caplog.at_level(logging.WARNING):
        check_release_frame(cfg, list_frames(film), film)
    assert "before the film's first frame (11)" in caplog.text
    from dataclasses import replace
    far = replace(cfg, film=replace(cfg.film, release_frame=-10**9))
    with pytest.raises(Exception, match="release_frame"):
        check_release_frame(far, list_frames(film), film)


# ------------------------------------------------------------------ finding 6: a copied trajectory
def test_identify_and_diagnose_refuse_two_trajectories_of_identical_content(tmp_path, capsys):
    """A copy (or a re-saved file: other columns, other formatting, the same frames and values) would be
    pooled as a second drop."""
    import csv
    import io
    a = tmp_path / "a"
    shutil.copytree(DROP, a)
    copy = tmp_path / "copy-of-a.csv"
    shutil.copy(a / "trajectory.csv", copy)
    resaved = tmp_path / "resaved"
    resaved.mkdir()
    shutil.copy(a / "film.toml", resaved / "film.toml")
    rows = list(csv.reader(io.StringIO((a / "trajectory.csv").read_text())))
    keep = [rows[0].index(c) for c in ("frame", "t_s", "usable", "reason", "roundel_u_px", "roundel_v_px",
                                       "tail_u_px", "tail_v_px", "axis_deg", "length_px", "x_m", "z_m",
                                       "theta_deg")]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    for r in rows:
        w.writerow([r[j] for j in keep])
    (resaved / "trajectory.csv").write_text(buf.getvalue())
    shutil.copy(a / "film.toml", tmp_path / "film.toml")
    for other in (copy, resaved / "trajectory.csv"):
        for cmd in ("identify", "diagnose"):
            assert main([cmd, str(a / "trajectory.csv"), str(other), "-o", str(tmp_path / "o.json")]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and str(a / "trajectory.csv") in err[0] and str(other) in err[0], err
            assert "same trajectory" in err[0]
    assert not (tmp_path / "o.json").exists()
    # another drop is not refused (drop2 pooled with drop1 loads)
    from dropfilm.identify import load_drops
    assert len(load_drops([a / "trajectory.csv", ROOT / "fixtures" / "trajectories" / "drop2" / "trajectory.csv"])) == 2
