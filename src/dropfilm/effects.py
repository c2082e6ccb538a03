"""The catalog of candidate physics the seed's model leaves out (contract effect ids).

Each effect is a small object: its contract ``id``, a plain-language
``explanation``, its parameters (names with units, a starting guess and
plausible bounds) and how it enters the model, through four hooks that default
to "no change":

* ``terms(p)``      extra coefficient terms for :func:`dropfilm.dynamics.simulate`
* ``initial(y0, p)`` change to the state at release (x, z, u, w, theta_rad, q)
* ``time_map(t, p)`` true time of each frame from its nominal time (camera speed)
* ``measure(t, sim, p)`` what the film shows of a simulated state (aircraft motion)

``p`` is an array of shape (P, n_params): a leading batch axis so that a
finite-difference Jacobian integrates all its perturbed models at once.
``shared`` says whether one parameter set serves all drops of a pooled fit
(aerodynamic effects) or each drop has its own (ejection, camera, aircraft).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Effect:
    id: str
    name: str
    explanation: str
    param_names: tuple[str, ...]
    units: tuple[str, ...]
    guess: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    shared: bool = True

    def terms(self, p: np.ndarray) -> list:
        """Coefficient terms (callables AeroInput -> (dCL, dCD, dCM)), p of shape (P, k)."""
        return []

    def initial(self, y0: np.ndarray, p: np.ndarray) -> np.ndarray:
        """State at release, y0 of shape (P, 6): x, z, u, w, theta_rad, q."""
        return y0

    def time_map(self, t_nominal: np.ndarray, p: np.ndarray) -> np.ndarray:
        """True times (P, T) of frames whose nominal times are t_nominal (T,)."""
        return np.broadcast_to(t_nominal, (p.shape[0], len(t_nominal)))

    def measure(self, t_nominal: np.ndarray, t_true: np.ndarray, x: np.ndarray, z: np.ndarray,
                theta_deg: np.ndarray, p: np.ndarray, U: float):
        """What the film shows: (x_m, z_m, theta_deg) as reduced, each (P, T)."""
        return x, z, theta_deg
