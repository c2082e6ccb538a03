"""The identification record, the re-simulation check and the collinearity diagnostic.

Written in one place; the CLI and the report read these records and never
recompute them.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from dropfilm.aero import CL_NAMES, CM_NAMES, COEFF_NAMES, PolynomialAero, cl_regressors, cm_regressors
from dropfilm.trajectory import CHANNELS

log = logging.getLogger(__name__)

CL_TERMS = ("1", "alpha", "alpha_dot", "alpha^3", "alpha_dot^3", "alpha^2*alpha_dot")
CM_TERMS = CL_TERMS + ("alpha*alpha_dot^2",)
# Regressor pairs more correlated than this cannot be told apart well by the data.
STRONG_CORRELATION = 0.9
# Condition number (unit-norm columns, Belsley) above which the regression is ill conditioned.
ILL_CONDITIONED = 100.0
# A coefficient whose standard error exceeds its magnitude (relative error over 100 %) is not
# determined by the drops: its sign is not even known at one standard error.
NOT_DETERMINED = 1.0
# ... and one over 25 % is poorly determined (named in the warning, with the range of its errors).
POORLY_DETERMINED = 0.25
NOT_DETERMINED_MARK = "not determined by these drops"


def json_safe(obj):
    """A copy of ``obj`` (dicts, lists, numbers) with NaN/inf replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _num(v):
    """A JSON-safe float: None for None, NaN and inf."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class ResimCheck:
    """One drop re-simulated with the identified model beside its measurements.

    ``measured`` and ``simulated`` map the channels x_m, z_m, theta_deg to arrays
    (n,) at the usable frames; ``travel`` is the range of each measured channel
    (x relative to the aircraft, i.e. x - U t, since U t is not the store's doing).
    """

    name: str
    frame: np.ndarray
    t_s: np.ndarray
    measured: dict
    simulated: dict
    travel: dict
    alpha_deg: np.ndarray
    alpha_dot: np.ndarray
    CL: np.ndarray
    CD: np.ndarray
    CM: np.ndarray

    def deviation(self, channel: str) -> np.ndarray:
        return self.simulated[channel] - self.measured[channel]

    @property
    def rms(self) -> dict:
        """RMS deviation per channel (m, m, deg) over the frames the model reached."""
        out = {}
        for c in CHANNELS:
            d = self.deviation(c)
            d = d[np.isfinite(d)]
            out[c] = float(np.sqrt(np.mean(d**2))) if d.size else math.nan
        return out

    @property
    def max_abs(self) -> dict:
        out = {}
        for c in CHANNELS:
            d = np.abs(self.deviation(c))
            out[c] = float(np.max(d[np.isfinite(d)])) if np.any(np.isfinite(d)) else math.nan
        return out

    @property
    def frames_reached(self) -> int:
        """Frames at which the re-simulation is defined (it stops if the store tumbles)."""
        return int(np.sum(np.isfinite(self.simulated["z_m"])))

    def percent_of_travel(self) -> dict:
        """RMS and max deviation as a percentage of each channel's travel."""
        rms, mx = self.rms, self.max_abs
        out = {}
        for c in CHANNELS:
            tr = self.travel[c]
            out[c] = {"rms": 100 * rms[c] / tr if tr > 0 else math.nan,
                      "max": 100 * mx[c] / tr if tr > 0 else math.nan}
        return out

    def to_dict(self) -> dict:
        pct = self.percent_of_travel()
        return {"film": self.name, "frames": len(self.frame), "frames_reached": self.frames_reached,
                "rms": {c: _num(v) for c, v in self.rms.items()},
                "max": {c: _num(v) for c, v in self.max_abs.items()},
                "travel": {c: _num(v) for c, v in self.travel.items()},
                "percent_of_travel": {c: {k: _num(v) for k, v in d.items()} for c, d in pct.items()}}


def resim_check(drop, x_m, z_m, theta_deg, alpha_deg, alpha_dot, CL, CD, CM) -> ResimCheck:
    """Build a :class:`ResimCheck` from a drop and the simulated arrays at its frames."""
    U = drop.cfg.flight.airspeed_m_s
    measured = {"x_m": drop.x_m, "z_m": drop.z_m, "theta_deg": drop.theta_deg}
    simulated = {"x_m": np.asarray(x_m, float), "z_m": np.asarray(z_m, float),
                 "theta_deg": np.asarray(theta_deg, float)}
    travel = {"x_m": float(np.ptp(drop.x_m - U * drop.t_s)), "z_m": float(np.ptp(drop.z_m)),
              "theta_deg": float(np.ptp(drop.theta_deg))}
    return ResimCheck(name=drop.name, frame=drop.frame, t_s=drop.t_s, measured=measured,
                      simulated=simulated, travel=travel, alpha_deg=np.asarray(alpha_deg, float),
                      alpha_dot=np.asarray(alpha_dot, float), CL=np.asarray(CL, float),
                      CD=np.asarray(CD, float), CM=np.asarray(CM, float))


def _collinearity_of(X: np.ndarray, terms: tuple[str, ...]) -> dict:
    if X.shape[0] < 2:
        return {"condition_number": math.nan, "correlations": {}, "strong": []}
    norms = np.linalg.norm(X, axis=0)
    norms[norms == 0] = 1.0
    cond = float(np.linalg.cond(X / norms))
    corr = {}
    strong = []
    for i in range(1, X.shape[1]):
        for j in range(i + 1, X.shape[1]):
            a, b = X[:, i] - X[:, i].mean(), X[:, j] - X[:, j].mean()
            den = np.linalg.norm(a) * np.linalg.norm(b)
            r = float(a @ b / den) if den > 0 else math.nan
            corr[f"{terms[i]}|{terms[j]}"] = r
            if abs(r) > STRONG_CORRELATION:
                strong.append({"terms": [terms[i], terms[j]], "r": r})
    return {"condition_number": cond, "correlations": corr, "strong": strong}


def collinearity(alpha_deg, alpha_dot, *, warn: bool = True, label: str = "") -> dict:
    """Collinearity of the regressors of Eqs. 9 and 11 at the visited (alpha, alpha-dot).

    Returns a dict ``{"cl": {...}, "cm": {...}, "warnings": [...]}``; each part
    holds the condition number of the regressor matrix with unit-norm columns and
    the pairwise correlation of the non-constant regressors. A condition number
    above 100 or a correlation beyond +-0.9 means the data cannot separate those
    terms well; it is logged as a warning (when ``warn``) and listed.
    """
    a = np.asarray(alpha_deg, float).ravel()
    q = np.asarray(alpha_dot, float).ravel()
    ok = np.isfinite(a) & np.isfinite(q)
    out = {"cl": _collinearity_of(cl_regressors(a[ok], q[ok]), CL_TERMS),
           "cm": _collinearity_of(cm_regressors(a[ok], q[ok]), CM_TERMS)}
    warnings = []
    for part, what in (("cl", "C_L (Eq. 9)"), ("cm", "C_M (Eq. 11)")):
        d = out[part]
        if d["condition_number"] > ILL_CONDITIONED:
            warnings.append(f"{what}: regressor condition number {d['condition_number']:.0f}")
        for s in d["strong"]:
            warnings.append(f"{what}: {s['terms'][0]} and {s['terms'][1]} correlated (r = {s['r']:+.3f})")
    if warn:
        # (the identifications pass warn=False and say one sentence of what this means for the
        # coefficients instead: Identification.determination)
        for part, what in (("cl", "C_L (Eq. 9)"), ("cm", "C_M (Eq. 11)")):
            d = out[part]
            pairs = ", ".join(f"{s['terms'][0]}~{s['terms'][1]} ({s['r']:+.2f})" for s in d["strong"])
            if (d["condition_number"] > ILL_CONDITIONED) or pairs:
                log.warning("%scollinear regressors in %s: condition number %.0f%s; the data cannot "
                            "separate these terms well", f"{label}: " if label else "", what,
                            d["condition_number"], f"; correlated: {pairs}" if pairs else "")
    out["warnings"] = warnings
    return out


def name_ranges(names) -> str:
    """Coefficient names as runs of :data:`COEFF_NAMES`: ("a3", "a4", "a5", "b4") -> "a3-a5, b4"."""
    idx = sorted(COEFF_NAMES.index(n) for n in names)
    runs: list[list[int]] = []
    for i in idx:
        if runs and i == runs[-1][-1] + 1 and COEFF_NAMES[i][0] == COEFF_NAMES[runs[-1][0]][0]:
            runs[-1].append(i)
        else:
            runs.append([i])
    return ", ".join(COEFF_NAMES[r[0]] if len(r) == 1 else
                     (f"{COEFF_NAMES[r[0]]}, {COEFF_NAMES[r[1]]}" if len(r) == 2 else
                      f"{COEFF_NAMES[r[0]]}-{COEFF_NAMES[r[-1]]}") for r in runs)


def _fmt_range(lo: float, hi: float, digits: int) -> str:
    return f"{lo:.{digits}f}..{hi:.{digits}f}"


def correlation_from_covariance(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance (a parameter of zero variance: 0 off the diagonal, 1 on it)."""
    cov = np.asarray(cov, float)
    s = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = cov / np.outer(s, s)
    r = np.where(np.isfinite(r), r, 0.0)
    np.fill_diagonal(r, 1.0)
    return r


@dataclass(frozen=True)
class Identification:
    """The result of an identification (either method).

    Attributes
    ----------
    method : "output-error" or "equation-error" (with the variant in ``info``).
    param_names : every parameter of the fit: the 13 coefficients of Eqs. 9 and 11
        first (CL0, a1..a5, CM0, b1..b6; alpha in deg, alpha-dot in rad/s), then
        (output-error) each drop's initial state ``x0_m@<film>``, ``z0_m@<film>``,
        ``theta0_deg@<film>``, then the effects' parameters ``<id>.<name>`` (shared)
        or ``<id>.<name>@<film>`` (one per drop).
    estimate : values, shape (n_params,).
    covariance : the Cramer-Rao covariance (output-error: (J^T W J)^-1 with the
        noise estimated from the residuals; equation-error: the regression's
        covariance corrected for coloured residuals). Fixed parameters have zero rows.
    free : bool (n_params,), False for parameters held fixed.
    films : the drops' names, in order.
    frames_used : usable frames in all drops.
    resim : one :class:`ResimCheck` per drop.
    per_frame : per drop, a dict of arrays frame, t_s, alpha_deg, alpha_dot, CL, CD, CM
        (output-error: along the fitted trajectory; equation-error: Eqs. 6-8 of the
        smoothed data).
    noise : per drop, the measurement standard deviation per channel (m, m, deg).
    collinearity : see :func:`collinearity`.
    info : method details (iterations, cost, smoothing degrees, CL0 constraint...).
    covariance_alt : a second covariance, reported as ``alt_label`` in the JSON
        (output-error: corrected for coloured residuals; equation-error: assuming white ones).
    """

    method: str
    param_names: tuple
    estimate: np.ndarray
    covariance: np.ndarray
    free: np.ndarray
    films: tuple
    frames_used: int
    resim: tuple
    per_frame: tuple
    noise: dict
    collinearity: dict
    info: dict = field(default_factory=dict)
    covariance_alt: np.ndarray | None = None
    alt_label: str = ""

    def index(self, name: str) -> int:
        return self.param_names.index(name)

    def value(self, name: str) -> float:
        return float(self.estimate[self.index(name)])

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    @property
    def coefficients(self) -> dict:
        """The 13 coefficients of Eqs. 9 and 11 (alpha deg, alpha-dot rad/s)."""
        return {k: float(v) for k, v in zip(COEFF_NAMES, self.estimate[:13])}

    @property
    def std_errors(self) -> dict:
        return {k: float(v) for k, v in zip(COEFF_NAMES, self.std[:13])}

    @property
    def model(self) -> PolynomialAero:
        return PolynomialAero.from_vector(self.estimate[:13])

    @property
    def correlation(self) -> np.ndarray:
        """Correlation matrix of all parameters (fixed ones: 0 off the diagonal, 1 on it)."""
        return correlation_from_covariance(self.covariance)

    @property
    def effect_params(self) -> dict:
        """Effect parameters by name (``<id>.<name>`` or ``<id>.<name>@<film>``)."""
        return {n: float(v) for n, v in zip(self.param_names, self.estimate) if "." in n.split("@")[0]}

    @property
    def initial_states(self) -> dict:
        """Per film: x0_m, z0_m, theta0_deg at release (output-error), with std errors."""
        out = {}
        s = self.std
        for i, n in enumerate(self.param_names):
            if "@" in n and n.split("@")[0] in ("x0_m", "z0_m", "theta0_deg"):
                key, film = n.split("@", 1)
                out.setdefault(film, {})[key] = float(self.estimate[i])
                out[film][key + "_std"] = float(s[i])
        return out

    def function_std(self, alpha_deg, alpha_dot) -> tuple[np.ndarray, np.ndarray]:
        """Standard deviation of C_L and of C_M at (alpha, alpha-dot) from the covariance.

        This is the Cramer-Rao bound on the coefficient functions (output-error), the
        delta method on the 13 coefficients.
        """
        Xl = cl_regressors(alpha_deg, alpha_dot)
        Xm = cm_regressors(alpha_deg, alpha_dot)
        C = self.covariance
        sl = np.sqrt(np.einsum("...i,ij,...j->...", Xl, C[:6, :6], Xl))
        sm = np.sqrt(np.einsum("...i,ij,...j->...", Xm, C[6:13, 6:13], Xm))
        return sl, sm

    @property
    def envelope(self) -> dict:
        """The flown (alpha, alpha-dot): ``{"alpha_deg": [lo, hi], "alpha_dot": [lo, hi]}`` over the
        frames of every drop (output-error: along the fitted trajectories); None where no frame has both."""
        a = np.concatenate([np.asarray(pf["alpha_deg"], float) for pf in self.per_frame]) if self.per_frame else np.array([])
        q = np.concatenate([np.asarray(pf["alpha_dot"], float) for pf in self.per_frame]) if self.per_frame else np.array([])
        ok = np.isfinite(a) & np.isfinite(q)
        if not np.any(ok):
            return {"alpha_deg": None, "alpha_dot": None}
        return {"alpha_deg": [float(a[ok].min()), float(a[ok].max())],
                "alpha_dot": [float(q[ok].min()), float(q[ok].max())]}

    @property
    def determination(self) -> dict:
        """What the drops determine: the envelope, each coefficient's relative standard error, the
        coefficients not determined (over :data:`NOT_DETERMINED`) and poorly determined (over
        :data:`POORLY_DETERMINED`), the largest standard error of C_L and of C_M at a flown point,
        and ``text``, one sentence of what this means (None when nothing needs saying: the
        regressors well conditioned and every coefficient within 25 %). The command line warns
        with ``text``; the report prints it under the coefficients."""
        c, s = self.coefficients, self.std_errors
        rel = {k: (abs(s[k] / c[k]) if c[k] != 0 else (math.inf if s[k] > 0 else 0.0)) for k in c}
        fixed = {n for n, f in zip(self.param_names, self.free) if not f}
        free_rel = {k: v for k, v in rel.items() if k not in fixed and math.isfinite(s[k])}
        not_det = [k for k, v in free_rel.items() if v > NOT_DETERMINED]
        poor = [k for k, v in free_rel.items() if v > POORLY_DETERMINED]
        env = self.envelope
        fstd = {"CL": None, "CM": None}
        if env["alpha_deg"] is not None:
            a = np.concatenate([np.asarray(pf["alpha_deg"], float) for pf in self.per_frame])
            q = np.concatenate([np.asarray(pf["alpha_dot"], float) for pf in self.per_frame])
            ok = np.isfinite(a) & np.isfinite(q)
            sl, sm = self.function_std(a[ok], q[ok])
            fstd = {"CL": float(np.max(sl)), "CM": float(np.max(sm))}
        coll = self.collinearity or {}
        flagged = [w for w in ("cl", "cm") if (coll.get(w) or {}).get("condition_number", 0) > ILL_CONDITIONED
                   or (coll.get(w) or {}).get("strong")]
        text = None
        if (poor or flagged) and env["alpha_deg"] is not None:
            head = (f"the drops span alpha {_fmt_range(*env['alpha_deg'], 1)} deg and alpha-dot "
                    f"{_fmt_range(*env['alpha_dot'], 2)} rad/s")
            pairs = []
            for w in flagged:
                for p in coll[w].get("strong", []):
                    pr = f"{p['terms'][0]}~{p['terms'][1]}"
                    if pr not in pairs:
                        pairs.append(pr)
            if flagged:
                head += (", over which the regressors are collinear ("
                         + (", ".join(pairs[:3]) + (f" and {len(pairs) - 3} more pairs" if len(pairs) > 3 else "")
                            if pairs else "ill-conditioned") + ")")
            parts = [head]
            only_poor = [k for k in poor if k not in not_det]
            for names, what in ((not_det, NOT_DETERMINED_MARK), (only_poor, "poorly determined")):
                if not names:
                    continue
                pc = sorted(100 * free_rel[k] for k in names)
                parts.append(f"{name_ranges(names)} {'is' if len(names) == 1 else 'are'} {what} "
                             + (f"(relative standard errors {pc[0]:.0f}-{pc[-1]:.0f} %)" if len(pc) > 1
                                else f"(relative standard error {pc[0]:.0f} %)"))
            if not poor:
                parts.append("yet every coefficient is within 25 %")
            if fstd["CL"] is not None:
                parts.append(f"C_L and C_M are reliable inside that envelope (standard error at most "
                             f"{fstd['CL']:.2g} and {fstd['CM']:.2g} at a flown point) and extrapolated outside it")
            text = "; ".join(parts)
        return {"envelope": env,
                "relative_errors": {k: _num(v) for k, v in rel.items()},
                "not_determined": not_det, "poorly_determined": poor,
                "function_std_max": fstd, "text": text}

    @property
    def trajectory_rms(self) -> dict:
        """RMS re-simulation deviation over all drops, per channel (m, m, deg)."""
        out = {}
        for c in CHANNELS:
            d = np.concatenate([r.deviation(c) for r in self.resim])
            d = d[np.isfinite(d)]
            out[c] = float(np.sqrt(np.mean(d**2))) if d.size else math.nan
        return out

    def to_dict(self) -> dict:
        """identification.json (docs/formats.md: the core keys first, then the extras)."""
        names = self.param_names
        s = self.std
        corr = self.correlation
        strong = [{"params": [names[i], names[j]], "r": float(corr[i, j])}
                  for i in range(len(names)) for j in range(i + 1, len(names))
                  if self.free[i] and self.free[j] and abs(corr[i, j]) > STRONG_CORRELATION]
        d = {
            "coefficients": {k: _num(v) for k, v in self.coefficients.items()},
            "std_errors": {k: _num(v) for k, v in self.std_errors.items()},
            "units": {"alpha": "deg", "alpha_dot": "rad/s", "x_m": "m", "z_m": "m", "theta_deg": "deg"},
            "method": self.method,
            "films": list(self.films),
            "frames_used": int(self.frames_used),
            "trajectory_rms": {k: _num(v) for k, v in self.trajectory_rms.items()},
            "cramer_rao": {n: _num(v) for n, v in zip(names, s)} if self.method == "output-error" else None,
            "parameters": {n: _num(v) for n, v in zip(names, self.estimate)},
            "fixed": [n for n, f in zip(names, self.free) if not f],
            "initial_states": self.initial_states,
            "effect_params": self.effect_params,
            "strong_parameter_correlations": strong,
            "correlation": {"names": list(names), "matrix": [[_num(v) for v in row] for row in corr]},
            "collinearity": self.collinearity,
            "noise": self.noise,
            "resim": [r.to_dict() for r in self.resim],
            "info": self.info,
        }
        if self.covariance_alt is not None:
            sw = np.sqrt(np.clip(np.diag(self.covariance_alt), 0, None))
            d[self.alt_label or "std_errors_alt"] = {k: _num(v) for k, v in zip(COEFF_NAMES, sw[:13])}
        d["determination"] = self.determination
        return d

    def to_json(self) -> str:
        return json.dumps(json_safe(self.to_dict()), indent=2, allow_nan=False) + "\n"

    def per_frame_csv(self) -> str:
        """The per-frame table: film, frame, t_s, alpha_deg, alpha_dot_rad_s, CL, CD, CM."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["film", "frame", "t_s", "alpha_deg", "alpha_dot_rad_s", "CL", "CD", "CM"])
        for name, pf in zip(self.films, self.per_frame):
            for i in range(len(pf["frame"])):
                vals = [float(pf[k][i]) for k in ("t_s", "alpha_deg", "alpha_dot", "CL", "CD", "CM")]
                w.writerow([name, int(pf["frame"][i])] + ["" if not math.isfinite(v) else repr(v) for v in vals])
        return buf.getvalue()


def fitted(drops, log, quiet: bool, **fields) -> Identification:
    """The :class:`Identification` of a fit over ``drops`` (its films and frames counted from them).
    Unless ``quiet``, what the drops leave undetermined (``determination``) is warned about once, on
    the fitting module's ``log``, under the method's name."""
    ident = Identification(films=tuple(d.name for d in drops), frames_used=int(sum(len(d) for d in drops)),
                           **fields)
    note = ident.determination["text"]
    if note and not quiet:
        log.warning("%s: %s", ident.method, note)
    return ident


__all__ = ["CHANNELS", "CL_NAMES", "CM_NAMES", "NOT_DETERMINED", "NOT_DETERMINED_MARK", "Identification", "ResimCheck", "collinearity", "resim_check"]
