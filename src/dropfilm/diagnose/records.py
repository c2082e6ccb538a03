"""The diagnosis's records and their JSON form (diagnosis.json: docs/formats.md)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from dropfilm.diagnose.text import CHANNEL_UNITS, CHANNEL_WORDS, SHAPE_WORDS
from dropfilm.diagnose.thresholds import CONFOUNDED_R, DELTA_AICC, P_STRUCTURE, RIVAL_AICC, Z_MIN, Z_SEPARATE
from dropfilm.identify.result import _num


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
