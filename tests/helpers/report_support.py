"""Helpers for the report and pipeline tests: a run's OUT folder from known-truth drops.

The trajectories are the simulator's (dropfilm.identify.known_truth, SEED_TRUTH) with
noise, written as trajectory.csv with a few rejected frames, and identified for real
(dropfilm.pipeline.identify_stage), so the report reads genuine records.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dropfilm.config import config_to_toml
from dropfilm.trajectory import EXTRA_COLUMNS, REQUIRED_COLUMNS, Trajectory, write_trajectory_csv

HOSTILE = '<script>alert("x")</script>&'


def drop_trajectory(drop, n_rejected: int = 2) -> Trajectory:
    """A Trajectory of the drop's frames plus ``n_rejected`` gated frames after them."""
    n = len(drop.frame)
    fr = np.concatenate([drop.frame, drop.frame[-1] + 1 + np.arange(n_rejected)])
    t = (fr - drop.cfg.film.release_frame) / drop.cfg.film.frame_rate_hz
    usable = np.arange(n + n_rejected) < n
    nan = np.full(n + n_rejected, np.nan)
    pad = lambda a: np.concatenate([a, np.full(n_rejected, np.nan)])
    cols = {c: nan.copy() for c in REQUIRED_COLUMNS + EXTRA_COLUMNS}
    cols.update(frame=fr, t_s=t, usable=usable, x_m=pad(drop.x_m), z_m=pad(drop.z_m),
                theta_deg=pad(drop.theta_deg),
                reason=np.array(["" if u else "length-gate" for u in usable], dtype=object),
                file=np.array([f"frame_{f:04d}.png" for f in fr], dtype=object))
    return Trajectory(name=drop.name, **cols)


def write_run_inputs(out: Path, drops) -> list[str]:
    """OUT/<drop>/trajectory.csv and film.toml for each drop; returns the names."""
    names = []
    for d in drops:
        write_trajectory_csv(out / d.name / "trajectory.csv", drop_trajectory(d))
        (out / d.name / "film.toml").write_text(config_to_toml(d.cfg), encoding="utf-8")
        names.append(d.name)
    return names


def hostile_diagnosis() -> dict:
    """A diagnosis.json record (the layout of docs/formats.md) whose texts try to inject markup."""
    return {"baseline": {"rms": {"x_m": 0.01, "z_m": 0.02, "theta_deg": 0.3}, "aicc": 120.0},
            "mismatches": [{"channel": "z_m", "frames": [5, 20], "text": "grows like t^2 " + HOSTILE}],
            "candidates": [{"id": "drag", "name": "axial force", "explanation": "drag left out " + HOSTILE,
                            "parameters": {"CD0": 0.3}, "delta_aicc": -40.1, "significant": True}],
            "selected": ["drag"],
            "confounded": [{"ids": ["aircraft-motion", "CL0"], "text": "needs an accelerometer"}],
            "final": {"rms": {"x_m": 0.001, "z_m": 0.001, "theta_deg": 0.05}, "aicc": 80.0}}
