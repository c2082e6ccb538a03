"""`dropfilm extract --template first-frame`: the roundel template cut from the film itself."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "clean-b"


def test_extract_with_a_template_cut_from_the_first_frame(tmp_path):
    out = tmp_path / "trajectory.csv"
    r = subprocess.run([sys.executable, "-m", "dropfilm", "extract", str(FIXTURE), "-o", str(out),
                        "--template", "first-frame", "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding=None)
    truth = np.genfromtxt(FIXTURE / "truth.csv", delimiter=",", names=True)
    ok = got["usable"] == 1
    assert ok.sum() >= 28                                  # 30 frames on disk, all measurable
    # the roundel centre to the reader's target (0.05 px RMS) with the cut template too
    t = {int(f): i for i, f in enumerate(truth["frame"])}
    idx = [t[int(f)] for f in got["frame"][ok]]
    du = got["roundel_u_px"][ok] - truth["roundel_u_px"][idx]
    dv = got["roundel_v_px"][ok] - truth["roundel_v_px"][idx]
    assert np.sqrt(np.mean(du**2 + dv**2)) < 0.05
