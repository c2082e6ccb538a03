"""dropfilm run end to end on rendered films: the output layout, the records, the summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dropfilm.cli import main
from dropfilm.pipeline import run_command
from dropfilm.trajectory import read_trajectory_csv
from test_pipeline_films import film_copy

CONTRACT_KEYS = {"coefficients", "std_errors", "units", "method", "films", "frames_used", "trajectory_rms"}
COEFFS = {"CL0", "a1", "a2", "a3", "a4", "a5", "CM0", "b1", "b2", "b3", "b4", "b5", "b6"}


def _run_two(tmp_path_factory, tmp_path, diagnose: bool):
    a = film_copy(tmp_path_factory, tmp_path / "drop_a", "clean-a", 1)
    b = film_copy(tmp_path_factory, tmp_path / "drop_b", "clean-b", 2)
    out = tmp_path / "out"
    return out, run_command([a, b], out, progress=False, diagnose=diagnose)


@pytest.mark.slow
def test_run_two_films_diagnosed(tmp_path_factory, tmp_path):
    """With the diagnosis stage: its records, figure and summary lines. The run time is the
    diagnosis's (a dozen output-error refits): 25 s CPU at 13:20, much more on later trees."""
    out, text = _run_two(tmp_path_factory, tmp_path, diagnose=True)
    diag = json.loads((out / "diagnosis.json").read_text())
    assert {"baseline", "mismatches", "candidates", "selected", "confounded", "final"} <= set(diag)
    assert diag["selected"] == []          # clean films of the seed's model: nothing beyond it
    assert (out / "plots" / "diagnosis_residuals.png").is_file()
    res = np.genfromtxt(out / "diagnosis_residuals.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert len(res) == json.loads((out / "identification.json").read_text())["frames_used"]
    assert "diagnosis: selected" in text and "<img " in (out / "report.html").read_text()


def test_run_two_films_pooled(tmp_path_factory, tmp_path):
    """The main job without the diagnosis: two drops of one store, output-error pooled, reported."""
    out, text = _run_two(tmp_path_factory, tmp_path, diagnose=False)
    for name in ("drop_a", "drop_b"):
        assert (out / name / "film.toml").read_text() == (tmp_path / name / "film.toml").read_text()
        assert len(list((out / name / "overlays").glob("*.png"))) == 20
    trajs = [read_trajectory_csv(out / n / "trajectory.csv") for n in ("drop_a", "drop_b")]
    ident = json.loads((out / "identification.json").read_text())
    assert CONTRACT_KEYS <= set(ident) and set(ident["coefficients"]) == COEFFS == set(ident["std_errors"])
    assert ident["films"] == ["drop_a", "drop_b"] and ident["method"] == "output-error"
    assert ident["frames_used"] == sum(int(t.usable.sum()) for t in trajs)
    # The seed's validation: the re-simulation reproduces the measured trajectory within
    # 2 % (of each channel's travel); z travels ~0.5 m and theta ~0.8 deg in 20 frames.
    for r in ident["resim"]:
        for c in ("z_m", "theta_deg"):
            assert r["percent_of_travel"][c]["rms"] < 2.0, (r["film"], c)
    # resim.csv is the record the report draws: measured equals the trajectory's usable rows
    resim = np.genfromtxt(out / "resim.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    sel = resim[resim["film"] == "drop_a"]
    np.testing.assert_array_equal(sel["frame"], trajs[0].frame[trajs[0].usable])
    np.testing.assert_allclose(sel["z_m_measured"], trajs[0].z_m[trajs[0].usable], rtol=1e-12)
    plots = {p.stem for p in (out / "plots").glob("*.png")}
    assert plots == {"trajectory", "cl_alpha", "cm_alpha", "clmax", "contact_sheet_drop_a",
                     "contact_sheet_drop_b"}
    page = (out / "report.html").read_text()
    assert page.count("<img ") == len(plots)
    # the one-screen summary
    lines = text.splitlines()
    assert len(lines) <= 24
    assert any(l.strip().startswith("drop_a: ") and "of 20 frames usable" in l for l in lines)
    assert f"{ident['frames_used']} frames pooled" in text and "CL0 =" in text and "b6 =" in text
    assert "re-simulation rms deviation" in text and "diagnosis: not run" in text
    # `dropfilm report OUT` redraws from the records alone, without touching them
    before = {p.name: p.read_bytes() for p in out.glob("*.json")}
    (out / "report.html").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "report.html").read_text().count("<img ") == len(plots)
    assert {p.name: p.read_bytes() for p in out.glob("*.json")} == before


def test_run_one_film_layout(tmp_path_factory, tmp_path, capsys):
    """One film: trajectory.csv directly in OUT (contract.md); the seed's equation-error method."""
    film = film_copy(tmp_path_factory, tmp_path / "drop_c", "clean-c", 5)
    out = tmp_path / "out"
    (out / "plots").mkdir(parents=True)                  # an earlier run's diagnosis, now stale
    (out / "diagnosis.json").write_text('{"selected": ["drag"]}')
    (out / "plots" / "diagnosis_residuals.png").write_bytes(b"old")
    assert main(["run", str(film), "-o", str(out), "--no-diagnose", "--method", "equation-error", "-q"]) == 0
    text = capsys.readouterr().out
    assert "drop_c:" in text and "diagnosis: not run" in text and "equation-error" in text
    for f in ("trajectory.csv", "film.toml", "identification.json", "per_frame.csv", "resim.csv",
              "report.html", "run.json"):
        assert (out / f).is_file(), f
    assert not (out / "diagnosis.json").exists() and not (out / "drop_c").exists()
    assert {p.stem for p in (out / "plots").glob("*.png")} == {"trajectory", "cl_alpha", "cm_alpha", "clmax",
                                                               "contact_sheet"}
    assert "drag" not in (out / "report.html").read_text()
    assert not list(out.rglob("*.part"))
