"""Measured trajectories with a concealed effect, for the diagnosis tests and benchmark.

Each effect is implemented here independently of :mod:`dropfilm.effects` (its
own coefficient term, initial state, camera clock or aircraft motion), on top
of :func:`dropfilm.dynamics.simulate` with the seed's model (C_L Eq. 13, C_M
Eq. 12b), the full tank and three release attitudes pooled (1.8, 2.25, 2.75 deg),
40 frames at a nominal 64 frames/s, Gaussian noise 1 mm in x and z and 0.05 deg
in theta. The measured x and z are referred to the first frame as the
reduction does (Eq. 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropfilm.aero import SEED_TRUTH
from dropfilm.config import Film, FilmConfig, Flight, Store
from dropfilm.dynamics import InitialState, simulate
from dropfilm.identify import Drop

CONFIG = FilmConfig(Store(3.0, 199.5, 1.815, 55.6, 0.0707), Flight(110.0, 1.112), Film(64.0, 1))
THETAS_DEG = (1.8, 2.25, 2.75)
N_FRAMES = 40
SIGMA_POS_M = 1e-3
SIGMA_THETA_DEG = 0.05

# The concealed effects and their true parameters (the key one first).
SCENARIOS = {
    "clean": {},
    "drag": {"CD0": 0.3},
    "interference": {"dCL0": 0.3, "dCM0": 0.0, "decay_length_m": 0.8},
    "ejection": {"w0_m_s": 1.0, "q0_deg_s": 2.0},
    "frame-rate": {"frame_rate_hz": 62.0, "drift_hz_per_s": 0.0},
    "aircraft-motion": {"az_m_s2": -2.0, "pitch_rate_deg_s": 0.0},
}
# Release attitudes per scenario: the store is statically unstable, so the
# attitudes that keep |alpha| < 30 deg (the polynomials' range) over 40 frames
# depend on the release state (an ejector's w0 = 1 m/s adds 0.5 deg of alpha).
SCENARIO_THETAS = {"ejection": (2.0, 2.5, 3.0)}
KEY = {"drag": "CD0", "interference": "dCL0", "ejection": "w0_m_s", "frame-rate": "frame_rate_hz",
       "aircraft-motion": "az_m_s2"}


@dataclass(frozen=True)
class Scenario:
    name: str
    drops: list
    truth: dict
    visited: tuple         # (alpha_deg, alpha_dot) of the true trajectories, all drops


def _true_times(t_nom: np.ndarray, rate_hz: float, drift: float) -> np.ndarray:
    """Frame n taken when the camera, running at N(t) = rate + drift (t - t_c), has counted n frames.

    t_c = the middle of the film in true time; solved by fixed-point iteration
    (independent of the closed form in dropfilm.effects).
    """
    n = t_nom * CONFIG.film.frame_rate_hz
    t_c = 0.5 * n[-1] / rate_hz
    t = n / rate_hz
    for _ in range(50):
        t = n / (rate_hz + drift * (0.5 * t - t_c))    # n = t * mean rate over [0, t]
    return t


def make_scenario(name: str, seed: int, params: dict | None = None, n_frames: int = N_FRAMES,
                  thetas_deg=None) -> Scenario:
    """Noisy measured drops with the effect ``name`` concealed (``params`` override the truth)."""
    truth = dict(SCENARIOS[name])
    if thetas_deg is None:
        thetas_deg = SCENARIO_THETAS.get(name, THETAS_DEG)
    truth.update(params or {})
    rng = np.random.default_rng(seed)
    U = CONFIG.flight.airspeed_m_s
    drops, alphas, adots = [], [], []
    for k, th0 in enumerate(thetas_deg):
        fr = np.arange(1, n_frames + 1)
        t_nom = (fr - 1) / CONFIG.film.frame_rate_hz
        terms = [SEED_TRUTH]
        init = InitialState(theta_deg=th0)
        t_sim = t_nom
        if name == "drag":
            cd0 = truth["CD0"]
            terms.append(lambda s, cd0=cd0: (0.0, cd0, 0.0))
        elif name == "interference":
            a, b, L = truth["dCL0"], truth["dCM0"], truth["decay_length_m"]

            def field_(s, a=a, b=b, L=L):
                f = np.exp(-np.sqrt((s.x - U * s.t) ** 2 + s.z**2) / L)    # released at (0, 0)
                return a * f, 0.0, b * f
            terms.append(field_)
        elif name == "ejection":
            init = InitialState(theta_deg=th0, w_m_s=truth["w0_m_s"], q_rad_s=np.radians(truth["q0_deg_s"]))
        elif name == "frame-rate":
            t_sim = _true_times(t_nom, truth["frame_rate_hz"], truth["drift_hz_per_s"])
        sim = simulate(CONFIG.store, CONFIG.flight, terms, init, t_sim)
        x, z, th = sim.x_m, sim.z_m, sim.theta_deg
        if name == "frame-rate":
            x = x - U * t_sim + U * t_nom                     # reduce.py: U t_nominal + film x
        if name == "aircraft-motion":
            phi = np.radians(truth["pitch_rate_deg_s"]) * t_sim
            xr, zr = x - U * t_sim, z - 0.5 * truth["az_m_s2"] * t_sim**2
            x = U * t_sim + xr * np.cos(phi) + zr * np.sin(phi)
            z = -xr * np.sin(phi) + zr * np.cos(phi)
            th = th - np.degrees(phi)
        xm = x + rng.normal(0, SIGMA_POS_M, n_frames)
        zm = z + rng.normal(0, SIGMA_POS_M, n_frames)
        tm = th + rng.normal(0, SIGMA_THETA_DEG, n_frames)
        x_off = xm[0] - U * t_nom[0]
        drops.append(Drop(name=f"drop{k + 1}", cfg=CONFIG, frame=fr, t_s=t_nom, x_m=xm - x_off, z_m=zm - zm[0],
                          theta_deg=tm))
        alphas.append(sim.alpha_deg)
        adots.append(sim.alpha_dot)
    return Scenario(name=name, drops=drops, truth=truth,
                    visited=(np.concatenate(alphas), np.concatenate(adots)))


def coefficient_errors(coeffs: dict, scenario: Scenario) -> tuple[float, float]:
    """RMS error of C_L and of C_M over the visited (alpha, alpha-dot), against the seed's model."""
    from dropfilm.aero import PolynomialAero
    m = PolynomialAero.from_dict(coeffs)
    a, q = scenario.visited
    ok = np.isfinite(a) & np.isfinite(q)
    el = m.cl_of(a[ok], q[ok]) - SEED_TRUTH.cl_of(a[ok], q[ok])
    em = m.cm_of(a[ok], q[ok]) - SEED_TRUTH.cm_of(a[ok], q[ok])
    return float(np.sqrt(np.mean(el**2))), float(np.sqrt(np.mean(em**2)))


def key_estimate(diag, name: str) -> float:
    """The diagnosis's estimate of the scenario's key parameter (mean over drops when per drop)."""
    key = KEY[name]
    est = diag.effect_estimates.get(name) or next((c.parameters for c in diag.candidates if c.id == name), {})
    params = est["parameters"] if "parameters" in est else est
    vals = [v for k, v in params.items() if k.split("@")[0] == key]
    return float(np.mean(vals)) if vals else float("nan")
