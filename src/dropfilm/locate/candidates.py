"""What the reader considered in a frame: every roundel and store candidate with its score.

The search stages record their candidates here so that a person can see why a frame was
measured or rejected (``dropfilm inspect``, the failure summary of ``extract``): the
accepted one and the best of those turned down, each with the reason it was turned down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Candidate:
    """One candidate of a search stage.

    ``kind``: ``"roundel"`` or ``"store"``. ``u, v``: the roundel's centre or the store's tail (px).
    ``size_px``: the roundel's outer diameter or the store's apparent length. ``phi_deg`` and
    ``radius_px``: the store's axis image angle (tail to nose, degrees from +u toward +v) and
    cylinder radius (NaN for a roundel). ``score``: the stage's own score (higher is better;
    comparable within a kind and a frame). ``accepted``: the one measured; otherwise ``reason``
    says why it was turned down (e.g. ``fit-failed``, ``weaker``, ``size-prior``, ``not-moving``).
    """

    kind: str
    u: float
    v: float
    size_px: float
    score: float
    accepted: bool = False
    reason: str = ""
    phi_deg: float = float("nan")
    radius_px: float = float("nan")

    @property
    def nose(self) -> tuple[float, float]:
        """The store candidate's nose point (NaN for a roundel)."""
        p = np.radians(self.phi_deg)
        return (self.u + self.size_px * float(np.cos(p)), self.v + self.size_px * float(np.sin(p)))

    def describe(self) -> str:
        """One line: kind, position, size, score, and the verdict."""
        where = f"({self.u:.1f}, {self.v:.1f})"
        if self.kind == "store":
            what = f"store tail {where}, length {self.size_px:.1f} px, axis {self.phi_deg:.1f} deg"
        else:
            what = f"roundel at {where}, diameter {self.size_px:.1f} px"
        verdict = "accepted" if self.accepted else f"rejected: {self.reason or 'weaker'}"
        return f"{what}, score {self.score:.3g} ({verdict})"
