"""synth: synthetic drop-test films with their truth (issue 3).

A film is rendered from a *scenario* (TOML data in ``synth/scenarios/``) and a seed:
the store's trajectory comes from :func:`dropfilm.dynamics.simulate` with the seed's
C_L (Eq. 13) and C_M (Eq. 12b), possibly with concealed physics (contract effect ids)
implemented independently in :mod:`synth.physics`; the scene (sky, parent aircraft,
store) is drawn by :mod:`synth.render` and degraded by :mod:`synth.degrade`.

API: :func:`list_scenarios`, :func:`load_scenario`, :func:`render_film` -> :class:`FilmTruth`,
:func:`read_truth`.
"""

from synth.film import TRUTH_COLUMNS, FilmTruth, read_truth, render_film
from synth.scenario import Scenario, list_scenarios, load_scenario

__all__ = ["FilmTruth", "Scenario", "TRUTH_COLUMNS", "list_scenarios", "load_scenario", "read_truth",
           "render_film"]
