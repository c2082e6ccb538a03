"""film.toml: every kind of error gives one line naming the file and the key (exit 2 via the CLI)."""

from __future__ import annotations

import math

import pytest

from dropfilm.cli import main
from dropfilm.config import config_to_toml, load_config
from dropfilm.errors import ConfigError
from dropfilm.identify.known_truth import make_drops, write_drop

GOOD = """\
[store]
length_m = 3.0
mass_kg = 199.5
cg_from_tail_m = 1.815
pitch_inertia_kg_m2 = 55.58
reference_area_m2 = 0.0707

[flight]
airspeed_m_s = 110.0
air_density_kg_m3 = 1.112

[film]
frame_rate_hz = 64.0
release_frame = 1
flight_direction = "right"
print_px_per_mm = 6.3
length_tolerance_mm = 0.5
roundel_diameter_m = 0.60
"""


def _write(tmp_path, text, name="film.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_good_config_loads_with_derived_quantities(tmp_path):
    cfg = load_config(_write(tmp_path, GOOD))
    assert cfg.store.mass_kg == 199.5 and cfg.film.release_frame == 1
    # mu = m / (rho S l) and K_yy = sqrt(I/m)/l by hand
    assert math.isclose(cfg.mu(), 199.5 / (1.112 * 0.0707 * 3.0), rel_tol=1e-12)
    assert math.isclose(cfg.store.k_yy, math.sqrt(55.58 / 199.5) / 3.0, rel_tol=1e-12)
    assert math.isclose(cfg.delta_s(), 3.0 / 110.0, rel_tol=1e-12)


def test_round_trip_through_toml_text(tmp_path):
    cfg = load_config(_write(tmp_path, GOOD))
    again = load_config(_write(tmp_path, config_to_toml(cfg), "again.toml"))
    assert again.store == cfg.store and again.flight == cfg.flight and again.film == cfg.film


def test_optional_keys_take_defaults(tmp_path):
    text = "\n".join(l for l in GOOD.splitlines()
                     if not l.startswith(("flight_direction", "print_px", "length_tol", "roundel")))
    cfg = load_config(_write(tmp_path, text))
    assert cfg.film.flight_direction == "right" and cfg.film.print_px_per_mm is None
    assert cfg.film.length_tolerance_mm == 0.5


BAD = [
    # (what, replace this, with this, key that the message must name)
    ("missing key", "mass_kg = 199.5\n", "", "mass_kg"),
    ("wrong type", "mass_kg = 199.5", 'mass_kg = "heavy"', "mass_kg"),
    ("bool is not a number", "length_m = 3.0", "length_m = true", "length_m"),
    ("non-positive mass", "mass_kg = 199.5", "mass_kg = 0", "mass_kg"),
    ("negative length", "length_m = 3.0", "length_m = -3.0", "length_m"),
    ("non-positive inertia", "pitch_inertia_kg_m2 = 55.58", "pitch_inertia_kg_m2 = -1", "pitch_inertia_kg_m2"),
    ("non-positive area", "reference_area_m2 = 0.0707", "reference_area_m2 = 0.0", "reference_area_m2"),
    ("non-positive speed", "airspeed_m_s = 110.0", "airspeed_m_s = -110.0", "airspeed_m_s"),
    ("non-positive density", "air_density_kg_m3 = 1.112", "air_density_kg_m3 = 0", "air_density_kg_m3"),
    ("unknown key (typo)", "mass_kg = 199.5", "mass_kg = 199.5\nmas_kg = 1.0", "mas_kg"),
    ("unknown section", "[flight]", "[fligth]", "fligth"),
    ("integer frame", "release_frame = 1", "release_frame = 1.5", "release_frame"),
    ("direction", 'flight_direction = "right"', 'flight_direction = "up"', "flight_direction"),
    ("infinite", "frame_rate_hz = 64.0", "frame_rate_hz = inf", "frame_rate_hz"),
    ("c.g. beyond the store", "cg_from_tail_m = 1.815", "cg_from_tail_m = 3.5", "cg_from_tail_m"),
]


@pytest.mark.parametrize("what,old,new,key", BAD, ids=[b[0] for b in BAD])
def test_each_error_is_one_line_naming_file_and_key(tmp_path, what, old, new, key):
    assert old in GOOD
    p = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert "\n" not in msg and str(p) in msg and key in msg


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "[store\nlength_m = 3"))
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize("what,old,new,key", BAD[:4] + BAD[9:10], ids=[b[0] for b in BAD[:4] + BAD[9:10]])
def test_cli_exits_2_with_one_line_and_no_json(tmp_path, capsys, what, old, new, key):
    td = make_drops(seed=0, frames=(12,), thetas_deg=(2.25,))
    csv_path = write_drop(td.drops[0], tmp_path / "drop")
    bad = _write(tmp_path, GOOD.replace(old, new, 1), "bad.toml")
    out = tmp_path / "identification.json"
    code = main(["identify", str(csv_path), "--config", str(bad), "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and key in err[0] and "bad.toml" in err[0]
    assert not out.exists()
