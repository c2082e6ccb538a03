"""Locate the mismatch: each channel's residual against the noise floor, its tests and its shape.

:func:`analyse_residuals` compares the residual (measured - re-simulated) of every channel with
the noise floor, tests it for structure (excess over the noise, Ljung-Box whiteness,
Wald-Wolfowitz runs, linear trend), describes it by projecting it on shape templates and flags
the frames where a smoothed residual stands above the noise; :func:`analyse_length` does the same
for the store's apparent length.
"""

from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np
from scipy import stats

from dropfilm.diagnose.noise import CHANNELS, _floor
from dropfilm.diagnose.records import ChannelResidual
from dropfilm.diagnose.thresholds import FRAME_Z, P_STRUCTURE, SMOOTH_FRAMES

log = logging.getLogger(__name__)

LENGTH = "length_m"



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
