"""docs/formats.md documents what the code writes and reads: every column of a trajectory.csv that
``dropfilm extract`` writes, every film.toml key the reader knows, the effect ids and resim.csv's columns."""

from __future__ import annotations

import csv
import re
from dataclasses import fields
from pathlib import Path

import pytest

from dropfilm import config
from dropfilm.effects import EFFECT_IDS
from dropfilm.extract import extract_film
from dropfilm.pipeline import RESIM_COLUMNS

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "formats.md"
FILM = ROOT / "fixtures" / "clean-a"


def section(text: str, title: str) -> str:
    """The part of ``text`` under the level-2 heading that starts with ``title`` (up to the next one)."""
    m = re.search(rf"^## {re.escape(title)}[^\n]*\n(.*?)(?=^## |\Z)", text, flags=re.M | re.S)
    assert m, f"docs/formats.md has no '## {title}' section"
    return m.group(1)


def undocumented(names, text: str) -> list[str]:
    """The names that do not appear in backticks in ``text``."""
    return [n for n in names if f"`{n}`" not in text]


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def header(tmp_path_factory) -> list[str]:
    out = tmp_path_factory.mktemp("formats") / "trajectory.csv"
    extract_film(FILM, out)
    with open(out, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh))


def test_every_trajectory_column_is_documented(doc, header):
    assert "frame" in header and "x_m" in header          # (a real header)
    missing = undocumented(header, section(doc, "trajectory.csv"))
    assert not missing, f"trajectory.csv columns not documented in docs/formats.md: {missing}"


def test_every_film_toml_key_is_documented(doc):
    part = section(doc, "film.toml")
    for table, schema in config._SCHEMA.items():
        assert f"[{table}]" in part, f"film.toml table [{table}] not documented"
        missing = undocumented(schema, part)
        assert not missing, f"film.toml [{table}] keys not documented in docs/formats.md: {missing}"
    for table in config._OPTIONAL_SECTIONS:
        assert f"[{table}]" in part, f"film.toml table [{table}] not documented"
    missing = undocumented([f.name for f in fields(config.Hint)], part)
    assert not missing, f"film.toml [hint] keys not documented in docs/formats.md: {missing}"


def test_effect_ids_and_resim_columns_are_documented(doc):
    missing = undocumented(EFFECT_IDS, section(doc, "diagnosis.json"))
    assert not missing, f"effect ids not documented in docs/formats.md: {missing}"
    missing = undocumented(RESIM_COLUMNS, section(doc, "resim.csv"))
    assert not missing, f"resim.csv columns not documented in docs/formats.md: {missing}"


def test_the_check_sees_a_column_left_out(doc, header):
    """The checks can fail: the trajectory.csv section with one column's mentions taken out."""
    part = section(doc, "trajectory.csv")
    gone = part.replace("`sigma_length_px`", "sigma_length_px")
    assert "sigma_length_px" in undocumented(header, gone)
    assert "sigma_length_px" not in undocumented(header, part)
