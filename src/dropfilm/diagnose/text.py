"""The diagnosis in plain words: the finding, the confounded groups and the per-drop summaries."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dropfilm.aero import COEFF_NAMES
from dropfilm.diagnose.noise import CHANNELS
from dropfilm.diagnose.thresholds import DELTA_AICC, Z_MIN

if TYPE_CHECKING:
    from dropfilm.diagnose.records import CandidateTest

CHANNEL_UNITS = {"x_m": "m", "z_m": "m", "theta_deg": "deg", "length_m": "m"}
SHAPE_WORDS = {
    "t^2": "grows as t^2",
    "drift": "drifts linearly with time",
    "offset": "is a constant offset",
    "step": "steps at release and then stays",
    "separation-decay": "decays with separation from the aircraft",
    "oscillation": "oscillates",
}
CHANNEL_WORDS = {"x_m": "x", "z_m": "z", "theta_deg": "theta", "length_m": "apparent length"}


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


def _separating(eid: str) -> str:
    text = SEPARATING_MEASUREMENT.get(eid, "an independent measurement")
    return text[:1].upper() + text[1:]


def _confounded_group(t: CandidateTest, joined: bool = False) -> dict:
    """The confounded group of a candidate whose key parameters the data cannot separate from their
    partners (``t.confounded_with``): its ids and the sentence that says so. ``joined``: the candidate
    joined the working model (it improves the fit); else it would have improved it."""
    ids = [t.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in t.confounded_with))
    pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in t.confounded_with)
    if joined:
        text = (f"{t.id} improves the fit (delta AICc = {t.delta_aicc:.1f}) but its parameters are correlated "
                f"with what the model already fits: {pairs}; these data cannot tell them apart. "
                f"{_separating(t.id)} would separate them.")
    else:
        text = (f"{t.id} would improve the fit (delta AICc = {t.delta_aicc:.1f}) but {pairs}: the data cannot "
                f"separate them; {SEPARATING_MEASUREMENT.get(t.id, 'an independent measurement')} would.")
    return {"ids": ids, "text": text}


def _rival_group(best: CandidateTest, t: CandidateTest) -> dict:
    """Two significant candidates that explain the same mismatch about equally well."""
    other = _separating(t.id)
    return {"ids": [best.id, t.id], "text": (
        f"{best.id} and {t.id} explain the same mismatch about equally well (delta AICc "
        f"{best.delta_aicc:.1f} and {t.delta_aicc:.1f}): these data cannot tell them apart. "
        f"{_separating(best.id)} or {other[:1].lower()}{other[1:]} would.")}


def _absorbed_group(t: CandidateTest) -> dict:
    """A candidate the coefficients can absorb at a plausible size (``t.absorbed``)."""
    partners = list(dict.fromkeys(_partner_label(p) for _, p, _, _, _ in t.absorbed if p))
    pairs = "; ".join(
        f"{a.split('.', 1)[1]} = {t.parameters.get(a.split('.', 1)[1], math.nan):.4g} +- "
        f"{t.std_errors.get(a.split('.', 1)[1], math.nan):.2g}, plausible {lo:.4g} to {hi:.4g}"
        + (f", correlated with {p} (r = {r:+.3f})" if p else "") for a, p, r, lo, hi in t.absorbed)
    return {"ids": [t.id] + partners, "text": (
        f"{t.name.capitalize()} ({t.id}) could hide in the coefficients: {pairs}. A size of it in that range "
        f"fits these data about as well as none, the coefficients ({', '.join(partners) or 'all'}) absorbing "
        f"it, so these data cannot say whether it is there. {_separating(t.id)} would separate them.")}


def _partner_label(partner: str) -> str:
    if partner == "scale of all coefficients" or partner in COEFF_NAMES:
        return partner
    return partner.split(".")[0]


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
