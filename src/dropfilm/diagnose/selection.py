"""Model selection: weighted residuals, AICc, the significance of a candidate and its confounding.

AICc: with the channels weighted by their noise floors sigma_c (fixed for the whole diagnosis) and
a common unknown scale, -2 ln L = N ln(WSSR/N) + const, so AICc = N ln(WSSR/N) + 2k + 2k(k+1)/(N-k-1),
N the number of measurements and k the number of free parameters (coefficients, initial states,
effect parameters). :func:`_delta_aicc` counts each channel's likelihood term at the effective
sample size of its refit's residuals.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
from scipy import stats

from dropfilm.aero import COEFF_NAMES
from dropfilm.diagnose.noise import CHANNELS
from dropfilm.diagnose.residuals import residuals_of
from dropfilm.diagnose.thresholds import CONFOUNDED_R, P_STRUCTURE, Z_SEPARATE
from dropfilm.effects import Effect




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
    errors (tests/validation/test_diagnose.py, the bundled 640 x 480 films).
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
