"""The measurement noise the diagnosis explains against: third differences and the reader's own errors.

A reader's error that changes slowly from frame to frame (an edge's pixel phase on a
small, grainless scan) is invisible to third differences of the trajectory; the
reader's per-frame standard errors (trajectory.csv's sigma columns) do carry it. The
noise is the larger of the two, and a model that fits every channel to within it has
nothing for an effect to explain.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from dropfilm.diagnose import noise_floor
from tests.helpers.full_tank import CONFIG as FULL_TANK

CFG = FULL_TANK


def _drops(seed, wander_m, sigma=None, n=40, k=3):
    """Smooth trajectories + white noise 0.2 mm + a slow wander (a random walk scaled to wander_m RMS)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(k):
        fr = np.arange(1, n + 1)
        t = (fr - 1) / 64.0
        slow = np.cumsum(rng.normal(0, 1, n))
        slow = np.convolve(slow - slow.mean(), np.ones(7) / 7, mode="same")
        slow *= wander_m / np.std(slow)
        x = 110.0 * t + slow + rng.normal(0, 2e-4, n)
        z = 4.5 * t**2 + rng.normal(0, 2e-4, n)
        th = 2.0 + np.sin(4 * t) + rng.normal(0, 0.005, n)
        sig = None if sigma is None else np.full(n, sigma)
        out.append(SimpleNamespace(name=f"d{i}", cfg=CFG, frame=fr, t_s=t, x_m=x, z_m=z, theta_deg=th,
                                   sigma_x_m=sig, sigma_z_m=sig, sigma_theta_deg=None, source=""))
    return out


def test_third_differences_miss_a_slow_wander_the_reader_states():
    # 0.6 mm of slow wander: third differences see only the 0.2 mm white part (10 % scatter)
    nf = noise_floor(_drops(1, 6e-4))
    assert nf["x_m"] == pytest.approx(2e-4, rel=0.25)
    # the reader says 0.65 mm per frame: that is the noise to explain against
    nf = noise_floor(_drops(1, 6e-4, sigma=6.5e-4))
    assert nf["x_m"] == pytest.approx(6.5e-4, rel=1e-9)
    assert nf["z_m"] == pytest.approx(6.5e-4, rel=1e-9)          # the larger of the two, per channel
    assert nf["theta_deg"] == pytest.approx(0.005, rel=0.25)      # no stated sigma: third differences
    # a reader stating less than the third differences do cannot lower the noise
    nf = noise_floor(_drops(1, 0.0, sigma=1e-5))
    assert nf["x_m"] == pytest.approx(2e-4, rel=0.25)
