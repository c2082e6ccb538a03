"""A stand-in frame reader for the batch tests that exercise scheduling, not measurement.

It reads film.toml and the frames as a reader must (a bad film.toml raises InputError,
an undecodable frame becomes a rejected frame), but "measures" each frame from its mean
grey level, so its output is deterministic and cheap. ``DROPFILM_STANDIN_DELAY_S`` (env)
adds a pause per frame so that a test can kill a run while a film is half done. The
real reader is exercised by tests/pipeline/test_batch.py when dropfilm.extract is present.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dropfilm.config import config_to_toml, load_config
from dropfilm.errors import InputError
from dropfilm.frames import list_frames, read_frame
from dropfilm.reduce import reduce
from dropfilm.trajectory import FrameMeasurement, Trajectory, read_trajectory_csv, write_trajectory_csv
from tests.helpers.full_tank import CONFIG as FULL_TANK

SPEC = "tests.helpers.standin:extract_film"
CFG = FULL_TANK


@dataclass(frozen=True)
class StandinSummary:
    n_frames: int
    n_usable: int
    trajectory: Trajectory

    def text(self) -> str:
        return f"{self.n_usable}/{self.n_frames} frames usable"


def extract_film(film_dir, out_csv, *, overlays=None, template=None, progress=False) -> StandinSummary:
    film_dir = Path(film_dir)
    cfg = load_config(film_dir / "film.toml")
    files = list_frames(film_dir)
    if not files:
        raise InputError(f"{film_dir}: no frame images")
    delay = float(os.environ.get("DROPFILM_STANDIN_DELAY_S", "0"))
    ms = []
    for f in files:
        time.sleep(delay)
        try:
            img = read_frame(f.path)
        except ValueError:
            ms.append(FrameMeasurement(frame=f.frame, file=f.path.name, reason="decode-error"))
            continue
        g = float(np.mean(img))
        ms.append(FrameMeasurement(frame=f.frame, file=f.path.name, roundel_u_px=100.0, roundel_v_px=100.0,
                                   tail_u_px=200.0 + g, tail_v_px=150.0 + 0.5 * g, axis_deg=2.0,
                                   length_px=300.0))
    traj = reduce(ms, cfg, name=film_dir.name)
    write_trajectory_csv(out_csv, traj)
    return StandinSummary(len(traj), int(traj.usable.sum()), traj)


def make_film(folder: Path, n_frames: int, seed: int) -> Path:
    """A film folder of small random grey PNG frames and a valid film.toml."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "film.toml").write_text(config_to_toml(CFG), encoding="utf-8")
    for i in range(1, n_frames + 1):
        cv2.imwrite(str(folder / f"frame_{i:04d}.png"), rng.integers(0, 256, (24, 32), dtype=np.uint8))
    return folder
