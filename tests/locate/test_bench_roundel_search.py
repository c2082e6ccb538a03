"""benchmarks/bench_roundel_search.py on one small development film: its figures are computed against the
truth (a clean marking is found to a fraction of a pixel), and the held-out acceptance seeds are refused."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import bench_roundel_search as brs  # noqa: E402


def test_one_film_is_searched_with_and_without_colour(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert brs.main(["--seeds", "201", "201", "--size", "800x600", "--json", str(out)]) == 0
    got = json.loads(out.read_text())["details"]
    (row,) = got["films"]
    assert row["seed"] == 201 and row["rings"] >= 2
    # seed 201: a three-ring marking in colours, its outer ring unlike the fuselage: found either way
    assert row["colour_err_px"] < 0.2 and row["luma_err_px"] < 0.2
    assert got["summary"]["colour"]["found"] == 1 and got["summary"]["colour"]["films"] == 1
    assert "found within 2 px on 1/1 films" in capsys.readouterr().out


def test_acceptance_seeds_are_refused():
    with pytest.raises(SystemExit) as e:
        brs.main(["--seeds", "8999", "9001"])
    assert e.value.code == 2
