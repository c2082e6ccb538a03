"""Identification of C_L (Eq. 9) and C_M (Eq. 11) from one or several drops.

Public API
----------
``Drop``, ``load_drops(csv_paths, config=None) -> list[Drop]``
    The usable frames of each trajectory.csv with its film.toml (beside the CSV
    unless ``config``); bad input raises :class:`dropfilm.errors.InputError`.
``equation_error(drops, *, cl0=None, criterion="aicc") -> Identification``
    The seed's method (smooth, differentiate, Eqs. 6-8, regress); ``cl0`` holds
    CL0 fixed (Eq. 13 style).
``output_error(drops, *, effects=(), start=None, fix=None) -> Identification``
    Integrate Eq. 5 and fit the coefficients, each drop's release state and the
    effects' parameters to the measured x, z, theta (the default method; see
    :mod:`dropfilm.identify.output` for the parameter names and the hooks).
``PooledModel(drops, effects, visited_rms)``
    output_error's model: the parameters (``.names``, ``.params``), the batched simulation of
    (drop, parameter vector) members through the effects' hooks (``.simulate``) and the
    weighted residuals (``.residual``, by ``.sigma``); for a test's own minimiser of it.
``Identification``, ``ResimCheck``, ``collinearity``
    The records (:mod:`dropfilm.identify.result`).
``identify(drops, method="output-error") -> Identification``
``identify_command(csv_paths, *, config, method, output, per_frame) -> str``
    What ``dropfilm identify`` runs: writes identification.json and the per-frame
    CSV atomically, only after the fit succeeded; returns the summary text.
``make_drops``, ``coefficient_function_errors`` (:mod:`dropfilm.identify.known_truth`)
    Simulated drops with their truth, for tests and benchmarks.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from dropfilm.errors import InputError
from dropfilm.identify.drops import MIN_FRAMES_PER_DROP, MIN_FRAMES_TOTAL, Drop, check_drops, load_drops
from dropfilm.identify.equation import equation_error
from dropfilm.identify.model import PooledModel
from dropfilm.identify.output import output_error
from dropfilm.identify.result import (CHANNELS, NOT_DETERMINED_MARK, Identification, ResimCheck, collinearity,
                                      json_safe)
from dropfilm.trajectory import atomic_write_text, is_stdout

METHODS = ("output-error", "equation-error")


def identify(drops: Sequence[Drop], method: str = "output-error", correlated: bool = False) -> Identification:
    """Run one of :data:`METHODS` on the drops (``correlated``: output-error with the reader's
    per-frame channel correlations, :func:`output_error`)."""
    if method == "output-error":
        return output_error(drops, correlated=correlated)
    if method == "equation-error":
        return equation_error(drops)
    raise InputError(f"identify: unknown method {method!r} (expected {' or '.join(METHODS)})")


def summary_text(ident: Identification, output: Path | None = None) -> str:
    """A few lines for the terminal: method, frames, coefficients, re-simulation deviation."""
    lines = [f"{ident.method}: {len(ident.films)} drop(s), {ident.frames_used} frames"
             + (f" -> {output}" if output else "")]
    c, s = ident.coefficients, ident.std_errors
    det = ident.determination
    nd = set(det["not_determined"])
    lines.append("  C_L: " + "  ".join(f"{k}={c[k]:+.4g}({s[k]:.2g}){'*' if k in nd else ''}" for k in list(c)[:6]))
    lines.append("  C_M: " + "  ".join(f"{k}={c[k]:+.4g}({s[k]:.2g}){'*' if k in nd else ''}" for k in list(c)[6:]))
    if nd:
        lines.append(f"  * {NOT_DETERMINED_MARK} (standard error larger than the coefficient)")
    for r in ident.resim:
        pct = r.percent_of_travel()
        rms = r.rms
        lines.append(f"  re-simulation {r.name}: RMS x {rms['x_m'] * 1e3:.2f} mm, z {rms['z_m'] * 1e3:.2f} mm "
                     f"({pct['z_m']['rms']:.2f} % of travel), theta {rms['theta_deg']:.3f} deg "
                     f"({pct['theta_deg']['rms']:.2f} % of range)")
    return "\n".join(lines)


def identify_command(csv_paths: Sequence[Path], *, config: Path | None = None, method: str = "output-error",
                     output: Path, per_frame: Path | None = None, correlated: bool = False) -> str:
    """``dropfilm identify``: read, fit, then write identification.json and the per-frame CSV.

    Nothing is written unless the identification succeeded (both files are
    written atomically). Returns the summary text for the terminal.
    """
    output = Path(output)
    # (with the JSON on standard output the per-frame CSV is written only where --per-frame names it)
    per_frame = Path(per_frame) if per_frame else (None if is_stdout(output) else
                                                   output.with_name(output.stem + "_per_frame.csv"))
    drops = load_drops(csv_paths, config)
    if correlated and method != "output-error":
        raise InputError("identify: --correlated-errors needs --method output-error")
    if correlated and not any(dr.corr is not None for dr in drops):
        raise InputError(f"{', '.join(dr.source or dr.name for dr in drops)}: --correlated-errors needs the "
                         "columns corr_x_z, corr_x_theta, corr_z_theta (written by dropfilm extract)")
    ident = identify(drops, method, correlated=correlated)
    d = ident.to_dict()
    d["correlated_errors"] = bool(correlated)
    d["sources"] = [dr.source for dr in drops]
    if per_frame is not None:
        atomic_write_text(per_frame, ident.per_frame_csv())
    atomic_write_text(output, json.dumps(json_safe(d), indent=2, allow_nan=False) + "\n")
    return summary_text(ident, output)


__all__ = ["CHANNELS", "Drop", "Identification", "METHODS", "MIN_FRAMES_PER_DROP", "MIN_FRAMES_TOTAL",
           "ResimCheck", "check_drops", "collinearity", "equation_error", "identify", "identify_command",
           "load_drops", "output_error", "summary_text"]
