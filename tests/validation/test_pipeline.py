"""dropfilm run end to end on rendered films: the output layout, the records, the summary."""

from __future__ import annotations

import json
import logging
import os
import shutil

import numpy as np
import pytest

from dropfilm.cli import main
from dropfilm.pipeline import extract_stage, run_command
from dropfilm.trajectory import read_trajectory_csv
from tests.helpers.films import film_copy

CONTRACT_KEYS = {"coefficients", "std_errors", "units", "method", "films", "frames_used", "trajectory_rms"}
COEFFS = {"CL0", "a1", "a2", "a3", "a4", "a5", "CM0", "b1", "b2", "b3", "b4", "b5", "b6"}


@pytest.fixture(scope="module")
def pooled_run(tmp_path_factory):
    """Two films run without the diagnosis: (film folder, OUT, the summary text)."""
    tmp = tmp_path_factory.mktemp("two")
    a = film_copy(tmp_path_factory, tmp / "drop_a", "clean-a", 1)
    b = film_copy(tmp_path_factory, tmp / "drop_b", "clean-b", 2)
    out = tmp / "out"
    return tmp, out, run_command([a, b], out, progress=False, diagnose=False)


@pytest.mark.slow
def test_run_two_films_diagnosed(pooled_run, tmp_path, caplog):
    """With the diagnosis stage, run into a copy of the pooled run's OUT: the films' extractions are
    reused (unchanged inputs), the records, figure and summary lines are the diagnosis's. The run time
    is the diagnosis's (a dozen output-error refits)."""
    films, pooled_out, _ = pooled_run
    out = tmp_path / "out"
    shutil.copytree(pooled_out, out)
    before = {n: (out / n / "trajectory.csv").read_bytes() for n in ("drop_a", "drop_b")}
    with caplog.at_level(logging.INFO, logger="dropfilm.pipeline"):
        text = run_command([films / "drop_a", films / "drop_b"], out, progress=False, diagnose=True)
    assert sum("reused" in r.getMessage() for r in caplog.records) == 2
    assert {n: (out / n / "trajectory.csv").read_bytes() for n in before} == before
    diag = json.loads((out / "diagnosis.json").read_text())
    assert {"baseline", "mismatches", "candidates", "selected", "confounded", "final"} <= set(diag)
    assert diag["selected"] == []          # clean films of the seed's model: nothing beyond it
    assert (out / "plots" / "diagnosis_residuals.png").is_file()
    res = np.genfromtxt(out / "diagnosis_residuals.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert len(res) == json.loads((out / "identification.json").read_text())["frames_used"]
    assert "diagnosis: selected" in text and "<img " in (out / "report.html").read_text()


def test_run_two_films_pooled(pooled_run):
    """The main job without the diagnosis: two drops of one store, output-error pooled, reported."""
    films, out, text = pooled_run
    for name in ("drop_a", "drop_b"):
        assert (out / name / "film.toml").read_text() == (films / name / "film.toml").read_text()
        assert len(list((out / name / "overlays").glob("overlay_*.jpg"))) == 20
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
    assert plots == {"trajectory", "cl_alpha", "cm_alpha", "clmax", "detections_drop_a",
                     "detections_drop_b"}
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
    """One film: trajectory.csv directly in OUT (docs/formats.md); the seed's equation-error method."""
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
                                                               "detections"}
    assert "drag" not in (out / "report.html").read_text()
    assert not list(out.rglob("*.part"))


def test_an_unchanged_extraction_is_reused_and_a_changed_one_redone(tmp_path, caplog, capsys):
    """extract_stage keeps a film's extraction in OUT while film.toml and every frame file are
    unchanged (and the CSV and overlays are the ones it wrote); any change, or reuse=False, extracts again
    and clears the old overlays."""
    import synth
    film = tmp_path / "drop_c"                    # small and short: the bookkeeping is tested, not the reader
    synth.render_film("clean-c", film, seed=5, overrides={"frames": 6, "camera": {"width_px": 800, "height_px": 600}})
    out = tmp_path / "out"
    out.mkdir()
    csv = out / "trajectory.csv"

    def stage(**kw):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="dropfilm.pipeline"):
            [fo] = extract_stage([film], out, progress=False, **kw)
        return fo, any("reused" in r.getMessage() for r in caplog.records)

    first, reused = stage()
    assert not reused and first.frames == 6 and (out / "extraction.json").is_file()
    stamp = csv.stat().st_mtime_ns
    again, reused = stage()
    assert reused and (again.frames, again.frames_used) == (first.frames, first.frames_used)
    assert csv.stat().st_mtime_ns == stamp
    # a frame file touched (a rescan): extracted again
    frame = sorted(film.glob("frame_*"))[3]
    st = frame.stat()
    os.utime(frame, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    (out / "overlays" / "overlay_99999.png").write_bytes(b"stale")
    _, reused = stage()
    assert not reused and not (out / "overlays" / "overlay_99999.png").exists()
    _, reused = stage()
    assert reused
    # the CSV edited, an overlay lost, film.toml changed, or reuse refused: extracted again each time
    csv.write_text(csv.read_text().replace("\n", "\n", 1) + "\n")
    assert not stage()[1] and stage()[1]
    next((out / "overlays").glob("overlay_*.jpg")).unlink()
    assert not stage()[1] and stage()[1]
    (film / "film.toml").write_text((film / "film.toml").read_text() + "\n# rescanned\n")
    assert not stage()[1] and stage()[1]
    assert not stage(reuse=False)[1]
    # a record that is not one (hand-edited, half-written by something else): extracted again, no crash
    rec = json.loads((out / "extraction.json").read_text())
    for broken in ({**rec, "overlays": None}, {k: v for k, v in rec.items() if k != "frames"}, [rec]):
        (out / "extraction.json").write_text(json.dumps(broken))
        assert not stage()[1] and stage()[1]
    # the command line's way to refuse reuse, documented in its help
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "--re-extract" in capsys.readouterr().out


def test_several_films_extracted_in_workers_are_the_same_bytes(tmp_path, capsys):
    """Two films extracted by two worker processes and in this process, one after the other: the same
    trajectory.csv bytes, the same overlays and records; a worker count below 1 is bad input (exit 2)."""
    import synth
    films = []
    for name, seed in (("clean-c", 5), ("clean-a", 6)):
        films.append(tmp_path / name)
        synth.render_film(name, films[-1], seed=seed,
                          overrides={"frames": 6, "camera": {"width_px": 800, "height_px": 600}})
    outs = {}
    for n in (2, 1):
        outs[n] = tmp_path / f"out{n}"
        outs[n].mkdir()
        fos = extract_stage(films, outs[n], progress=False, workers=n)
        assert [f.name for f in fos] == ["clean-c", "clean-a"] and all(f.frames == 6 for f in fos)
    for name in ("clean-c", "clean-a"):
        a, b = outs[2] / name, outs[1] / name
        assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
        assert sorted(p.name for p in (a / "overlays").iterdir()) == sorted(p.name for p in (b / "overlays").iterdir())
        ra, rb = (json.loads((d / "extraction.json").read_text()) for d in (a, b))
        assert ra == rb
    assert main(["run", str(films[0]), "-o", str(tmp_path / "bad"), "--workers", "0", "-q"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err
