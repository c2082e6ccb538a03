"""Missing physics: locate where the identified model misses the film, test the catalog.

Three steps, each on the output-error fit of :func:`dropfilm.identify.output_error`:

1. **Locate** (:func:`analyse_residuals`). The residual (measured - re-simulated)
   of every channel (x_m, z_m, theta_deg) is compared with the measurement noise
   estimated from the frames themselves (:func:`noise_floor`: third differences of
   consecutive frames, which cancel any smooth trajectory), tested for structure
   (excess over the noise, Ljung-Box whiteness, Wald-Wolfowitz runs, linear
   trend) and described by projecting it on shape templates (t^2 growth, drift,
   offset, a step at release, decay with separation, oscillation). The frames
   where a smoothed residual stands above the noise are reported.
2. **Test** (:func:`diagnose`). Forward selection over the effect catalog
   (:mod:`dropfilm.effects`): each candidate is refitted with every coefficient
   floating and compared by AICc (small-sample Akaike criterion) with the current
   model; a candidate is significant when delta AICc < ``DELTA_AICC`` and one of
   its key parameters is more than ``Z_MIN`` standard errors from "absent".
   The best significant candidate joins the model and the rest are tested again,
   until nothing more is significant.
3. **Confounding**. From the refit's correlation matrix, an effect parameter
   correlated above ``CONFOUNDED_R`` with an aerodynamic coefficient, another
   effect's parameter, or with the overall scale of the coefficients, and left
   by that correlation within ``Z_SEPARATE`` standard errors of "absent", cannot
   be told apart from them by these data: the effect is reported in ``confounded``
   with the measurement that would separate it, and not claimed in ``selected``
   (it still joins the working model when significant, so that its structure is
   not mistaken for another effect's). Two significant candidates whose delta AICc
   lie within ``RIVAL_AICC`` of each other explain the same mismatch about equally
   well: the pair is reported confounded and neither is claimed.

The delta AICc of a candidate counts each channel's likelihood term at the
effective sample size of its refit's residuals (n over the integrated
autocorrelation time), so that bending the model towards a reader's slowly wandering
errors is not taken for physics (:func:`_delta_aicc`).

AICc: with the channels weighted by their noise floors sigma_c (fixed for the
whole diagnosis) and a common unknown scale, -2 ln L = N ln(WSSR/N) + const, so
AICc = N ln(WSSR/N) + 2k + 2k(k+1)/(N-k-1), N the number of measurements and k
the number of free parameters (coefficients, initial states, effect parameters).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import multiprocessing
import os
import pickle
import warnings
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy import stats

from dropfilm.aero import COEFF_NAMES
from dropfilm.effects import Effect, catalog, ordered
from dropfilm.errors import InputError
from dropfilm import workers as worker_state
from dropfilm.workers import check_workers, init_single_thread

log = logging.getLogger(__name__)

CHANNELS = ("x_m", "z_m", "theta_deg")
CHANNEL_UNITS = {"x_m": "m", "z_m": "m", "theta_deg": "deg", "length_m": "m"}
CHANNEL_WORDS = {"x_m": "x", "z_m": "z", "theta_deg": "theta", "length_m": "apparent length"}
LENGTH = "length_m"

# Selection thresholds. delta AICc < -10 is "essentially no support" for the
# smaller model (Burnham & Anderson); 3 standard errors keeps a parameter that is
# merely absorbing noise out (two-sided p = 0.003).
DELTA_AICC = -10.0
Z_MIN = 3.0
# |correlation| above which two parameters may not be separable by the data, and
# the distance from "absent" (in standard errors, which carry the correlation)
# beyond which a correlated parameter is separated all the same (its error is
# then under 10 % of its value, half the 20 % tolerance).
CONFOUNDED_R = 0.95
Z_SEPARATE = 10.0
# Two candidates whose delta AICc differ by less than this explain a mismatch about
# equally well (Burnham & Anderson: beyond 10 the worse has essentially no support).
RIVAL_AICC = 10.0
# A residual test is "structured" below this p-value (three channels, four tests:
# about 1 % false alarms on a white residual).
P_STRUCTURE = 1e-3
# Frames: a 5-frame moving mean of the normalised residual beyond 3.5 of its sigmas
# (about 5 % chance of a false flag somewhere in 3 drops x 40 white frames).
SMOOTH_FRAMES = 5
FRAME_Z = 3.5

LENGTH_WORDS = ("; no trajectory effect changes the apparent length: the store yaws out of the film plane "
                "(out-of-plane, not modelled; the length gate removes only frames beyond it) or the scale "
                "drifts where the roundel did not show it")

# What would separate an effect from what it is confounded with.
SEPARATING_MEASUREMENT = {
    "aircraft-motion": "an accelerometer and a pitch-rate gyro (or a ground camera) on the parent aircraft",
    "frame-rate": ("a second drop at another release attitude, the camera's timing marks (a timing light on "
                   "the film) or the aircraft's own recorder"),
    "ejection": "a measurement of the ejector stroke or a high-speed camera at release",
    "interference": "a second drop further from the aircraft or a wind-tunnel grid survey of the flow field",
    "drag": "a second film at a different airspeed or a wind-tunnel drag measurement",
    "apparent-mass": "an independent pitch-inertia measurement (swing test) and drops at different weights",
}


# ----------------------------------------------------------------- noise floor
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


# ----------------------------------------------------------------- residual tests
def ljung_box_p(r: np.ndarray, lags: int | None = None) -> float:
    """Ljung-Box whiteness test of one residual series (p-value; small = correlated)."""
    r = np.asarray(r, float)
    n = r.size
    h = lags or max(1, min(10, n // 4))
    r = r - r.mean()
    den = np.sum(r * r)
    if n < 4 or den <= 0:
        return 1.0
    rho = np.array([np.sum(r[k:] * r[:-k]) / den for k in range(1, h + 1)])
    q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, h + 1)))
    return float(stats.chi2.sf(q, h))


def _runs(r: np.ndarray) -> tuple[float, float, float]:
    """Observed runs of sign, their expectation and variance (Wald-Wolfowitz)."""
    s = np.sign(r[r != 0])
    n1, n2 = float(np.sum(s > 0)), float(np.sum(s < 0))
    n = n1 + n2
    if n1 == 0 or n2 == 0:
        return 1.0, 1.0, 0.0
    runs = 1.0 + np.sum(s[1:] != s[:-1])
    mu = 2 * n1 * n2 / n + 1
    var = 2 * n1 * n2 * (2 * n1 * n2 - n) / (n * n * (n - 1))
    return runs, mu, var


def _pooled_series_tests(series: list[np.ndarray], t: list[np.ndarray]) -> dict:
    """Ljung-Box, runs and trend p-values pooled over drops (normalised residuals)."""
    q_sum, dof = 0.0, 0
    R = M = V = 0.0
    num = den = 0.0
    for r, tt in zip(series, t):
        n = r.size
        h = max(1, min(10, n // 4))
        rc = r - r.mean()
        d = float(np.sum(rc * rc))
        if n >= 4 and d > 0:
            rho = np.array([np.sum(rc[k:] * rc[:-k]) / d for k in range(1, h + 1)])
            q_sum += n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, h + 1)))
            dof += h
        a, b, c = _runs(r)
        R, M, V = R + a, M + b, V + c
        tc = tt - tt.mean()
        num += float(np.sum(tc * r))
        den += float(np.sum(tc * tc))
    p_lb = float(stats.chi2.sf(q_sum, dof)) if dof else 1.0
    # Too few runs (same-sign stretches) is the structured side: one-sided.
    p_runs = float(stats.norm.cdf((R - M) / math.sqrt(V))) if V > 0 else 1.0
    # Trend: slope of the normalised residual on t, whose sd with unit noise is 1/sqrt(sum tc^2).
    p_trend = float(2 * stats.norm.sf(abs(num / math.sqrt(den)))) if den > 0 else 1.0
    return {"ljung_box_p": p_lb, "runs_p": p_runs, "trend_p": p_trend}


# ----------------------------------------------------------------- shapes
SHAPE_WORDS = {
    "t^2": "grows as t^2",
    "drift": "drifts linearly with time",
    "offset": "is a constant offset",
    "step": "steps at release and then stays",
    "separation-decay": "decays with separation from the aircraft",
    "oscillation": "oscillates",
}


def _templates(t: np.ndarray, sep: np.ndarray) -> dict[str, np.ndarray]:
    """Shape templates on one drop's frames: name -> (n, k) columns."""
    tn = t / max(float(t.max()), 1e-9)
    out = {"t^2": tn[:, None] ** 2, "drift": tn[:, None], "offset": np.ones((t.size, 1)),
           "step": (1.0 - np.exp(-t / (2.0 / 64.0)))[:, None]}
    for L in (0.2, 0.5, 1.0, 2.0):
        out[f"separation-decay@{L}"] = np.exp(-sep / L)[:, None]
    T = max(float(t.max() - t.min()), 1e-9)
    for cycles in (1.0, 1.5, 2.0, 3.0, 4.0, 6.0):
        w = 2 * np.pi * cycles / T
        out[f"oscillation@{cycles}"] = np.stack([np.sin(w * t), np.cos(w * t)], axis=1)
    return out


def describe_shape(series: list[np.ndarray], t: list[np.ndarray], sep: list[np.ndarray]) -> tuple[str, float, dict]:
    """The template that explains the largest share of the residual sum of squares.

    Each drop gets its own amplitude (per-drop effects have per-drop sizes).
    Returns (shape name, fraction of the residual sum of squares explained,
    fractions of every shape).
    """
    total = sum(float(np.sum(r * r)) for r in series)
    fractions: dict[str, float] = {}
    per_drop = [_templates(tt, ss) for tt, ss in zip(t, sep)]
    for name in per_drop[0]:
        explained = 0.0
        for r, tpl in zip(series, per_drop):
            X = tpl[name]
            coef, *_ = np.linalg.lstsq(X, r, rcond=None)
            explained += float(np.sum((X @ coef) ** 2))
        base = name.split("@")[0]
        fractions[base] = max(fractions.get(base, 0.0), explained / total if total > 0 else 0.0)
    best = max(fractions, key=fractions.get)
    return best, fractions[best], fractions


def _flag_frames(series: list[np.ndarray], frames: list[np.ndarray]) -> tuple[int, int] | None:
    """First and last frame where the moving mean of the normalised residual exceeds FRAME_Z."""
    hits = []
    k = SMOOTH_FRAMES
    for r, f in zip(series, frames):
        if r.size < k:
            continue
        # Moving sum over k frames divided by sqrt(count): unit variance for white
        # unit noise, also at the edges where fewer frames enter.
        cnt = np.convolve(np.ones_like(r), np.ones(k), mode="same")
        z = np.convolve(r, np.ones(k), mode="same") / np.sqrt(cnt)
        hits.extend(int(fr) for fr in f[np.abs(z) > FRAME_Z])
    if not hits:
        return None
    return min(hits), max(hits)


@dataclass(frozen=True)
class ChannelResidual:
    """One channel's residual (measured - re-simulated) against the noise floor.

    rms and noise in the channel's unit (m or deg); ``excess_p`` tests the sum
    of squares against chi^2 with n - k_share degrees of freedom; ``frames`` is
    (first, last) frame number where the residual stands out, or None.
    """

    channel: str
    rms: float
    noise: float
    n: int
    excess_p: float
    ljung_box_p: float
    runs_p: float
    trend_p: float
    shape: str
    shape_fraction: float
    shape_fractions: dict
    frames: tuple[int, int] | None
    structured: bool

    def text(self) -> str:
        """One sentence in plain words."""
        u = CHANNEL_UNITS[self.channel]
        scale, unit = (1000.0, "mm") if u == "m" else (1.0, "deg")
        word = CHANNEL_WORDS[self.channel]
        where = f"over frames {self.frames[0]}-{self.frames[1]}" if self.frames else "over the film"
        p = min(self.excess_p, self.ljung_box_p, self.runs_p, self.trend_p)
        return (f"the {word} residual {SHAPE_WORDS.get(self.shape, self.shape)} {where} "
                f"(RMS {self.rms * scale:.3g} {unit} against a noise floor of {self.noise * scale:.2g} {unit}; "
                f"{self.shape_fraction:.0%} of it fits that shape; structure p = {p:.1g})")

    def to_dict(self) -> dict:
        return {"channel": self.channel, "rms": _num(self.rms), "noise": _num(self.noise), "n": self.n,
                "excess_p": _num(self.excess_p), "ljung_box_p": _num(self.ljung_box_p),
                "runs_p": _num(self.runs_p), "trend_p": _num(self.trend_p), "shape": self.shape,
                "shape_fraction": _num(self.shape_fraction),
                "shape_fractions": {k: _num(v) for k, v in self.shape_fractions.items()},
                "frames": list(self.frames) if self.frames else None, "structured": self.structured}


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def analyse_residuals(fit, drops: Sequence, noise: dict, *, n_params: int | None = None) -> list[ChannelResidual]:
    """Locate and describe the structure of each channel's residual (see module doc).

    Parameters
    ----------
    fit : an Identification (output-error) whose ``resim`` holds, per drop, the
        measured and re-simulated channels at the usable frames.
    drops : the drops of the fit, in the same order (for times and separation).
    noise : the noise floor per channel (:func:`noise_floor`).
    n_params : free parameters of the fit (shares of degrees of freedom per channel).
    """
    res = residuals_of(fit, drops)
    k = n_params if n_params is not None else int(np.sum(fit.free))
    n_total = sum(d["t_s"].size for d in res) * len(CHANNELS)
    out = []
    for c in CHANNELS:
        sigma = noise[c]
        # (a drop the model does not reach in this channel, all NaN, is left out of it; a channel no drop
        # reaches has nothing to describe: output_error has warned that the fit is not trustworthy)
        reached = [(d, np.isfinite(d[c])) for d in res if np.any(np.isfinite(d[c]))]
        if not reached:
            log.warning("diagnosis: the model reaches no frame in %s; the channel is not analysed", c)
            continue
        series = [d[c][m] / sigma for d, m in reached]
        tt = [d["t_s"][m] for d, m in reached]
        ss = [d["separation_m"][m] for d, m in reached]
        ff = [d["frame"][m] for d, m in reached]
        allr = np.concatenate([d[c][m] for d, m in reached])
        n = allr.size
        rms = float(np.sqrt(np.mean(allr**2))) if n else math.nan
        dof = max(1.0, n - k * n / max(n_total, 1))
        out.append(_describe(c, series, tt, ss, ff, rms, sigma, n, dof))
    return out


def _describe(channel, series, tt, ss, ff, rms, sigma, n, dof) -> ChannelResidual:
    """The tests, shape and frames of one channel's normalised residual series (one per drop)."""
    chi2 = float(np.sum(np.concatenate(series) ** 2))
    excess_p = float(stats.chi2.sf(chi2, dof))
    tests = _pooled_series_tests(series, tt)
    shape, frac, fracs = describe_shape(series, tt, ss)
    frames = _flag_frames(series, ff)
    structured = min(excess_p, *tests.values()) < P_STRUCTURE
    if structured and frames is None:
        frames = (int(min(f.min() for f in ff)), int(max(f.max() for f in ff)))
    return ChannelResidual(channel=channel, rms=rms, noise=sigma, n=n, excess_p=excess_p, shape=shape,
                           shape_fraction=frac, shape_fractions=fracs, frames=frames,
                           structured=structured, **tests)


def analyse_length(drops: Sequence) -> ChannelResidual | None:
    """The fourth channel: the store's apparent length against its own constancy.

    A rigid store in the film plane shows the same length in every frame (at the
    frame's scale); the residual is each drop's length minus its median, tested
    like the trajectory channels against its own noise floor (third differences).
    A structured residual means the store yaws out of the film plane (the
    ``out-of-plane`` effect: the +-0.5 mm gate removes only the frames beyond it)
    or the scale drifts in a way the roundel did not show. None when the
    trajectories carry no lengths.
    """
    if not drops or any(getattr(d, "length_m", None) is None for d in drops):
        return None
    ff = [np.asarray(d.frame) for d in drops]
    tt = [np.asarray(d.t_s, float) for d in drops]
    rr = [np.asarray(d.length_m, float) - np.median(d.length_m) for d in drops]
    sigma = _floor(drops, lambda d: d.length_m)
    if not (math.isfinite(sigma) and sigma > 0):
        return None
    ss = [np.zeros_like(t) for t in tt]
    for d, t, s_ in zip(drops, tt, ss):
        U = d.cfg.flight.airspeed_m_s
        s_[:] = np.hypot(d.x_m - U * t - (d.x_m[0] - U * t[0]), d.z_m - d.z_m[0])
    series = [r / sigma for r in rr]
    allr = np.concatenate(rr)
    n = allr.size
    return _describe(LENGTH, series, tt, ss, ff, float(np.sqrt(np.mean(allr**2))), sigma, n,
                     max(n - len(drops), 1))                   # one median per drop


def residuals_of(fit, drops: Sequence) -> list[dict]:
    """Per drop: frame, t_s, separation_m (from the measurements) and measured - simulated per channel."""
    out = []
    for r, drop in zip(fit.resim, drops):
        d = {"frame": np.asarray(r.frame), "t_s": np.asarray(r.t_s, float)}
        for c in CHANNELS:
            d[c] = np.asarray(r.measured[c], float) - np.asarray(r.simulated[c], float)
        U = drop.cfg.flight.airspeed_m_s
        xr = np.asarray(r.measured["x_m"], float) - U * d["t_s"]
        zr = np.asarray(r.measured["z_m"], float)
        d["separation_m"] = np.hypot(xr - xr[0], zr - zr[0])
        out.append(d)
    return out


# ----------------------------------------------------------------- information criteria
def weighted_ssr(fit, drops: Sequence, noise: dict) -> tuple[float, int]:
    """Sum over channels and drops of (residual / noise floor)^2, and the number of terms."""
    total, n = 0.0, 0
    for d in residuals_of(fit, drops):
        for c in CHANNELS:
            r = d[c][np.isfinite(d[c])]
            total += float(np.sum((r / noise[c]) ** 2))
            n += r.size
    return total, n


def effective_fraction(fit, drops: Sequence, noise: dict) -> dict:
    """Per channel, n_eff / n of its residual: 1 / (1 + 2 sum_k rho_k), the integrated
    autocorrelation time (rho_k pooled over the drops, summed while positive, up to lag n/4;
    Geyer's initial positive sequence). 1 for white residuals, (1 - rho)/(1 + rho) for AR(1)."""
    out = {}
    series = {c: [] for c in CHANNELS}
    for d in residuals_of(fit, drops):
        for c in CHANNELS:
            r = d[c][np.isfinite(d[c])]
            if r.size > 4:
                series[c].append(r - r.mean())
    for c in CHANNELS:
        den = sum(float(r @ r) for r in series[c])
        if not series[c] or den <= 0:
            out[c] = 1.0
            continue
        tau = 1.0
        for k in range(1, max(2, min(len(r) for r in series[c]) // 4)):
            rho = sum(float(r[:-k] @ r[k:]) for r in series[c]) / den
            if rho <= 0:
                break
            tau += 2.0 * rho
        out[c] = max(1.0 / tau, 0.05)
    return out


def _channel_ssr(fit, drops: Sequence, noise: dict) -> tuple[dict, dict]:
    w = {c: 0.0 for c in CHANNELS}
    n = {c: 0 for c in CHANNELS}
    for d in residuals_of(fit, drops):
        for c in CHANNELS:
            r = d[c][np.isfinite(d[c])]
            w[c] += float(np.sum((r / noise[c]) ** 2))
            n[c] += r.size
    return w, n


def _delta_aicc(fit, current_fit, drops: Sequence, noise: dict) -> float:
    """AICc(fit) - AICc(current_fit), each channel's likelihood counted at its effective sample size.

    AICc assumes independent errors. A frame reader's errors wander slowly (a
    cloud behind the store, an edge's pixel phase), and a model that misses
    physics leaves a smooth residual; correlated residuals carry the information
    of fewer independent samples, n / (1 + 2 sum_k rho_k) (:func:`effective_fraction`;
    n (1 - rho) / (1 + rho) for AR(1)). Each channel has its own noise
    scale here (-2 ln L = sum_c n_c ln(WSSR_c / n_c)), and its rho is taken from
    the refit's residuals (what remains once the candidate is in): an effect
    that explains the mismatch leaves white residuals and keeps its full weight,
    one that only bends the model towards the reader's wander leaves them
    coloured and is discounted accordingly.
    """
    w1, n = _channel_ssr(fit, drops, noise)
    w0, _ = _channel_ssr(current_fit, drops, noise)
    frac = effective_fraction(fit, drops, noise)
    k1, k0, N = _n_free(fit), _n_free(current_fit), sum(n.values())
    if N - k1 - 1 <= 0 or not all(w0[c] > 0 and w1[c] > 0 for c in CHANNELS):
        return math.inf
    ll = 0.0
    for c in CHANNELS:
        ll += frac[c] * n[c] * math.log(w1[c] / w0[c])
    penalty = (aicc(1.0, N, k1) - N * math.log(1.0 / N)) - (aicc(1.0, N, k0) - N * math.log(1.0 / N))
    return ll + penalty


def _beyond_noise(results: list, inadequate: Sequence[str]) -> list:
    """A channel's residual is a mismatch only where it exceeds the noise (:func:`inadequate_channels`):
    a residual within the noise whose shape is not white is the measurement's own wander."""
    return [r if r.channel in inadequate else dataclasses.replace(r, structured=False) for r in results]


def inadequate_channels(fit, drops: Sequence, noise: dict) -> list[str]:
    """The channels whose residual exceeds the measurement noise: what is left to explain.

    The residual's sum of squares in noise units against chi^2 at the channel's
    effective sample size (:func:`effective_fraction`: a slowly wandering residual
    carries fewer independent samples), p < P_STRUCTURE. A model that already fits
    every channel to within the noise has no mismatch for an effect to explain;
    whatever structure its residual has is at the level of the measurement's own
    errors (tests/test_diagnose.py, the bundled 640 x 480 films).
    """
    w, n = _channel_ssr(fit, drops, noise)
    frac = effective_fraction(fit, drops, noise)
    k = _n_free(fit)
    n_total = max(sum(n.values()), 1)
    out = []
    for c in CHANNELS:
        dof = max(1.0, (n[c] - k * n[c] / n_total) * frac[c])
        if stats.chi2.sf(w[c] * frac[c], dof) < P_STRUCTURE:
            out.append(c)
    return out


def aicc(wssr: float, n: int, k: int) -> float:
    """AICc = N ln(WSSR/N) + 2k + 2k(k+1)/(N-k-1) (see module doc)."""
    if n - k - 1 <= 0:
        return math.inf
    return n * math.log(wssr / n) + 2 * k + 2 * k * (k + 1) / (n - k - 1)


def channel_rms(fit, drops: Sequence) -> dict:
    out = {}
    res = residuals_of(fit, drops)
    for c in CHANNELS:
        r = np.concatenate([d[c] for d in res])
        r = r[np.isfinite(r)]
        out[c] = float(np.sqrt(np.mean(r**2))) if r.size else math.nan
    return out


# ----------------------------------------------------------------- records
@dataclass(frozen=True)
class CandidateTest:
    """One candidate effect refitted on top of the current model.

    ``parameters`` and ``std_errors`` map parameter names (``name`` for a shared
    effect, ``name@film`` per drop) to values in the effect's units; ``z`` is the
    largest distance of a key parameter from "absent", in standard errors.
    ``confounded_with`` lists (parameter, partner, correlation) pairs above
    CONFOUNDED_R.
    """

    id: str
    name: str
    explanation: str
    round: int
    parameters: dict
    std_errors: dict
    units: dict
    delta_aicc: float
    aicc: float
    z: float
    rms: dict
    significant: bool
    confounded_with: tuple
    failed: str = ""
    absorbed: tuple = ()        # (parameter, partner, r, plausible low, high): a plausible size could hide
    nested_excess: float = math.nan   # -2 ln L of the refit minus that of the model it nests (<= 0: as good)


    def to_dict(self) -> dict:
        return {"id": self.id, "name": self.name, "explanation": self.explanation,
                "parameters": {k: _num(v) for k, v in self.parameters.items()},
                "delta_aicc": _num(self.delta_aicc), "significant": bool(self.significant),
                "std_errors": {k: _num(v) for k, v in self.std_errors.items()},
                "units": self.units, "round": self.round, "aicc": _num(self.aicc), "z": _num(self.z),
                "rms": {k: _num(v) for k, v in self.rms.items()},
                "confounded_with": [{"parameter": a, "partner": b, "r": _num(r)}
                                    for a, b, r in self.confounded_with],
                "failed": self.failed or None, "nested_excess": _num(self.nested_excess),
                "absorbed": [{"parameter": a, "partner": b, "r": _num(r), "plausible": [_num(lo), _num(hi)]}
                             for a, b, r, lo, hi in self.absorbed]}


@dataclass(frozen=True)
class Diagnosis:
    """The result of :func:`diagnose`; ``to_json()`` writes diagnosis.json (docs/formats.md).

    ``baseline_fit`` and ``final_fit`` are the Identification records of the
    model without effects and with the selected effects (a confounded effect
    helps the search but is not in the final model); they are not serialised
    beyond their summaries.
    """

    noise: dict
    baseline_rms: dict
    baseline_aicc: float
    baseline_residuals: tuple
    mismatches: tuple
    candidates: tuple
    rounds: tuple
    selected: tuple
    confounded: tuple
    unexplained: tuple
    final_rms: dict
    final_aicc: float
    final_residuals: tuple
    final_effects: tuple
    finding: str
    baseline_coefficients: dict
    final_coefficients: dict
    final_std_errors: dict
    effect_estimates: dict
    length_residual: object = None           # ChannelResidual of the apparent length, or None
    baseline_fit: object = field(default=None, repr=False, compare=False)
    final_fit: object = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {
            "baseline": {"rms": {k: _num(v) for k, v in self.baseline_rms.items()}, "aicc": _num(self.baseline_aicc)},
            "mismatches": [dict(m) for m in self.mismatches],
            "candidates": [c.to_dict() for c in self.candidates],
            "selected": list(self.selected),
            "confounded": [dict(c) for c in self.confounded],
            "final": {"rms": {k: _num(v) for k, v in self.final_rms.items()}, "aicc": _num(self.final_aicc)},
            "finding": self.finding,
            "noise_floor": {k: _num(v) for k, v in self.noise.items()},
            "units": dict(CHANNEL_UNITS),
            "unexplained": [dict(u) for u in self.unexplained],
            "final_effects": list(self.final_effects),
            "effect_estimates": self.effect_estimates,
            "baseline_residuals": [r.to_dict() for r in self.baseline_residuals],
            "final_residuals": [r.to_dict() for r in self.final_residuals],
            "length_residual": self.length_residual.to_dict() if self.length_residual is not None else None,
            "rounds": [[c.to_dict() for c in rnd] for rnd in self.rounds],
            "coefficients": {"baseline": {k: _num(v) for k, v in self.baseline_coefficients.items()},
                             "final": {k: _num(v) for k, v in self.final_coefficients.items()},
                             "final_std_errors": {k: _num(v) for k, v in self.final_std_errors.items()}},
            "thresholds": {"delta_aicc": DELTA_AICC, "z": Z_MIN, "confounded_r": CONFOUNDED_R, "z_separate": Z_SEPARATE, "rival_aicc": RIVAL_AICC,
                           "structure_p": P_STRUCTURE},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"


# ----------------------------------------------------------------- fitting adapter
FitFunction = Callable[..., object]


def _default_fit(drops, *, effects=(), start=None, **options):
    from dropfilm.identify import output_error
    # The refits' collinearity and rank notes are in each result; the identification
    # has already warned once about the same regressors. ``options``: output_error's noise options.
    return output_error(drops, effects=tuple(effects), start=start, quiet=True, **options)


def _effect_param_names(fit, effect: Effect) -> list[tuple[str, str]]:
    """(full name in the fit, short name) of an effect's parameters, e.g. ("ejection.w0_m_s@a", "w0_m_s@a")."""
    out = []
    for n in fit.param_names:
        head = n.split("@")[0]
        if head.startswith(effect.id + "."):
            out.append((n, n[len(effect.id) + 1:]))
    return out


def _significance_std(fit) -> np.ndarray:
    """Standard errors for the significance test: the larger of white and coloured-residual ones.

    A frame reader's errors are not white (a cloud drifting behind the store, the
    pixel phase of an edge: slow wander of a few tenths of a millimetre), and the
    Cramer-Rao bound of white noise would call an effect significant that only
    absorbs that wander. The coloured-residual bound (Morelli's correction, the
    fit's ``covariance_alt``) accounts for the residuals' correlation.
    """
    std = np.asarray(fit.std, float)
    alt = getattr(fit, "covariance_alt", None)
    if alt is None:
        return std
    s_alt = np.sqrt(np.clip(np.diag(np.asarray(alt, float)), 0, None))
    return np.where(np.isfinite(s_alt), np.maximum(std, s_alt), std)


def _n_free(fit) -> int:
    return int(np.sum(np.asarray(fit.free, bool)))


def _scale_correlation(fit, i: int) -> float:
    """Correlation of parameter i with the overall scale of the 13 coefficients.

    The scale lambda in coefficients = lambda * c-hat, estimated from the
    coefficients by least squares in the metric of their information matrix
    (F = inverse of their covariance block): lambda = c^T F c-hat / c-hat^T F c-hat.
    """
    C = np.asarray(fit.covariance, float)
    c_hat = np.asarray(fit.estimate[:13], float)
    Ca = C[:13, :13]
    try:
        F = np.linalg.pinv(Ca, rcond=1e-12)
    except np.linalg.LinAlgError:
        return 0.0
    w = F @ c_hat
    den = float(c_hat @ w)
    if not math.isfinite(den) or den <= 0:
        return 0.0
    w = w / den
    cov = float(C[i, :13] @ w)
    var_s = float(w @ Ca @ w)
    var_i = float(C[i, i])
    if var_s <= 0 or var_i <= 0:
        return 0.0
    return cov / math.sqrt(var_s * var_i)


def confounding(fit, effect: Effect, effects_in_model: Sequence[Effect]) -> list[tuple[str, str, float]]:
    """(parameter, partner, r) for this effect's key parameters the data cannot separate.

    A key parameter is confounded when it is correlated above CONFOUNDED_R with a
    partner (the 13 coefficients, every parameter of the other effects in the
    model, or the overall coefficient scale, "scale of all coefficients") *and*
    that correlation leaves it poorly determined: its distance from "absent" is
    under Z_SEPARATE standard errors (the standard errors of the full covariance
    already carry the correlation: a parameter still 10 sigma from absent with the
    partner free is told apart from it by these data).
    """
    std = _significance_std(fit)
    null = dict(zip(effect.param_names, effect.null_values))
    corr = np.asarray(fit.correlation, float)
    names = list(fit.param_names)
    free = np.asarray(fit.free, bool)
    mine = {n for n, _ in _effect_param_names(fit, effect)}
    others = [n for e in effects_in_model if e.id != effect.id for n, _ in _effect_param_names(fit, e)]
    partners = [n for n in list(COEFF_NAMES) + others if n in names]
    out = []
    for n, short in _effect_param_names(fit, effect):
        if short.split("@")[0] not in effect.key_params:
            continue
        i = names.index(n)
        if not free[i]:
            continue
        best = ("", 0.0)
        for m in partners:
            j = names.index(m)
            if m in mine or not free[j]:
                continue
            if abs(corr[i, j]) > abs(best[1]):
                best = (m, float(corr[i, j]))
        rs = _scale_correlation(fit, i)
        if abs(rs) > abs(best[1]):
            best = ("scale of all coefficients", rs)
        z = abs(float(fit.estimate[i]) - null[short.split("@")[0]]) / std[i] if std[i] > 0 else 0.0
        if abs(best[1]) > CONFOUNDED_R and not z >= Z_SEPARATE:
            out.append((n, best[0], best[1]))
    # A parameter of every drop (aircraft motion, ejection, camera speed) can be confounded
    # in its mean over the drops with a coefficient all drops share, although each drop's
    # own value is not: test the mean as one more combination.
    if not effect.shared and len({n.split("@")[1] for n in mine if "@" in n}) > 1:
        C = np.asarray(fit.covariance, float)
        alt = getattr(fit, "covariance_alt", None)
        for base in effect.key_params:
            idx = [names.index(n) for n, short in _effect_param_names(fit, effect)
                   if short.split("@")[0] == base and free[names.index(n)]]
            if len(idx) < 2:
                continue
            a = np.zeros(len(names))
            a[idx] = 1.0 / len(idx)
            var = float(a @ C @ a)
            if alt is not None:
                var = max(var, float(a @ np.asarray(alt, float) @ a))
            if not var > 0:
                continue
            z = abs(float(a @ fit.estimate) - null[base]) / math.sqrt(var)
            best = ("", 0.0)
            for m in partners:
                j = names.index(m)
                if m in mine or not free[j] or C[j, j] <= 0:
                    continue
                r = float(a @ C[:, j]) / math.sqrt(float(a @ C @ a) * C[j, j])
                if abs(r) > abs(best[1]):
                    best = (m, r)
            if abs(best[1]) > CONFOUNDED_R and not z >= Z_SEPARATE:
                out.append((f"{effect.id}.{base} (mean over drops)", best[0], best[1]))
    return out


# A plausible size of an effect "could hide" when it lies within this many standard errors of the
# estimate: its profile (in the quadratic approximation of the fit's covariance) rises by less than
# 4 in -2 ln L there, which no information criterion could tell from the estimate.
Z_FLAT = 2.0


def absorbed_by_coefficients(fit, effect: Effect, effects_in_model: Sequence[Effect]) -> tuple:
    """(parameter, partner, r, low, high) for each of ``effect``'s parameters with a plausible range
    (``effect.plausible``) that the coefficients can absorb on these data.

    Absorbed: the parameter is correlated beyond CONFOUNDED_R with a coefficient (or another effect,
    or the overall coefficient scale) as :func:`confounding` judges it, or its profile is flat over the
    plausible range: the far end of the range from the estimate lies within Z_FLAT standard errors
    (the larger of the white and coloured-residual ones). The partner reported is the coefficient
    (or the scale) most correlated with the parameter. An effect whose whole plausible range is
    ruled out by the data (a clean drop on which the camera speed is determined to a fraction of a
    frame per second) is not absorbed.
    """
    if not effect.plausible:
        return ()
    std = _significance_std(fit)
    corr = np.asarray(fit.correlation, float)
    names = list(fit.param_names)
    free = np.asarray(fit.free, bool)
    # (the coefficients' partners only: another effect's parameter is that effect's confounding, judged
    # when it is tested)
    conf = {a: (b, r) for a, b, r in confounding(fit, effect, effects_in_model)
            if b in COEFF_NAMES or b == "scale of all coefficients"}
    partners = [n for n in COEFF_NAMES if n in names]
    out = []
    for full, short in _effect_param_names(fit, effect):
        base = short.split("@")[0]
        rng = next(((lo, hi) for n, lo, hi in effect.plausible if n == base), None)
        if rng is None:
            continue
        i = names.index(full)
        if not free[i] or not (std[i] > 0 and math.isfinite(std[i])):
            continue
        v = float(fit.estimate[i])
        far = max(abs(v - rng[0]), abs(v - rng[1]))
        flat = far < Z_FLAT * float(std[i])
        if full in conf:
            partner, r = conf[full]
        else:
            partner, r = "", 0.0
            for m in partners:
                j = names.index(m)
                if free[j] and abs(corr[i, j]) > abs(r):
                    partner, r = m, float(corr[i, j])
            rs = _scale_correlation(fit, i)
            if abs(rs) > abs(r):
                partner, r = "scale of all coefficients", rs
        if full in conf or flat:
            out.append((full, partner, float(r), float(rng[0]), float(rng[1])))
    return tuple(out)


def _separating(eid: str) -> str:
    text = SEPARATING_MEASUREMENT.get(eid, "an independent measurement")
    return text[:1].upper() + text[1:]


def _confounded_group(t, verb: str) -> dict:
    ids = [t.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in t.confounded_with))
    pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in t.confounded_with)
    return {"ids": ids, "text": (f"{t.id} {verb} (delta AICc = {t.delta_aicc:.1f}) but {pairs}: the data cannot "
                                 f"separate them; {SEPARATING_MEASUREMENT.get(t.id, 'an independent measurement')} "
                                 "would.")}


def _partner_label(partner: str) -> str:
    if partner == "scale of all coefficients" or partner in COEFF_NAMES:
        return partner
    return partner.split(".")[0]


def _start_with(current_fit, effect: Effect, guess: Sequence[float], drops: Sequence):
    """current_fit's effect parameters (by name) plus ``effect``'s set to ``guess`` (every drop when
    per drop); the coefficients and release states are left out, so that the fitter starts them
    afresh (equation-error) instead of from the fit that has absorbed part of the effect."""
    keep = [i for i, n in enumerate(current_fit.param_names) if "." in n.split("@")[0]]
    names = [current_fit.param_names[i] for i in keep]
    values = [float(current_fit.estimate[i]) for i in keep]
    for n, g in zip(effect.param_names, guess):
        keys = [f"{effect.id}.{n}"] if effect.shared else [f"{effect.id}.{n}@{d.name}" for d in drops]
        for k in keys:
            if k in names:
                values[names.index(k)] = float(g)
            else:
                names.append(k)
                values.append(float(g))
    return dict(zip(names, values))


def _ejection_start(effect: Effect, drops: Sequence) -> list[float] | None:
    """Each drop's release rates read off the film: w0 = dz/dt and q0 = dtheta/dt at release.

    The baseline model starts every drop with w = q = 0, and its coefficients bend to
    mimic an ejector's impulse; from that fit, and from a fixed guess, the refit can
    stay in the basin of "no impulse". The smoothing polynomials of the measured
    z and theta (the seed's smoothing step) give the rates at release directly: a
    start in the right basin whatever the impulse, per drop, clipped to the bounds.
    """
    from dropfilm.identify.equation import smooth_drop
    out = []
    for d in drops:
        try:
            sm = smooth_drop(d)
        except (ValueError, np.linalg.LinAlgError):
            return None
        U, l = d.cfg.flight.airspeed_m_s, d.cfg.store.length_m
        tau0 = float(np.min(d.tau))
        w0 = float(sm["zeta"](tau0, 1)) * U                     # dzeta/dtau * U = dz/dt
        q0 = math.degrees(float(sm["theta"](tau0, 1)) * U / l)  # dtheta/dtau * U / l, deg/s
        for v, lo, hi in zip((w0, q0), effect.lower, effect.upper):
            out.append(float(np.clip(v, lo, hi)) if math.isfinite(v) else 0.0)
    return out


# Per-drop starting guesses read from the data, by effect id: a list of every drop's
# parameter values in drop order (the effect's parameters for drop 0, then drop 1, ...).
DATA_STARTS = {"ejection": _ejection_start}


def _start_with_per_drop(current_fit, effect: Effect, values: Sequence[float], drops: Sequence):
    """As :func:`_start_with`, with each drop's own guess (``values`` in drop order)."""
    start = _start_with(current_fit, effect, effect.guess, drops)
    k = len(effect.param_names)
    for i, d in enumerate(drops):
        for j, n in enumerate(effect.param_names):
            start[f"{effect.id}.{n}@{d.name}"] = float(values[i * k + j])
    return start


def _coefficients_at_rate(drops: Sequence, k: float) -> dict:
    """Equation-error coefficients of the drops re-timed t_true = k t_nominal (a camera speed start).

    A fresh start's coefficients come from the seed's smoothing method on the film's
    nominal times; if the camera really ran at N/k, every derivative is off by k or
    k^2 and the output-error fit can start beyond a cliff (the model tumbles). Started
    from the coefficients of the re-timed film, it starts where that camera speed
    puts them. Empty if the equation-error fit fails.
    """
    from dropfilm.identify.equation import equation_error
    timed = []
    for d in drops:
        U = d.cfg.flight.airspeed_m_s
        t = np.asarray(d.t_s, float)
        timed.append(dataclasses.replace(d, t_s=k * t, x_m=np.asarray(d.x_m, float) - U * t + U * k * t))
    try:
        ee = equation_error(timed, resimulate=False, quiet=True)
    except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError):
        return {}
    return {n: float(v) for n, v in zip(COEFF_NAMES, ee.estimate[:13])}


def _projection_start(drops: Sequence, fit, current_effects: Sequence[Effect], effect: Effect,
                      noise: dict) -> tuple[dict, bool] | None:
    """A start from the located residual: the residual projected on the effect's sensitivities.

    At the model without ``effect`` (``fit``, the effect added at "absent", which
    reproduces that model exactly), the sensitivities of every drop's x, z and theta
    to each free parameter are taken by forward differences, and the residual
    (measured - simulated, in noise-floor units) is regressed on all of them at once:
    one Gauss-Newton step, in which the coefficients take up what they can and the
    effect's parameters the rest. Those are the values the effect's fit starts from
    (clipped to its bounds; a parameter the residual cannot feel at "absent", such as
    the interference's decay length while its increments are zero, keeps its guess),
    with the coefficients and release states of the same step. Unlike a fixed guess
    this start follows the film: a drop released in a pull-up starts with the pitch
    rate its theta residual shows. Returns (start, whether it fits better than the warm
    start, the working model with the effect at its guess), or None when ``fit`` carries
    no per-frame record (a stand-in fitter) or the step cannot be taken.
    """
    from dropfilm.aero import cl_regressors, cm_regressors
    from dropfilm.identify.output import FD_STEP, _Model
    try:
        a = np.concatenate([np.asarray(pf["alpha_deg"], float) for pf in fit.per_frame])
        q = np.concatenate([np.asarray(pf["alpha_dot"], float) for pf in fit.per_frame])
    except (AttributeError, TypeError, KeyError, ValueError):
        return None
    ok = np.isfinite(a) & np.isfinite(q)
    if not np.any(ok):
        return None
    X = np.concatenate([cl_regressors(a[ok], q[ok]), cm_regressors(a[ok], q[ok])], axis=1)
    effects = ordered(list(current_effects) + [effect])
    model = _Model(drops, effects, np.sqrt(np.mean(X**2, axis=0)))
    values = dict(zip(fit.param_names, np.asarray(fit.estimate, float)))
    theta = np.array([values.get(n, math.nan) for n in model.names], float)
    mine = [i for i, p in enumerate(model.params) if p.kind == "effect" and effects[p.effect] is effect]
    for i in mine:
        theta[i] = effect.null_values[model.params[i].index]
    if not np.all(np.isfinite(theta)):
        return None
    steps = np.array([p.scale * FD_STEP for p in model.params])
    for i in mine:        # a step into the bounds (drag and the ejector's w0 start at their lower bound)
        p = model.params[i]
        if theta[i] + steps[i] > p.upper:
            steps[i] = -steps[i]
    members, where = [], []
    for d in range(len(drops)):
        members.append((d, theta))
        where.append((d, -1))
        for i in range(len(theta)):
            if model.affects(i, d):
                tp = theta.copy()
                tp[i] += steps[i]
                members.append((d, tp))
                where.append((d, i))
    # (a perturbed member that tumbles or stiffens is integrated alone and gives no sensitivity; the
    # integrator's numerical warnings about it are not news)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sims = model.simulate(members, split=True)
    sig = np.array([noise[c] for c in CHANNELS])[:, None]
    rows, r_all = [], []
    base = {}
    for k, (d, i) in enumerate(where):
        if i < 0:
            base[d] = np.stack([sims[k][c] for c in CHANNELS])
    for d, drop in enumerate(drops):
        meas = np.stack([np.asarray(getattr(drop, c), float) for c in CHANNELS])
        r_all.append(((meas - base[d]) / sig).ravel())
        rows.append(np.zeros((base[d].size, len(theta))))
    for k, (d, i) in enumerate(where):
        if i >= 0:
            rows[d][:, i] = ((np.stack([sims[k][c] for c in CHANNELS]) - base[d]) / sig / steps[i]).ravel()
    J, r = np.concatenate(rows), np.concatenate(r_all)
    if not np.all(np.isfinite(r)):
        return None
    # a parameter whose perturbation does not reach every frame gives no sensitivity: left out of the step
    usable = np.all(np.isfinite(J), axis=0)
    J = np.where(usable[None, :], J, 0.0)
    norm = np.linalg.norm(J, axis=0)
    felt = usable & (norm > 1e-6 * max(float(norm.max()), 1e-300))
    for i in mine:      # a parameter that is not key (the pivot: nothing without a pitch rate) keeps its guess
        if effect.param_names[model.params[i].index] not in effect.key_params:
            felt[i] = False
    Js = J[:, felt] / norm[felt]
    try:
        sol, *_ = np.linalg.lstsq(Js, r, rcond=1e-8)
    except np.linalg.LinAlgError:
        return None
    delta = np.zeros(len(theta))
    delta[np.flatnonzero(felt)] = sol / norm[felt]
    new = theta + delta
    for i in mine:
        p = model.params[i]
        new[i] = float(np.clip(new[i], p.lower, p.upper)) if felt[i] else float(effect.guess[p.index])
    if not np.all(np.isfinite(new)):
        return None
    # Is the step's start better than the warm one (the working model, the effect at its guess)? Each
    # simulated once, in noise-floor units; a start that does not reach every frame is the worse.
    warm = theta.copy()
    for i in mine:
        warm[i] = float(effect.guess[model.params[i].index])
    cost = []
    for th in (new, warm):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sims = model.simulate([(d, th) for d in range(len(drops))])
        total = 0.0
        for d, drop in enumerate(drops):
            meas = np.stack([np.asarray(getattr(drop, c), float) for c in CHANNELS])
            res = (meas - np.stack([sims[d][c] for c in CHANNELS])) / sig
            total += float(np.sum(res**2)) if np.all(np.isfinite(res)) else math.inf
        cost.append(total)
    return dict(zip(model.names, (float(v) for v in new))), bool(cost[0] < cost[1])


# Beyond this excess of -2 ln L over the model it nests (noise-floor weights, each channel
# at its effective sample size, as in delta AICc), a refit has ended worse than the model it
# contains, which a minimiser that worked cannot do: the fit failed. One unit is well above
# the minimiser's stopping tolerance (ftol 1e-6 of a cost of ~N/2) and the noise refinement's
# re-weighting of a converged fit.
NESTED_TOLERANCE = 1.0


def nested_excess(fit, reference, drops: Sequence, noise: dict) -> float:
    """-2 ln L of ``fit`` minus that of ``reference`` (the model it nests), as in :func:`_delta_aicc`
    without the penalty: > 0 where the refit fits worse than the model it contains."""
    w1, n = _channel_ssr(fit, drops, noise)
    w0, _ = _channel_ssr(reference, drops, noise)
    if not all(w0[c] > 0 and w1[c] > 0 for c in CHANNELS):
        return math.inf
    frac = effective_fraction(fit, drops, noise)
    return float(sum(frac[c] * n[c] * math.log(w1[c] / w0[c]) for c in CHANNELS))


def _reaches(fit, drops: Sequence, noise: dict) -> bool:
    cost, n = weighted_ssr(fit, drops, noise)
    return math.isfinite(cost) and n >= len(CHANNELS) * sum(len(d) for d in drops)


def _absent(effect: Effect) -> tuple[float, ...]:
    """The effect's parameters at "absent": its key parameters at their null values, the others
    (an interference decay length, the aircraft's pivot: meaningless then) at their guesses."""
    return tuple(float(n) if name in effect.key_params else float(g)
                 for name, n, g in zip(effect.param_names, effect.null_values, effect.guess))


def _fit_from_starts(drops, fit_fn, effects, current_fit, effect: Effect, noise: dict, current_effects=()):
    """Refit with ``effect``: a global stage of starts, a local fit from each.

    Returns (best fit, reference, note, the best fit's -2 ln L excess over the reference).

    The first fits: from the working model with the effect at its guess (warm), or from
    the located residual projected on the effect's sensitivities
    (:func:`_projection_start`) where that start fits better; from each of the
    effect's ``starts`` with the coefficients started afresh; and from a start read
    off the film (:data:`DATA_STARTS`). The lowest weighted sum of squares that
    reaches every frame is kept.

    The reference is the model without ``effect`` to compare it with: ``current_fit``,
    or, when the best fit came from a fresh start, the current model refitted from
    that fit's coefficients (without the effect) if that is better: a fresh start may
    find a better optimum of the coefficients alone, which is no evidence for the effect.

    A best fit that ends worse than its reference (beyond :data:`NESTED_TOLERANCE`) has
    failed, which a model containing the reference cannot do where its minimiser worked.
    It is then retried from the starts not yet fitted (the other of warm and projected,
    the effect's ``grid`` with fresh coefficients) and last from the reference itself
    with the effect at "absent" (:func:`_absent`), the reference's noise held. If it still ends worse, ``note`` says so (else it is
    empty), and the caller reports the candidate as failed, not as evidence either way.
    """
    data = DATA_STARTS[effect.id](effect, drops) if effect.id in DATA_STARTS and not effect.shared else None
    proj = _projection_start(drops, current_fit, current_effects, effect, noise)
    first: list = [current_fit]                # (warm-derived starts: no fresh-start reference needed)
    later: list = []
    if proj is not None:
        if proj[1]:
            first, later = [proj[0]], [current_fit]
        else:
            later = [proj[0]]
    n_warm = len(first)
    for g in effect.starts:
        st = _start_with(current_fit, effect, g, drops)
        if getattr(effect, "nominal_hz", None):
            st.update(_coefficients_at_rate(drops, float(effect.nominal_hz) / float(g[0])))
        first.append(st)
    if data is not None:
        first.append(_start_with_per_drop(current_fit, effect, data, drops))
    grid = [_start_with(current_fit, effect, g, drops) for g in effect.grid]
    tried = 0
    errors: list = []
    best, best_cost, best_fresh = None, math.inf, False

    def fit_all(starts, fresh_from):
        nonlocal best, best_cost, best_fresh, tried
        for k, start in enumerate(starts):
            tried += 1
            try:
                fit = fit_fn(drops, effects=effects, start=start)
            except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError) as exc:
                log.debug("diagnose: %s's refit from a start failed: %s", effect.id, exc)
                errors.append(exc)
                continue
            # (a model that does not reach every frame is no fit: its SSR skips them)
            cost = weighted_ssr(fit, drops, noise)[0] if _reaches(fit, drops, noise) else math.inf
            if cost < best_cost or best is None:
                best, best_cost, best_fresh = fit, cost, k >= fresh_from

    def reference_for(fit, fresh):
        ref = current_fit
        if fresh:
            values = {n: float(v) for n, v in zip(fit.param_names, fit.estimate)
                      if not n.split("@")[0].startswith(effect.id + ".")}
            try:
                alt = fit_fn(drops, effects=list(current_effects), start=values)
            except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError) as exc:
                log.debug("diagnose: refit of the current model from %s's start failed: %s", effect.id, exc)
                alt = None
            if alt is not None and _reaches(alt, drops, noise) and \
                    weighted_ssr(alt, drops, noise)[0] < weighted_ssr(current_fit, drops, noise)[0]:
                ref = alt
        return ref

    def excess_of(fit, ref):
        return nested_excess(fit, ref, drops, noise) if fit is not None and _reaches(fit, drops, noise) else math.inf

    fit_all(first, n_warm)
    if best is None:
        fit_all(later + grid, len(later))
    if best is None:
        raise errors[-1] if errors else RuntimeError(f"no start of {effect.id}'s refit could be fitted")
    reference = reference_for(best, best_fresh)
    excess = excess_of(best, reference)
    if not excess <= NESTED_TOLERANCE and (later or grid):
        # the retry: the global stage's other starts
        fit_all(later + grid, len(later))
        reference = reference_for(best, best_fresh)
        excess = excess_of(best, reference)
    if not excess <= NESTED_TOLERANCE:
        # last, from the nested model itself, the effect at "absent" (which reproduces the reference exactly,
        # so that the minimiser can only go down from there)
        at_null = {n: float(v) for n, v in zip(reference.param_names, reference.estimate)}
        at_null.update({k: v for k, v in _start_with(reference, effect, _absent(effect), drops).items()
                        if k.split("@")[0].startswith(effect.id + ".")})
        tried += 1
        try:
            if fit_fn is _default_fit and getattr(reference, "noise", None):
                # with the reference's noise held (not re-estimated), the refit minimises the cost the
                # reference minimised, from the reference itself: it can only go down (the refinement
                # re-weights the channels by the new residuals, which can move the fit off the reference's
                # optimum in the diagnosis's own weights: apparent-mass on seed 0 of the drag film study,
                # +21 in -2 ln L refined, -0.01 held)
                fit = _default_fit(drops, effects=effects, start=at_null, noise=reference, refine_noise=False)
            else:
                fit = fit_fn(drops, effects=effects, start=at_null)
        except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError, InputError) as exc:
            log.debug("diagnose: %s's refit from the nested model failed: %s", effect.id, exc)
            fit = None
        e2 = excess_of(fit, reference)
        if e2 < excess:
            best, excess = fit, e2
    note = ""
    if not excess <= NESTED_TOLERANCE:
        note = (f"the refit ended worse than the model without {effect.id} from all {tried} starts "
                + (f"(-2 ln L {excess:+.1f})" if math.isfinite(excess) else "(no start reaches every frame)")
                + ": the fit failed, which is no evidence either way")
    return best, reference, note, excess


def _test_candidate(drops, fit_fn, current_effects, current_fit, current_aicc, effect, noise, rnd) -> tuple:
    """Refit with ``effect`` added; returns (CandidateTest, fit or None)."""
    effects = ordered(list(current_effects) + [effect])
    units = dict(zip(effect.param_names, effect.units))
    try:
        fit, reference, failed, excess = _fit_from_starts(drops, fit_fn, effects, current_fit, effect, noise,
                                                          current_effects)
    except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        log.warning("diagnose: refit with %s failed: %s", effect.id, exc)
        return CandidateTest(id=effect.id, name=effect.name, explanation=effect.explanation, round=rnd,
                             parameters={}, std_errors={}, units=units, delta_aicc=math.nan, aicc=math.nan,
                             z=math.nan, rms={}, significant=False, confounded_with=(),
                             failed=str(exc).splitlines()[0] if str(exc) else type(exc).__name__), None
    wssr, n = weighted_ssr(fit, drops, noise)
    a = aicc(wssr, n, _n_free(fit))
    names = list(fit.param_names)
    std = _significance_std(fit)
    params, errs, zs = {}, {}, []
    null = dict(zip(effect.param_names, effect.null_values))
    for full, short in _effect_param_names(fit, effect):
        i = names.index(full)
        v, s = float(fit.estimate[i]), float(std[i])
        params[short], errs[short] = v, s
        base = short.split("@")[0]
        if base in effect.key_params and s > 0 and math.isfinite(s):
            zs.append(abs(v - null[base]) / s)
    z = max(zs) if zs else 0.0
    delta = _delta_aicc(fit, reference, drops, noise)
    conf = tuple(confounding(fit, effect, effects))
    significant = bool(delta < DELTA_AICC and z > Z_MIN) and not failed
    absorbed = () if failed else absorbed_by_coefficients(fit, effect, effects)
    test = CandidateTest(id=effect.id, name=effect.name, explanation=effect.explanation, round=rnd,
                         parameters=params, std_errors=errs, units=units, delta_aicc=delta, aicc=a, z=z,
                         rms=channel_rms(fit, drops), significant=significant and not conf,
                         confounded_with=conf, failed=failed, absorbed=absorbed, nested_excess=excess)
    return test, (None if failed else fit)


def _fmt(v: float, s: float) -> str:
    if not (math.isfinite(s) and s > 0):
        return f"{v:.3g}"
    digits = max(0, -int(math.floor(math.log10(s))) + 1)
    return f"{v:.{digits}f} +- {s:.{digits}f}"


def _summary_value(test: CandidateTest) -> str:
    """"C_D = 0.29 +- 0.02" style text for a candidate's key parameters; a parameter of every drop
    (``name@drop``) as its mean and spread (standard deviation) over the drops, then each drop's."""
    parts = []
    for base in dict.fromkeys(k.split("@")[0] for k in test.parameters):
        keys = [k for k in test.parameters if k.split("@")[0] == base]
        vals = np.array([test.parameters[k] for k in keys])
        errs = np.array([test.std_errors[k] for k in keys])
        if len(keys) == 1:
            parts.append(f"{base} = {_fmt(vals[0], errs[0])}")
        else:
            spread = float(np.std(vals, ddof=1))
            mean_err = float(np.sqrt(np.sum(errs**2))) / len(keys)
            parts.append(f"{base} = {_fmt(float(np.mean(vals)), mean_err)} mean over {len(keys)} drops, spread "
                         f"{spread:.3g} (" + ", ".join(f"{k.split('@', 1)[1]} {_fmt(v, e)}"
                                                        for k, v, e in zip(keys, vals, errs)) + ")")
    return "; ".join(parts)


def _rms_words(rms: dict, c: str) -> str:
    scale, unit = (1000.0, "mm") if CHANNEL_UNITS[c] == "m" else (1.0, "deg")
    return f"{rms[c] * scale:.2g} {unit}"


# The candidates of a round are independent refits of the same model (each several seconds to a
# minute of output-error fitting), so they run in worker processes (``spawn``: a fresh interpreter,
# no threads or locks inherited) when there are cores for them; the results are the same as in
# one process, bit for bit, and come back in the catalog's order.
DIAGNOSE_WORKERS: int | None = None        # None: the CPU count


def _pool_for(fit_fn, drops, workers: int | None, n_tasks: int):
    """A process pool for a round's candidate refits, or None where they run in this process
    (one worker, one task, a fit function or data that cannot be sent to another process, or this
    process itself a one-core worker of a pool: :data:`dropfilm.workers.IN_WORKER`)."""
    if workers is None:
        workers = 1 if worker_state.IN_WORKER else (DIAGNOSE_WORKERS or os.cpu_count() or 1)
    n = min(int(workers), n_tasks)
    if n < 2:
        return None
    try:
        pickle.dumps((fit_fn, drops))
    except (pickle.PicklingError, AttributeError, TypeError):
        log.debug("diagnose: the fit function or the drops cannot be pickled; candidates run in this process")
        return None
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_single_thread,
                               initargs=worker_state.pool_initargs(worker_state.log_setup()))


def _cost_order(effect: Effect) -> int:
    """How many fits a candidate's test makes (its starts): the longest are submitted first."""
    return len(effect.starts) + (1 if effect.id in DATA_STARTS else 0)


def _refit_candidates(pool, args: list, effects: list) -> tuple[list, object]:
    """``_test_candidate(*a)`` for each of a round's ``args``, in order: in ``pool``'s workers (the
    candidates with the most starts submitted first) when there are two or more, else here.
    Returns the results and the pool to use next (None once its workers have failed)."""
    if pool is not None and len(args) > 1:
        order = sorted(range(len(args)), key=lambda i: -_cost_order(effects[i]))
        try:
            futures = {i: pool.submit(_test_candidate, *args[i]) for i in order}
            return [futures[i].result() for i in range(len(args))], pool
        except BrokenProcessPool as exc:
            # e.g. a script without the ``if __name__ == "__main__":`` guard that ``spawn`` needs
            log.warning("diagnose: the worker processes failed (%s); the candidates are refitted in "
                        "this process", exc)
            pool = None
    return [_test_candidate(*a) for a in args], pool


def diagnose(drops: Sequence, *, candidates: Sequence[Effect] | None = None, fit: FitFunction | None = None,
             baseline=None, max_rounds: int = 4, workers: int | None = None) -> Diagnosis:
    """Locate the model's mismatch with the film and test the candidate effects.

    Parameters
    ----------
    drops : the drops (``dropfilm.identify.Drop``) of one pooled identification.
    candidates : effects to test; default the modelled effects of
        :func:`dropfilm.effects.catalog` for the first drop's film (apparent mass
        referred to the baseline fit's C_M).
    fit : ``fit(drops, effects=..., start=...) -> Identification``; default
        :func:`dropfilm.identify.output_error`.
    baseline : an already computed baseline fit (no effects), to save one fit.
    max_rounds : at most this many effects join the model.
    workers : processes for each round's candidate refits (default :data:`DIAGNOSE_WORKERS`,
        the CPU count; 1: all in this process). The result does not depend on it.

    Returns
    -------
    :class:`Diagnosis`.
    """
    drops = list(drops)
    if not drops:
        raise InputError("diagnose: no trajectories given")
    fit_fn = fit or _default_fit
    noise = noise_floor(drops)
    for c, v in noise.items():
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{drops[0].source or drops[0].name}: cannot estimate the {c} noise floor "
                             f"(needs runs of 4 consecutive usable frames with varying values)")
    base = baseline if baseline is not None else fit_fn(drops, effects=(), start=None)
    wssr, n = weighted_ssr(base, drops, noise)
    base_aicc = aicc(wssr, n, _n_free(base))
    base_mismatched = inadequate_channels(base, drops, noise)
    base_res = _beyond_noise(analyse_residuals(base, drops, noise), base_mismatched)
    if candidates is None:
        cat = catalog(drops[0].cfg, reference_cm=tuple(np.asarray(base.estimate[6:13], float)))
        candidates = [e for e in cat.values() if e.modelled]
    candidates = [e for e in candidates if e.modelled]

    current_effects: list[Effect] = []
    current_fit, current_aicc = base, base_aicc
    decided: dict[str, CandidateTest] = {}
    selected: list[str] = []
    confounded: list[dict] = []
    rounds = []
    remaining = list(candidates)
    adequate_baseline = not base_mismatched
    pool = _pool_for(fit_fn, drops, workers, len(remaining))     # the rounds after the first retest fewer
    with pool if pool is not None else contextlib.nullcontext():
        for rnd in range(1, max_rounds + 1):
            if not remaining:
                break
            mismatched = base_mismatched if current_fit is base else inadequate_channels(current_fit, drops, noise)
            args = [(drops, fit_fn, list(current_effects), current_fit, current_aicc, e, noise, rnd) for e in remaining]
            results, pool = _refit_candidates(pool, args, remaining)
            tests = []
            fits = {}
            for e, (t, f) in zip(remaining, results):
                tests.append(t)
                fits[e.id] = f
                decided[e.id] = t
            if not mismatched:
                # nothing beyond the noise to explain: the refits are listed for the record, none significant
                tests = [dataclasses.replace(t, significant=False) for t in tests]
                for t in tests:
                    decided[t.id] = t
                rounds.append(tuple(tests))
                break
            rounds.append(tuple(tests))
            # Significant by the criteria, confounded or not: the best one joins the working model.
            strong = [t for t in tests if t.delta_aicc < DELTA_AICC and t.z > Z_MIN and fits[t.id] is not None]
            if not strong:
                break
            best = min(strong, key=lambda t: t.delta_aicc)
            # Rivals: other significant candidates that explain the same mismatch about as well
            # (delta AICc within RIVAL_AICC of the best): the data cannot say which of them it is.
            rivals = [t for t in strong if t.id != best.id and t.delta_aicc - best.delta_aicc < RIVAL_AICC]
            eff = next(e for e in remaining if e.id == best.id)
            current_effects.append(eff)
            current_fit, current_aicc = fits[best.id], best.aicc
            # Later rounds retest only the candidates this round supported at all
            # (delta AICc < 0): one that cannot beat its own penalty alone is not
            # expected to once another effect has taken up part of the residual,
            # and each refit costs a full output-error fit.
            supported = {t.id for t in tests if math.isfinite(t.delta_aicc) and t.delta_aicc < 0}
            remaining = [e for e in remaining if e.id != best.id and e.id in supported]
            for t in rivals:
                confounded.append({"ids": [best.id, t.id], "text": (
                    f"{best.id} and {t.id} explain the same mismatch about equally well (delta AICc "
                    f"{best.delta_aicc:.1f} and {t.delta_aicc:.1f}): these data cannot tell them apart. "
                    f"{_separating(best.id)} or {_separating(t.id)[:1].lower()}{_separating(t.id)[1:]} would.")})
                if t.confounded_with:
                    confounded.append(_confounded_group(t, "would improve the fit"))
            if best.confounded_with:
                ids = [best.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in best.confounded_with))
                pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in best.confounded_with)
                confounded.append({"ids": ids, "text": (
                    f"{best.id} improves the fit (delta AICc = {best.delta_aicc:.1f}) but its parameters are "
                    f"correlated with what the model already fits: {pairs}; these data cannot tell them apart. "
                    f"{SEPARATING_MEASUREMENT.get(best.id, 'An independent measurement')[:1].upper()}"
                    f"{SEPARATING_MEASUREMENT.get(best.id, 'an independent measurement')[1:]} would separate them.")})
            elif not rivals:
                selected.append(best.id)
    # Candidates never significant but confounded in their own test (the round in which
    # they improved the fit most): report the group too.
    strongest: dict[str, CandidateTest] = {}
    for rnd_tests in rounds:
        for t in rnd_tests:
            if math.isfinite(t.delta_aicc) and (t.id not in strongest or t.delta_aicc < strongest[t.id].delta_aicc):
                strongest[t.id] = t
    for t in strongest.values():
        if adequate_baseline:
            break                     # no mismatch: nothing an effect could be confounded in explaining
        if t.id in selected or any(t.id in c["ids"] for c in confounded):
            continue
        if t.confounded_with and t.delta_aicc < DELTA_AICC and not t.failed:
            ids = [t.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in t.confounded_with))
            pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in t.confounded_with)
            confounded.append({"ids": ids, "text": (
                f"{t.id} would improve the fit (delta AICc = {t.delta_aicc:.1f}) but {pairs}: the data cannot "
                f"separate them; {SEPARATING_MEASUREMENT.get(t.id, 'an independent measurement')} would.")})
    # An effect the coefficients can absorb at a plausible size (absorbed_by_coefficients: the camera
    # speed on one drop) is reported confounded even when it is not significant, mismatch or not: a
    # model that fits within the noise is then no evidence that the effect is absent.
    for t in decided.values():
        if not t.absorbed or t.id in selected or any(t.id in c["ids"] for c in confounded):
            continue
        partners = list(dict.fromkeys(_partner_label(p) for _, p, _, _, _ in t.absorbed if p))
        pairs = "; ".join(
            f"{a.split('.', 1)[1]} = {t.parameters.get(a.split('.', 1)[1], math.nan):.4g} +- "
            f"{t.std_errors.get(a.split('.', 1)[1], math.nan):.2g}, plausible {lo:.4g} to {hi:.4g}"
            + (f", correlated with {p} (r = {r:+.3f})" if p else "") for a, p, r, lo, hi in t.absorbed)
        confounded.append({"ids": [t.id] + partners, "text": (
            f"{t.name.capitalize()} ({t.id}) could hide in the coefficients: {pairs}. A size of it in that range "
            f"fits these data about as well as none, the coefficients ({', '.join(partners) or 'all'}) absorbing "
            f"it, so these data cannot say whether it is there. {_separating(t.id)} would separate them.")})

    # An effect in a confounded group is not claimed, even if a later round found it significant.
    selected = [sid for sid in selected if not any(sid in c["ids"] for c in confounded)]
    # The final model holds the claimed effects only: a confounded effect helped the search
    # (its structure was not left for another effect to take) but is not claimed, so it must
    # not move the coefficients reported.
    claimed = [e for e in current_effects if e.id in selected]
    if len(claimed) != len(current_effects):
        if claimed:
            refit = fit_fn(drops, effects=ordered(claimed), start=current_fit)
            current_fit, current_aicc = refit, aicc(*weighted_ssr(refit, drops, noise), _n_free(refit))
        else:
            current_fit, current_aicc = base, base_aicc
        current_effects = claimed
    final_res = (_beyond_noise(analyse_residuals(current_fit, drops, noise),
                               inadequate_channels(current_fit, drops, noise)) if current_effects else base_res)
    final_rms = channel_rms(current_fit, drops)
    base_rms = channel_rms(base, drops)
    length_res = analyse_length(drops)
    length_list = [length_res] if length_res is not None and length_res.structured else []
    mismatches = tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                        "text": r.text()} for r in list(base_res) + length_list if r.structured)
    unexplained = tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                         "shape": r.shape, "text": "located but unexplained: " + r.text()}
                        for r in final_res if r.structured)
    unexplained += tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                          "shape": r.shape, "text": "located but unexplained: " + r.text() + LENGTH_WORDS}
                         for r in length_list)
    finding = _finding(base_res, final_res, decided, selected, confounded, base_rms, final_rms,
                       base_aicc, current_aicc)
    if length_list:
        finding += " The " + length_list[0].text()[4:] + LENGTH_WORDS + "."
    estimates = {e.id: {"parameters": decided[e.id].parameters, "std_errors": decided[e.id].std_errors,
                        "units": decided[e.id].units} for e in current_effects}
    return Diagnosis(
        noise=noise, baseline_rms=base_rms, baseline_aicc=base_aicc, baseline_residuals=tuple(base_res),
        mismatches=mismatches, candidates=tuple(decided[e.id] for e in candidates), rounds=tuple(rounds),
        selected=tuple(selected), confounded=tuple(confounded), unexplained=unexplained,
        final_rms=final_rms, final_aicc=current_aicc, final_residuals=tuple(final_res),
        final_effects=tuple(e.id for e in current_effects), finding=finding, length_residual=length_res,
        baseline_coefficients=dict(base.coefficients), final_coefficients=dict(current_fit.coefficients),
        final_std_errors=dict(current_fit.std_errors), effect_estimates=estimates,
        baseline_fit=base, final_fit=current_fit)


def _finding(base_res, final_res, decided, selected, confounded, base_rms, final_rms, base_aicc, final_aicc) -> str:
    """The one-paragraph finding in plain words."""
    unreached = [CHANNEL_WORDS[c] for c in CHANNELS if not math.isfinite(base_rms.get(c, math.nan))]
    if unreached:
        # (the re-simulation of the identified model leaves frames it cannot reach: it has no residual to read)
        return ("The identified model does not re-simulate the whole drop (no residual in "
                f"{', '.join(unreached)}: the model tumbles or stiffens before the last frames), so its fit is "
                "not trustworthy and no mismatch can be located; a longer drop, or more drops pooled, "
                "would identify it.")
    structured = [r for r in base_res if r.structured]
    if not structured and not selected and not confounded:
        return ("The identified model reproduces the film to within the measurement noise "
                f"(x {_rms_words(base_rms, 'x_m')}, z {_rms_words(base_rms, 'z_m')}, "
                f"theta {_rms_words(base_rms, 'theta_deg')}); no candidate effect is significant.")
    parts = []
    if structured:
        parts.append("; ".join(r.text() for r in structured) + ".")
    else:
        parts.append("No channel's residual stands out from the noise on its own.")
    for sid in selected:
        t = decided[sid]
        worst = max(CHANNELS, key=lambda c: base_rms[c] / max(t.rms.get(c, base_rms[c]), 1e-300))
        parts.append(f"{t.name.capitalize()} ({sid}), {_summary_value(t)}, explains it: {CHANNEL_WORDS[worst]} RMS "
                     f"{_rms_words(base_rms, worst)} -> {_rms_words(t.rms, worst)}, delta AICc = {t.delta_aicc:.0f}.")
    for c in confounded:
        parts.append(c["text"])
    grouped = set(selected) | {i for c in confounded for i in c["ids"]}
    for t in decided.values():
        # a candidate that improved the fit by the AICc criterion but is not claimed: say why, so that a
        # large negative delta AICc beside "not significant" does not read as a contradiction
        if t.id in grouped or not (math.isfinite(t.delta_aicc) and t.delta_aicc < DELTA_AICC):
            continue
        if t.failed:
            why = "its refit failed (" + t.failed + ")"
        elif not structured:
            why = "the model without it already fits every channel to within the noise"
        elif not t.z > Z_MIN:
            why = (f"none of its key parameters lies more than {Z_MIN:g} standard errors from \"absent\" "
                   f"(at most {t.z:.1f}): the improvement is not tied to the effect")
        else:
            why = "another candidate explained the mismatch better first"
        parts.append(f"{t.name.capitalize()} ({t.id}) lowers AICc by {-t.delta_aicc:.0f} but is not claimed: {why}.")
    left = [r for r in final_res if r.structured]
    located = {r.text() for r in structured}
    if not selected and not confounded:
        parts.append("No candidate effect explains it" + (": it is left unexplained." if left else "."))
    elif left:
        same = [CHANNEL_WORDS[r.channel] for r in left if r.text() in located]
        new = [r.text() for r in left if r.text() not in located]
        if new:
            parts.append("Left unexplained: " + "; ".join(new) + ".")
        if same:
            parts.append(f"Left unexplained as located above: the {' and '.join(same)} residual"
                         f"{'s' if len(same) > 1 else ''}.")
    if selected or confounded:
        parts.append(f"Overall AICc {base_aicc:.0f} -> {final_aicc:.0f}.")
    return " ".join(parts)


def per_drop_summary(parameters: dict, units: dict) -> list[str]:
    """One line per parameter fitted per drop (``name@drop``, docs/formats.md): its mean and
    spread (sample standard deviation) over the drops, e.g. "w0_m_s mean 2.01 m/s, spread 0.03 m/s
    over 3 drops". Shared parameters (bare names) give no line."""
    groups: dict[str, list[float]] = {}
    for k, v in parameters.items():
        if "@" in k and v is not None and math.isfinite(float(v)):
            groups.setdefault(k.split("@")[0], []).append(float(v))
    out = []
    for base, vals in groups.items():
        u = units.get(base, "")
        u = "" if u in ("", "-") else " " + u
        spread = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        out.append(f"{base} mean {np.mean(vals):.4g}{u}, spread {spread:.3g}{u} over {len(vals)} "
                   f"drop{'s' if len(vals) > 1 else ''}")
    return out


def diagnose_command(trajectories: Sequence[Path], *, config: Path | None = None, output: Path,
                     workers: int | None = None) -> str:
    """`dropfilm diagnose TRAJ.csv [...] -o diagnosis.json [--workers N]`: returns the text to print."""
    from dropfilm.identify import load_drops
    from dropfilm.trajectory import atomic_write_text
    check_workers(workers)
    drops = load_drops(trajectories, config=config)
    result = diagnose(drops, workers=workers)
    output = Path(output)
    atomic_write_text(output, result.to_json())
    lines = [f"wrote {output}", result.finding]
    if result.selected:
        lines.append("selected: " + ", ".join(result.selected))
    for eid, est in result.effect_estimates.items():
        for line in per_drop_summary(est.get("parameters", {}), est.get("units", {})):
            lines.append(f"  {eid}: {line}")
    for c in result.confounded:
        lines.append("confounded: " + " / ".join(c["ids"]))
    return "\n".join(lines)
