"""Known-truth drops for tests and benchmarks: the simulator's trajectories plus noise.

``make_drops`` returns the drops *and* their truth (photutils style: synthetic
data is public API, with the true parameters beside it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropfilm.aero import SEED_TRUTH, PolynomialAero
from dropfilm.config import Film, FilmConfig, Flight, Store
from dropfilm.dynamics import InitialState, SimResult, simulate
from dropfilm.identify.drops import Drop

# The full drop tank of the seed (Fig. 1, mass and inertia) with the notes' length and area.
FULL_TANK = Store(length_m=3.0, mass_kg=199.5, cg_from_tail_m=1.815, pitch_inertia_kg_m2=55.6,
                  reference_area_m2=0.0707)
FLIGHT = Flight(airspeed_m_s=110.0, air_density_kg_m3=1.112)
FILM = Film(frame_rate_hz=64.0, release_frame=1)
CONFIG = FilmConfig(store=FULL_TANK, flight=FLIGHT, film=FILM)
RELEASE_THETAS_DEG = (1.8, 2.25, 2.75)
FRAMES = (40, 38, 36)
# The seed's tolerance: +-0.5 mm on a print where the 3.0 m store is ~100 mm long,
# +-2 deg in angle, read as uniform errors of those half-widths.
SEED_POSITION_HALF_WIDTH_M = 0.5 / 100.0 * 3.0
SEED_ANGLE_HALF_WIDTH_DEG = 2.0


@dataclass(frozen=True)
class TruthDrops:
    drops: list
    truth: list        # SimResult per drop, noise-free, at the drops' frames
    model: PolynomialAero
    initial: list      # InitialState per drop


def make_drops(*, seed: int, thetas_deg: Sequence[float] = RELEASE_THETAS_DEG,
               frames: Sequence[int] = FRAMES, sigma_position_m: float = 1e-3,
               sigma_angle_deg: float = 0.05, uniform: bool = False, model: PolynomialAero = SEED_TRUTH,
               cfg: FilmConfig = CONFIG, first_frame: int = 1) -> TruthDrops:
    """Drops simulated with ``model`` from release attitudes ``thetas_deg`` (u = U, w = q = 0).

    Noise: Gaussian with the given standard deviations, or (``uniform``) uniform on
    +-sigma (the seed's tolerance band). The measured x and z are referred to
    the first frame as the reduction does (Eq. 2: x - U t and z are zero there up
    to the noise), so each drop's x0 and z0 are unknown to the fit.
    """
    rng = np.random.default_rng(seed)
    drops, truth, inits = [], [], []
    N = cfg.film.frame_rate_hz
    for k, (th0, n) in enumerate(zip(thetas_deg, frames)):
        fr = np.arange(first_frame, first_frame + n)
        t = (fr - cfg.film.release_frame) / N
        init = InitialState(theta_deg=th0)
        sim = simulate(cfg.store, cfg.flight, [model], init, t)
        if uniform:
            ex, ez = rng.uniform(-1, 1, (2, n)) * sigma_position_m
            et = rng.uniform(-1, 1, n) * sigma_angle_deg
        else:
            ex, ez = rng.normal(0, sigma_position_m, (2, n))
            et = rng.normal(0, sigma_angle_deg, n)
        U = cfg.flight.airspeed_m_s
        xm = sim.x_m + ex
        zm = sim.z_m + ez
        # Eq. 2: positions relative to the first measured frame.
        x_off = xm[0] - U * t[0]
        z_off = zm[0]
        shifted = InitialState(x_m=-x_off, z_m=-z_off, theta_deg=th0)
        drops.append(Drop(name=f"drop{k + 1}", cfg=cfg, frame=fr, t_s=t, x_m=xm - x_off, z_m=zm - z_off,
                          theta_deg=sim.theta_deg + et))
        truth.append(SimResult(**{**sim.__dict__, "x_m": sim.x_m - x_off, "z_m": sim.z_m - z_off}))
        inits.append(shifted)
    return TruthDrops(drops=drops, truth=truth, model=model, initial=inits)


def coefficient_function_errors(ident, td: TruthDrops) -> dict:
    """RMS over the visited (alpha, alpha-dot) of the errors of C_L and C_M, beside the bound.

    Returns ``{"cl_rms", "cm_rms", "cl_bound", "cm_bound"}``: the bound is the
    RMS over the same points of the standard deviation the identification reports.
    """
    a = np.concatenate([s.alpha_deg for s in td.truth])
    q = np.concatenate([s.alpha_dot for s in td.truth])
    m = ident.model
    el = m.cl_of(a, q) - td.model.cl_of(a, q)
    em = m.cm_of(a, q) - td.model.cm_of(a, q)
    sl, sm = ident.function_std(a, q)
    rms = lambda v: float(np.sqrt(np.mean(np.asarray(v) ** 2)))
    return {"cl_rms": rms(el), "cm_rms": rms(em), "cl_bound": rms(sl), "cm_bound": rms(sm)}


def drop_measurements(drop: Drop, *, px_per_m: float = 40.0, roundel_uv=(900.0, 300.0)) -> list:
    """The frame reader's view of a drop: FrameMeasurement per frame via :func:`reduce.project`."""
    from dropfilm.reduce import project
    from dropfilm.trajectory import FrameMeasurement

    px = project(drop.t_s, drop.x_m, drop.z_m, drop.theta_deg, drop.cfg, px_per_m=px_per_m,
                 roundel_uv=roundel_uv)
    return [FrameMeasurement(frame=int(f), file=f"frame_{int(f):04d}.png", roundel_u_px=float(px["roundel_u_px"][i]),
                             roundel_v_px=float(px["roundel_v_px"][i]), tail_u_px=float(px["tail_u_px"][i]),
                             tail_v_px=float(px["tail_v_px"][i]), axis_deg=float(px["axis_deg"][i]),
                             length_px=float(px["length_px"][i]))
            for i, f in enumerate(drop.frame)]


def write_drop(drop: Drop, folder, *, px_per_m: float = 40.0) -> "Path":
    """Write ``folder/trajectory.csv`` (through project -> reduce) and ``folder/film.toml``.

    Returns the CSV path. The reduction reproduces the drop's x, z, theta to
    rounding (the round trip is tested in tests/reduce/test_reduce.py).
    """
    from pathlib import Path

    from dropfilm.config import config_to_toml
    from dropfilm.reduce import reduce
    from dropfilm.trajectory import atomic_write_text, write_trajectory_csv

    folder = Path(folder)
    traj = reduce(drop_measurements(drop, px_per_m=px_per_m), drop.cfg, name=drop.name)
    atomic_write_text(folder / "film.toml", config_to_toml(drop.cfg))
    write_trajectory_csv(folder / "trajectory.csv", traj)
    return folder / "trajectory.csv"
