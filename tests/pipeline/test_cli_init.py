"""dropfilm init and check (issue 28, a user's own film): init writes a commented film.toml for a folder
of frames that extract refuses until its placeholders are filled, then accepts; it never replaces a
film.toml; bad input is one line and exit status 2."""

from __future__ import annotations

import re
import shutil
import tomllib
from pathlib import Path

import pytest

from dropfilm import config
from dropfilm.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "fixtures" / "clean-a"
FRAMES = (3, 4, 6, 7)          # four real frames of the fixture, frame 5 missing


@pytest.fixture()
def film(tmp_path) -> Path:
    """A user's folder of scanned frames, no film.toml: four frames of fixtures/clean-a with a gap."""
    d = tmp_path / "my drop"
    d.mkdir()
    for n in FRAMES:
        shutil.copy(FIXTURE / f"frame_{n:04d}.png", d)
    return d


def _fill(text: str, values: dict) -> str:
    """Replace each placeholder line `key = "FILL IN"` by the key's value."""
    def sub(m):
        return f"{m.group(1)} = {values[m.group(1)]!r}"
    return re.sub(rf'^(\w+) = "{config.PLACEHOLDER}"$', sub, text, flags=re.M)


def test_init_writes_a_commented_file_refused_until_filled(film, tmp_path, capsys):
    assert main(["init", str(film)]) == 0
    out = capsys.readouterr().out
    text = (film / "film.toml").read_text(encoding="utf-8")
    # what was found in the folder: the frames, their numbering with the gap, the image size
    assert "4 frame(s), frame_0003.png ... frame_0007.png (numbers 3-7, 1 missing: 5)" in text
    assert "640 x 480 px" in text and "wrote" in out and "FILL IN" in out
    # every key the reader knows is there, set or commented, with a comment line above it
    lines = text.splitlines()
    for table, schema in config._SCHEMA.items():
        assert f"[{table}]" in text
        for key in schema:
            at = next(i for i, l in enumerate(lines) if re.match(rf"^(# )?{key} = ", l))
            assert lines[at - 1].startswith("# "), key
    data = tomllib.loads(text)
    assert data["film"]["release_frame"] == FRAMES[0]                  # the first frame on disk
    unfilled = [(t, k) for t, tab in data.items() for k, v in tab.items() if v == config.PLACEHOLDER]
    assert sorted(k for _, k in unfilled) == sorted(
        ["length_m", "mass_kg", "cg_from_tail_m", "pitch_inertia_kg_m2", "reference_area_m2",
         "airspeed_m_s", "air_density_kg_m3", "frame_rate_hz"])
    # refused by check and by extract, one line naming the first unfilled key; nothing written
    csv = tmp_path / "t.csv"
    for argv in (["check", str(film)], ["extract", str(film), "-o", str(csv)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "[store] length_m: not filled in yet" in err[0], err
    assert not csv.exists()
    # one value filled, the next is named
    truth = tomllib.loads((FIXTURE / "film.toml").read_text())
    part = text.replace('length_m = "FILL IN"', f"length_m = {truth['store']['length_m']!r}")
    (film / "film.toml").write_text(part, encoding="utf-8")
    assert main(["check", str(film)]) == 2
    assert "[store] mass_kg: not filled in yet" in capsys.readouterr().err
    # all filled (the fixture's true values): accepted, the values as given
    values = {k: v for tab in truth.values() for k, v in tab.items()}
    (film / "film.toml").write_text(_fill(text, values), encoding="utf-8")
    assert main(["check", str(film)]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "4 frame(s)" in out and "640 x 480 px" in out and "1 frame number(s) missing" in out
    cfg = config.load_config(film / "film.toml")
    assert cfg.store.mass_kg == truth["store"]["mass_kg"] and cfg.film.frame_rate_hz == truth["film"]["frame_rate_hz"]
    assert cfg.film.release_frame == FRAMES[0] and cfg.film.flight_direction == "right"


def test_init_never_replaces_a_film_toml(film, capsys):
    mine = b"# my own\n[store]\nlength_m = 3.0\n"
    (film / "film.toml").write_bytes(mine)
    assert main(["init", str(film)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and "never replaces" in err[0]
    assert (film / "film.toml").read_bytes() == mine


def test_init_and_check_bad_input_is_one_line(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (tmp_path / "a file").write_text("x")
    for argv, words in ((["init", str(tmp_path / "nope")], "no such"), (["init", str(tmp_path / "a file")], "not a folder"),
                        (["init", str(empty)], "no frame images"), (["check", str(empty)], "film.toml not found")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], (argv, err)
    assert not (empty / "film.toml").exists()


def test_init_help_says_what_it_does(capsys):
    with pytest.raises(SystemExit) as e:
        main(["init", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for w in ("FILM", "film.toml", "FILL IN", "never replaced", "release_frame", "flight log"):
        assert w in text, w
