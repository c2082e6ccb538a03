"""One drop's usable data and its configuration, as the identification sees it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from dropfilm.config import FilmConfig, load_config
from dropfilm.errors import InputError, check_distinct
from dropfilm.trajectory import Trajectory, read_trajectory_csv

# A drop needs enough frames for a smoothing polynomial with residual degrees of
# freedom (degree >= 2, 3 dof left) and for its own initial state in a pooled fit.
MIN_FRAMES_PER_DROP = 8
# The pooled fit has 13 coefficients (Eqs. 9, 11): the data set needs more frames than that.
MIN_FRAMES_TOTAL = 14


@dataclass(frozen=True)
class Drop:
    """The usable frames of one film, reduced (Eqs. 1-4), with its film.toml.

    Arrays have shape (n,) in frame order. x_m is inertial (includes U t), z_m
    down, theta_deg positive nose-down; t_s is the nominal frame time
    (F_N - release_frame)/N. ``sigma_*`` are the per-frame measurement
    standard deviations when the frame reader supplied them, else None;
    ``corr`` their per-frame correlations (x-z, x-theta, z-theta) when it
    supplied those too (its c.g.'s errors share the store axis's: reduce.cg_covariance).
    ``length_m`` is the store's apparent length (length_px times the frame's
    scale): a store in the film plane keeps it, one yawing out of it shrinks.
    """

    name: str
    cfg: FilmConfig
    frame: np.ndarray
    t_s: np.ndarray
    x_m: np.ndarray
    z_m: np.ndarray
    theta_deg: np.ndarray
    sigma_x_m: np.ndarray | None = None
    sigma_z_m: np.ndarray | None = None
    sigma_theta_deg: np.ndarray | None = None
    source: str = ""
    length_m: np.ndarray | None = None      # apparent length at the frame's scale, m (the diagnosis's 4th channel)
    corr: np.ndarray | None = None          # (n, 3): the per-frame error correlations x-z, x-theta, z-theta

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def tau(self) -> np.ndarray:
        """Nondimensional time tau = t U / l (Eq. 4)."""
        return self.t_s * self.cfg.flight.airspeed_m_s / self.cfg.store.length_m

    @property
    def xi(self) -> np.ndarray:
        """xi = x / l (Eq. 3)."""
        return self.x_m / self.cfg.store.length_m

    @property
    def zeta(self) -> np.ndarray:
        """zeta = z / l (Eq. 3)."""
        return self.z_m / self.cfg.store.length_m

    @property
    def x_rel_m(self) -> np.ndarray:
        """x - U t: the position relative to the (unaccelerated) aircraft, m."""
        return self.x_m - self.cfg.flight.airspeed_m_s * self.t_s

    @classmethod
    def from_trajectory(cls, traj: Trajectory, cfg: FilmConfig, name: str | None = None,
                        source: str = "") -> "Drop":
        """The usable rows of a :class:`~dropfilm.trajectory.Trajectory`; checks them."""
        used = traj.used()
        label = source or name or traj.name
        for col in ("t_s", "x_m", "z_m", "theta_deg"):
            if not np.all(np.isfinite(getattr(used, col))):
                raise InputError(f"{label}: column {col} is NaN in a usable frame")
        if np.any(used.t_s < 0):
            first = int(used.frame[np.argmax(used.t_s < 0)])
            raise InputError(f"{label}: usable frame {first} is before the release frame "
                             f"(t_s < 0); check [film] release_frame")
        if np.any(np.diff(used.t_s) <= 0):
            raise InputError(f"{label}: t_s must increase from one usable frame to the next")
        # t_s is the nominal frame time (F - release_frame) / frame_rate_hz (Eq. 4): another tracker's clock,
        # offset or in other units, would make every coefficient wrong without a word. A camera running a
        # few per cent off its nominal rate stays far inside TIME_SLACK_FRAMES over a drop.
        if len(used.t_s):
            nominal = (np.asarray(used.frame, float) - cfg.film.release_frame) / cfg.film.frame_rate_hz
            off = np.abs(np.asarray(used.t_s, float) - nominal)
            k = int(np.argmax(off))
            if off[k] * cfg.film.frame_rate_hz > TIME_SLACK_FRAMES:
                raise InputError(f"{label}: frame {int(used.frame[k])} has t_s = {float(used.t_s[k]):.6g} s, but "
                                 f"(frame - release_frame) / frame_rate_hz = {float(nominal[k]):.6g} s; check "
                                 f"[film] release_frame and frame_rate_hz, or the CSV's t_s column")

        def sig(a):
            a = np.asarray(a, float)
            return a.copy() if a.size and np.all(np.isfinite(a) & (a > 0)) else None

        sx, sz, st = sig(used.sigma_x_m), sig(used.sigma_z_m), sig(used.sigma_theta_deg)
        corr = np.stack([np.asarray(used.corr_x_z, float), np.asarray(used.corr_x_theta, float),
                         np.asarray(used.corr_z_theta, float)], axis=-1)
        # correlations only beside the sigmas they belong to
        ok = sx is not None and corr.size and np.all(np.isfinite(corr) & (np.abs(corr) < 1.0))
        length = np.asarray(used.length_px, float) * np.asarray(used.scale_m_per_px, float)
        length = length if length.size and np.all(np.isfinite(length) & (length > 0)) else None
        return cls(name=name or traj.name, cfg=cfg, frame=np.asarray(used.frame, int),
                   t_s=np.asarray(used.t_s, float), x_m=np.asarray(used.x_m, float),
                   z_m=np.asarray(used.z_m, float), theta_deg=np.asarray(used.theta_deg, float),
                   sigma_x_m=sx, sigma_z_m=sz, sigma_theta_deg=st, source=source, length_m=length,
                   corr=corr if ok else None)


TIME_SLACK_FRAMES = 10.0   # t_s may differ from the nominal frame time by at most this many frame intervals


def check_drops(drops: Sequence[Drop]) -> None:
    """Raise :class:`InputError` (one line) if the drops cannot be identified."""
    if not drops:
        raise InputError("identify: no trajectories given")
    for d in drops:
        if len(d) < MIN_FRAMES_PER_DROP:
            raise InputError(f"{d.source or d.name}: {len(d)} usable frames; identification needs "
                             f"at least {MIN_FRAMES_PER_DROP} per drop")
    total = sum(len(d) for d in drops)
    if total < MIN_FRAMES_TOTAL:
        raise InputError(f"{', '.join(d.source or d.name for d in drops)}: {total} usable frames in all; "
                         f"the 13 coefficients of Eqs. 9 and 11 need at least {MIN_FRAMES_TOTAL}")


def unique_names(names, empty: str = "drop") -> list[str]:
    """The names made unique with -2, -3 ... in order (unique also where a name itself ends so:
    a, a, a-2 -> a, a-2, a-2-2); an empty name is ``empty``."""
    used: set[str] = set()
    out = []
    for base in names:
        base = base or empty
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}-{k}"
        used.add(name)
        out.append(name)
    return out


def same_trajectory(a, b) -> bool:
    """Two trajectories of identical content: the same frames, and in every frame the same usable flag,
    time and x, z, theta (NaN equal to NaN), however the CSVs were written (a copy, a re-saved file)."""
    if len(a.frame) != len(b.frame) or not np.array_equal(a.frame, b.frame) \
            or not np.array_equal(a.usable, b.usable):
        return False
    return all(np.array_equal(getattr(a, c), getattr(b, c), equal_nan=True)
               for c in ("t_s", "x_m", "z_m", "theta_deg"))


def load_drops(csv_paths: Sequence[str | Path], config: str | Path | None = None,
               names: Sequence[str] | None = None) -> list[Drop]:
    """Read trajectory.csv files and their film.toml (beside each CSV unless ``config``); ``names``: the
    drops' names (default: a CSV named trajectory.csv is named after its folder, another after its stem).

    Raises :class:`InputError` with one line for a missing/malformed file, a NaN
    or missing column, or too few usable frames (the message says how many are needed).
    """
    paths = [Path(p) for p in csv_paths]
    check_distinct(paths, "trajectory")
    shared_cfg = load_config(config) if config is not None else None
    names = unique_names(list(names) if names is not None else
                          [p.parent.name if p.stem == "trajectory" and p.parent.name else p.stem for p in paths])
    drops = []
    seen: list = []
    for path, name in zip(paths, names):
        traj = read_trajectory_csv(path)
        for other_path, other in seen:
            if same_trajectory(traj, other):
                raise InputError(f"{other_path} and {path} hold the same trajectory (the same frames and "
                                 "values): a copy would be pooled as a second drop")
        seen.append((path, traj))
        cfg = shared_cfg if shared_cfg is not None else load_config(path.parent / "film.toml")
        drops.append(Drop.from_trajectory(traj, cfg, name=name, source=str(path)))
    check_drops(drops)
    return drops
