"""`dropfilm identify`: the JSON of docs/formats.md, the per-frame CSV, and bad input (exit 2, one line, no JSON)."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import pytest

from dropfilm.aero import COEFF_NAMES
from dropfilm.cli import main
from dropfilm.identify.known_truth import make_drops, write_drop

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "trajectories"


@pytest.fixture(scope="module")
def drops_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("drops")
    td = make_drops(seed=11, frames=(24, 22, 20))
    return [write_drop(d, root / d.name) for d in td.drops]


def _run(args, capsys):
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_bundled_fixture_output_error(tmp_path, capsys):
    out = tmp_path / "identification.json"
    csvs = sorted(str(p) for p in FIXTURES.glob("drop*/trajectory.csv"))
    assert len(csvs) == 3
    code, stdout, err = _run(["identify", *csvs, "-o", str(out)], capsys)
    assert code == 0, err
    d = json.loads(out.read_text())
    for key in ("coefficients", "std_errors", "units", "method", "films", "frames_used", "trajectory_rms"):
        assert key in d
    assert list(d["coefficients"]) == list(COEFF_NAMES) and list(d["std_errors"]) == list(COEFF_NAMES)
    assert d["units"]["alpha"] == "deg" and d["units"]["alpha_dot"] == "rad/s"
    assert d["method"] == "output-error" and d["films"] == ["drop1", "drop2", "drop3"]
    assert d["frames_used"] == 120
    # 1 mm / 0.05 deg noise: the fitted trajectory's RMS misfit is the noise (+-25 % for ~120 samples)
    assert 0.75e-3 < d["trajectory_rms"]["z_m"] < 1.25e-3
    assert 0.0375 < d["trajectory_rms"]["theta_deg"] < 0.0625
    assert set(d["initial_states"]) == {"drop1", "drop2", "drop3"}
    assert all(v is not None for v in d["std_errors"].values())
    per_frame = tmp_path / "identification_per_frame.csv"
    rows = list(csv.DictReader(io.StringIO(per_frame.read_text())))
    assert len(rows) == 120 and set(rows[0]) == {"film", "frame", "t_s", "alpha_deg", "alpha_dot_rad_s",
                                                "CL", "CD", "CM"}
    assert "output-error" in stdout


def test_equation_error_method_and_per_frame_path(drops_dir, tmp_path, capsys):
    out = tmp_path / "ee.json"
    pf = tmp_path / "frames.csv"
    code, _, err = _run(["identify", *map(str, drops_dir), "--method", "equation-error", "-o", str(out),
                         "--per-frame", str(pf)], capsys)
    assert code == 0, err
    d = json.loads(out.read_text())
    assert d["method"] == "equation-error" and d["frames_used"] == 66
    assert "std_errors_white" in d and d["collinearity"]["cl"]["condition_number"] > 1
    assert pf.exists()


def _fails(args, capsys, out, *needles):
    code, _, err = _run(args, capsys)
    lines = err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1, lines
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists()
    assert not list(out.parent.glob("*.part"))


def test_too_few_usable_frames(tmp_path, capsys):
    td = make_drops(seed=1, frames=(5,), thetas_deg=(2.25,))
    p = write_drop(td.drops[0], tmp_path / "short")
    out = tmp_path / "o.json"
    _fails(["identify", str(p), "-o", str(out)], capsys, out, str(p), "5 usable frames", "at least 8")


def _edit_csv(src: Path, dst_dir: Path, edit) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(src.parent / "film.toml", dst_dir / "film.toml")
    rows = list(csv.reader(io.StringIO(src.read_text())))
    rows = edit(rows)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    (dst_dir / "trajectory.csv").write_text(buf.getvalue())
    return dst_dir / "trajectory.csv"


def test_nan_in_a_usable_frame(drops_dir, tmp_path, capsys):
    def edit(rows):
        j = rows[0].index("z_m")
        rows[4][j] = "nan"
        return rows
    p = _edit_csv(drops_dir[0], tmp_path / "nan", edit)
    out = tmp_path / "o.json"
    _fails(["identify", str(p), "-o", str(out)], capsys, out, "z_m", str(p))


def test_missing_column(drops_dir, tmp_path, capsys):
    def edit(rows):
        j = rows[0].index("theta_deg")
        return [r[:j] + r[j + 1:] for r in rows]
    p = _edit_csv(drops_dir[0], tmp_path / "nocol", edit)
    out = tmp_path / "o.json"
    _fails(["identify", str(p), "-o", str(out)], capsys, out, "theta_deg", "missing column")


def test_missing_film_toml(drops_dir, tmp_path, capsys):
    d = tmp_path / "lonely"
    d.mkdir()
    shutil.copy(drops_dir[0], d / "trajectory.csv")
    out = tmp_path / "o.json"
    _fails(["identify", str(d / "trajectory.csv"), "-o", str(out)], capsys, out, "film.toml")


def test_missing_csv(tmp_path, capsys):
    out = tmp_path / "o.json"
    _fails(["identify", str(tmp_path / "nope.csv"), "-o", str(out)], capsys, out, "nope.csv")


def test_correlated_errors_option(drops_dir, tmp_path, capsys):
    """--correlated-errors: needs the reader's corr_* columns (one line, exit 2, nothing written
    without them); with them, the fit whitens each frame's residuals (output_error correlated=True)."""
    import dataclasses

    import numpy as np

    from dropfilm.identify import load_drops, output_error
    from dropfilm.trajectory import read_trajectory_csv, write_trajectory_csv

    out = tmp_path / "c.json"
    code, _, err = _run(["identify", *map(str, drops_dir), "--correlated-errors", "-o", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "corr_x_z" in err, err
    assert not out.exists()
    csvs = []
    for k, p in enumerate(drops_dir):
        folder = tmp_path / f"corr{k}"
        folder.mkdir()
        shutil.copy(p.parent / "film.toml", folder / "film.toml")
        t = read_trajectory_csv(p)
        n = len(t)
        t = dataclasses.replace(t, sigma_x_m=np.full(n, 1e-3), sigma_z_m=np.full(n, 1e-3),
                                sigma_theta_deg=np.full(n, 0.05), corr_x_z=np.zeros(n),
                                corr_x_theta=np.full(n, -0.2), corr_z_theta=np.full(n, 0.6))
        write_trajectory_csv(folder / "trajectory.csv", t)
        csvs.append(folder / "trajectory.csv")
    code, _, err = _run(["identify", *map(str, csvs), "--correlated-errors", "-o", str(out)], capsys)
    assert code == 0, err
    d = json.loads(out.read_text())
    assert d["correlated_errors"] is True
    drops = load_drops(csvs)
    assert all(dr.corr is not None and np.allclose(dr.corr[:, 2], 0.6) for dr in drops)
    api = output_error(drops, quiet=True, correlated=True).coefficients
    plain = output_error(drops, quiet=True).coefficients
    assert all(d["coefficients"][k] == pytest.approx(api[k], rel=1e-9, abs=1e-12) for k in api)
    assert any(abs(api[k] - plain[k]) > 1e-6 * max(abs(plain[k]), 1e-3) for k in api)   # the weighting took effect
