"""The config and CSV readers fed arbitrary text: a valid result or one-line InputError, never another exception."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dropfilm.config import config_to_toml, load_config
from dropfilm.errors import InputError
from dropfilm.trajectory import REQUIRED_COLUMNS, parse_trajectory_csv
from tests.helpers.full_tank import CONFIG

GOOD_TOML = config_to_toml(CONFIG)     # the shared full tank as film.toml text, mutated line by line below

toml_scalars = st.one_of(st.integers(-10**20, 10**20).map(str), st.floats(allow_nan=True).map(repr),
                         st.booleans().map(lambda b: str(b).lower()), st.text(max_size=8).map(repr),
                         st.sampled_from(["inf", "-inf", "nan", "[]", "{}", "[1, 2]", '"right"', '"left"',
                                          "1979-05-27", "0x10", "1e400", "-0.0"]))


def _one_line_error(exc: InputError) -> None:
    msg = str(exc)
    assert msg and "\n" not in msg


def _load_text(text: str):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "film.toml"
        p.write_bytes(text.encode("utf-8", errors="replace"))   # lone surrogates cannot be UTF-8
        return load_config(p)


# derandomize: the same examples on every run and machine (a CI run must not find what the last one missed);
# the cases a random run once found are kept below as plain tests
SETTINGS = settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.text(max_size=400))
def test_config_arbitrary_text(text):
    try:
        _load_text(text)
    except InputError as exc:
        _one_line_error(exc)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 11), toml_scalars), min_size=1, max_size=4),
       st.lists(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_[]=.\n ", max_size=20), max_size=2))
def test_config_mutated_values(edits, extra):
    lines = GOOD_TOML.splitlines()
    value_lines = [i for i, l in enumerate(lines) if "=" in l]
    for k, v in edits:
        i = value_lines[k % len(value_lines)]
        lines[i] = lines[i].split("=")[0] + "= " + v
    text = "\n".join(lines + extra) + "\n"
    try:
        cfg = _load_text(text)
    except InputError as exc:
        _one_line_error(exc)
    else:
        assert cfg.store.mass_kg > 0 and cfg.store.length_m > cfg.store.cg_from_tail_m > 0


HEADER = ",".join(REQUIRED_COLUMNS)
cells = st.one_of(st.sampled_from(["", "1", "0", "nan", "inf", "-1", "1e309", "2.5", "x", "1,2", '"', "\x00"]),
                  st.floats(allow_nan=True).map(repr), st.integers(-5, 50).map(str), st.text(max_size=5))


@SETTINGS
@given(st.text(max_size=400))
def test_csv_arbitrary_text(text):
    try:
        parse_trajectory_csv(text, "t.csv")
    except InputError as exc:
        _one_line_error(exc)


@SETTINGS
@given(st.lists(st.lists(cells, min_size=len(REQUIRED_COLUMNS) - 1, max_size=len(REQUIRED_COLUMNS) + 1),
                max_size=6))
def test_csv_rows_under_the_real_header(rows):
    text = HEADER + "\n" + "\n".join(",".join(r) for r in rows)
    try:
        traj = parse_trajectory_csv(text, "t.csv")
    except InputError as exc:
        _one_line_error(exc)
    else:
        assert len(traj) >= 1


def test_huge_integers_are_input_errors():
    """Found by a random run: usable = 9.223372036854776e+18 (2^63) is a finite whole number that
    overflowed the integer array (OverflowError, not the one-line InputError)."""
    import pytest
    blanks = "," * (len(HEADER.split(",")) - 3)
    for frame, usable in (("1", "9.223372036854776e+18"), ("1e300", "1"), ("-9.3e18", "0")):
        with pytest.raises(InputError, match="expected an integer"):
            parse_trajectory_csv(f"{HEADER}\n{frame},,{usable}{blanks}", "t.csv")
