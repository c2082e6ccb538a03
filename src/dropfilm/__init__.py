"""dropfilm: store trajectories and aerodynamics from drop-test film.

Pipeline stages, one module each: ``config`` (film.toml), ``frames`` (decoding),
``locate`` (per-frame measurement), ``reduce`` (seed Eqs. 1-4), ``smooth``,
``aero`` (Eqs. 6-11), ``dynamics`` (Eq. 5), ``identify``, ``effects``,
``diagnose``, ``report``, ``batch`` and ``cli``.
"""

__version__ = "0.1.0"

G = 9.80665  # standard gravity, m/s^2
