"""The measurement noise per channel, estimated from the frames themselves (:func:`noise_floor`)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from dropfilm.trajectory import CHANNELS


def _third_differences(t: np.ndarray, frame: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Third differences over runs of 4 consecutive frames (a dropped frame breaks a run)."""
    ok = np.isfinite(y)
    out = []
    for i in range(len(y) - 3):
        if np.all(ok[i:i + 4]) and np.all(np.diff(frame[i:i + 4]) == 1):
            out.append(y[i + 3] - 3 * y[i + 2] + 3 * y[i + 1] - y[i])
    return np.asarray(out, float)


SIGMA_COLUMNS = {"x_m": "sigma_x_m", "z_m": "sigma_z_m", "theta_deg": "sigma_theta_deg"}


def noise_floor(drops: Sequence) -> dict:
    """Measurement noise per channel estimated from the frames themselves (m, m, deg).

    Two estimates, the larger kept:

    * from the trajectory: a third difference y[i+3] - 3y[i+2] + 3y[i+1] - y[i]
      of white noise has variance 20 sigma^2, while a smooth trajectory
      contributes only its jerk times dt^3 (about 0.04 mm for z at 64 frames/s;
      U t cancels exactly in x). sigma is the RMS of the third differences pooled
      over the drops, outliers beyond 5 median-absolute-deviation sigmas dropped,
      divided by sqrt(20). It sees only the frame-to-frame part of the error;
    * from the images: the RMS of the frame reader's own per-frame standard
      errors (trajectory.csv's sigma columns, from each frame's edge and cap fits),
      when the trajectories carry them. A reader's error that changes slowly from
      frame to frame (an edge's pixel phase on a small, grainless scan) is in
      these but not in third differences, which would call it structure.
    """
    out = {}
    for c in CHANNELS:
        floor = _floor(drops, lambda dr, c=c: getattr(dr, c))
        sig = [np.asarray(getattr(dr, SIGMA_COLUMNS[c]), float) for dr in drops
               if getattr(dr, SIGMA_COLUMNS[c], None) is not None]
        sig = np.concatenate(sig) if sig and len(sig) == len(drops) else np.zeros(0)
        sig = sig[np.isfinite(sig) & (sig > 0)]
        stated = float(np.sqrt(np.mean(sig**2))) if sig.size else 0.0
        out[c] = max(floor, stated) if math.isfinite(floor) else floor
    return out


def _floor(drops: Sequence, values) -> float:
    """The noise floor of one channel (``values(drop)`` -> array): see :func:`noise_floor`."""
    d = np.concatenate([_third_differences(np.asarray(dr.t_s), np.asarray(dr.frame), np.asarray(values(dr), float))
                        for dr in drops])
    if d.size < 3:
        return math.nan
    # RMS of the third differences after dropping outliers (beyond 5 robust sigmas):
    # about 10 % scatter for 3 drops of 40 frames, against 14 % for the MAD itself.
    mad = np.median(np.abs(d - np.median(d))) * 1.4826
    keep = np.abs(d - np.median(d)) <= 5.0 * mad if mad > 0 else np.ones(d.size, bool)
    return float(np.sqrt(np.mean(d[keep] ** 2) / 20.0))
