"""The catalog of candidate physics the seed's model leaves out (effect ids: docs/formats.md).

Each effect is a small object: its ``id`` (docs/formats.md), a plain-language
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

``null`` holds the parameter values that mean "the effect is absent" (zero
drag, the nominal frame rate, ...): the diagnosis measures an effect's
significance as the distance of its estimate from ``null`` in standard errors.
``key`` names the parameters whose significance counts (an interference decay
length means nothing when the increments are zero). ``starts`` lists further
starting guesses for an effect whose fit has more than one basin (the ejector
impulse and the camera speed, which a baseline fit bends its coefficients to
mimic; the decay length of the interference field: at zero increments the fit cannot feel the
length, and from the baseline's coefficients, which have absorbed part of the
field, it can settle in a false minimum): the diagnosis refits from each, the
coefficients then started afresh (equation-error), and keeps the best.
``grid`` is the global stage of an effect without such starts: a few points of a
coarse grid over its key parameters, fitted the same way (fresh coefficients), so
that the refit does not depend on the working model's coefficients, which have
bent to mimic the effect (drag on one drop: the baseline's C_L0 of 3.6 absorbs
the missing axial force, and a refit started there crawls and stops at its
start). The diagnosis adds one more start of its own to every effect, the
located residual projected on the effect's sensitivities
(:func:`dropfilm.diagnose._projection_start`).

Order of the measurement hooks: the simulated x is inertial (it includes U t
in *true* time). ``aircraft-motion`` keeps that convention; ``frame-rate``
converts it to the film's (x = U t_nominal + film x, as reduce.py writes it),
so a model applies ``frame-rate`` last (:func:`ordered` sorts a list so).

The catalog for a film comes from :func:`catalog`, because two effects need the
film's numbers: the nominal camera speed (frame-rate guess and bounds) and the
store's inertia and area (apparent mass).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropfilm.config import FilmConfig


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
    null: tuple[float, ...] | None = None      # parameter values meaning "absent"
    key: tuple[str, ...] | None = None         # parameters whose significance counts
    modelled: bool = True                      # False: listed, but no model to test
    starts: tuple[tuple[float, ...], ...] = ()  # further starting guesses (a nonlinear parameter)
    grid: tuple[tuple[float, ...], ...] = ()    # the global stage's coarse grid over the key parameters
    # physically plausible range of a key parameter, (name, low, high): a size of the effect that could
    # hide in the coefficients on these data is reported confounded even when not significant
    plausible: tuple[tuple[str, float, float], ...] = ()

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

    # -- description helpers (not hooks) -----------------------------------------
    @property
    def null_values(self) -> tuple[float, ...]:
        """Parameter values that mean "no effect" (zeros unless ``null`` says otherwise)."""
        return self.null if self.null is not None else tuple(0.0 for _ in self.param_names)

    @property
    def key_params(self) -> tuple[str, ...]:
        return self.key if self.key is not None else self.param_names

    def describe(self) -> dict:
        """A JSON-ready description: id, name, explanation, parameters with units and bounds."""
        return {"id": self.id, "name": self.name, "explanation": self.explanation,
                "shared": self.shared, "modelled": self.modelled,
                "parameters": {n: {"unit": u, "guess": g, "lower": lo, "upper": hi}
                               for n, u, g, lo, hi in zip(self.param_names, self.units, self.guess,
                                                          self.lower, self.upper)}}


def _col(p: np.ndarray, i: int) -> np.ndarray:
    """Column i of the (P, k) parameter array, shape (P,)."""
    return np.asarray(p, float)[:, i]


@dataclass(frozen=True)
class Drag(Effect):
    """A constant axial drag coefficient C_D = CD0 (the seed's model has C_D = 0).

    Enters Eq. 5a-b through the C_D of the coefficient terms: the store
    decelerates along its path by qbar S CD0 / m, i.e. falls back in x by about
    (rho U^2 S CD0 / 4 m) t^2 relative to the aircraft.
    """

    def terms(self, p):
        cd0 = _col(p, 0)

        def drag(s):
            return 0.0, cd0, 0.0
        drag.alpha_dot_free = True        # (dynamics: its C_L does not depend on alpha-dot)
        return [drag]


@dataclass(frozen=True)
class Interference(Effect):
    """The parent aircraft's flow field: dC_L, dC_M = (dCL0, dCM0) exp(-separation / L).

    ``separation_m`` is the c.g. distance from its release point relative to the
    aircraft (AeroInput.separation_m), so the increments act at release and fade
    as the store falls away.
    """

    def terms(self, p):
        dcl0, dcm0, length = _col(p, 0), _col(p, 1), _col(p, 2)

        def interference(s):
            f = np.exp(-s.separation_m / length)
            return dcl0 * f, 0.0, dcm0 * f
        interference.alpha_dot_free = True
        return [interference]


@dataclass(frozen=True)
class Ejection(Effect):
    """Ejector impulse: the store leaves with w0 (down positive) and q0 (nose-down positive)."""

    def initial(self, y0, p):
        y = np.array(y0, float, copy=True)
        y[:, 3] = y[:, 3] + _col(p, 0)                   # w, m/s, down positive
        y[:, 5] = y[:, 5] + np.radians(_col(p, 1))       # q = d(theta)/dt, nose-down positive
        return y


def _true_time(t_nominal: np.ndarray, nominal_hz: float, rate_hz: np.ndarray, drift: np.ndarray):
    """True times (P, T) of frames counted at a camera speed N(t) = N1 + D (t - t_c).

    n = t_nominal * nominal_hz frames have passed since release. With
    N(t) = N1 + D (t - t_c), n(t) = N1 t + D (t^2/2 - t_c t); the positive root is
    t = 2 n / (b + sqrt(b^2 + 2 D n)), b = N1 - D t_c (stable as D -> 0).
    t_c is the middle of the time from release to the last frame, so N1 is the
    mean camera speed over the film (exactly, for a linear drift).
    """
    n = np.asarray(t_nominal, float)[None, :] * nominal_hz                  # (1, T)
    N1 = np.asarray(rate_hz, float)[:, None]                               # (P, 1)
    D = np.asarray(drift, float)[:, None]
    t_c = 0.5 * n[:, -1:] / N1                                             # first-order middle
    b = N1 - D * t_c
    disc = np.maximum(b * b + 2.0 * D * n, 0.0)
    return 2.0 * n / (b + np.sqrt(disc))


@dataclass(frozen=True)
class FrameRate(Effect):
    """The camera's true speed: mean ``frame_rate_hz`` over the film, drifting linearly.

    Frames are timed at the nominal rate (Eq. 4), so the dynamics run in true
    time t_true (``time_map``) while the reduction put x = U t_nominal + film x;
    ``measure`` keeps that convention: x_film = x(t_true) - U t_true + U t_nominal.
    """

    nominal_hz: float = 64.0

    def time_map(self, t_nominal, p):
        return _true_time(t_nominal, self.nominal_hz, _col(p, 0), _col(p, 1))

    def measure(self, t_nominal, t_true, x, z, theta_deg, p, U):
        return x - U * t_true + U * np.asarray(t_nominal, float)[None, :], z, theta_deg


def _arc(rate: np.ndarray, t: np.ndarray, U: float) -> tuple[np.ndarray, np.ndarray]:
    """Where a c.g. flying at U on a path that turns at ``rate`` (rad/s, nose-down positive) is,
    relative to the straight path it left at t = 0: (U sin(rate t)/rate - U t, U (1 - cos(rate t))/rate),
    by its series where rate t is small (the closed form loses its digits there)."""
    w = rate * t
    small = np.abs(w) < 1e-3
    safe = np.where(small, 1.0, rate)
    dx = np.where(small, -U * rate**2 * t**3 / 6.0 * (1.0 - w**2 / 20.0), U * np.sin(w) / safe - U * t)
    dz = np.where(small, U * rate * t**2 / 2.0 * (1.0 - w**2 / 12.0), U * (1.0 - np.cos(w)) / safe)
    return dx, dz


@dataclass(frozen=True)
class AircraftMotion(Effect):
    """The reference aircraft moves after release: accelerates, pitches, manoeuvres.

    The film measures the store relative to the aircraft (roundel and reference
    edge), so the aircraft's motion enters the measurement; a steady manoeuvre
    also sets the store's state at release. Parameters (nose-down and down positive):

    * ``az_m_s2``, ``ax_m_s2``: a constant acceleration of the aircraft's c.g., along
      z and x of the release axes: it moves by (ax, az) t^2 / 2 from its path;
    * ``pitch_rate_deg_s``: the aircraft pitches after release, phi = pitch_rate t,
      about its c.g. (the store's release leaves it pitching, the store not);
    * ``manoeuvre_deg_s``: a steady pull-up (< 0) or push-over (> 0) at pitch rate
      Omega, flown before and after release: the c.g. flies a circle at U (radius
      U / Omega, centripetal acceleration U Omega), the axes turn with the flight
      path (phi gains Omega t), and the store leaves turning with the aircraft: its
      pitch rate at release is Omega and its c.g. has the velocity of that point of
      the rotating aircraft, Omega x r (r from the aircraft's c.g. to the store's);
    * ``pivot_x_m``, ``pivot_z_m``: the aircraft's c.g., about which it turns, from the
      store's c.g. at release (aircraft axes, metres; an aircraft carries its stores
      close under its c.g., but where exactly is not in film.toml, so it is fitted).

    A point fixed to the aircraft at b (relative to the release c.g.) is at
    P + A(t) + R(phi) (b - P), with A the c.g.'s displacement from the straight
    pre-release path (the arc's, plus (ax, az) t^2 / 2) and phi = (pitch_rate +
    Omega) t, and the store at s (its position relative to the release point in the
    pre-release flight frame, (x - U t, z)) is measured at

        b = R(-phi) (s - A) + (I - R(-phi)) P,    theta_film = theta - phi.

    The pivot term is about phi |P|: for 1.5 deg/s over 0.6 s and a pivot a metre
    away, 15 mm, well above the reader's noise; it vanishes with the turn rate,
    and then the pivot is not identifiable (it is not a key parameter). An array of
    four columns (the parameters before ``manoeuvre_deg_s``) means no manoeuvre and
    no axial acceleration.
    """

    def _cols(self, p):
        p = np.asarray(p, float)
        col = (lambda i: p[:, i] if p.shape[1] > i else np.zeros(p.shape[0]))
        return col(0), col(1), col(2), col(3), col(4), col(5)

    def initial(self, y0, p):
        az, rate, px, pz, om, ax = self._cols(p)
        w = np.radians(om)                                   # rad/s, nose-down positive
        y = np.array(y0, float, copy=True)
        # the store's c.g. at -P from the aircraft's, turning at w: velocity w (-r_z, r_x) = w (P_z, -P_x)
        y[:, 2] = y[:, 2] + w * pz
        y[:, 3] = y[:, 3] - w * px
        y[:, 5] = y[:, 5] + w
        return y

    def measure(self, t_nominal, t_true, x, z, theta_deg, p, U):
        az, rate, px, pz, om, ax = (c[:, None] for c in self._cols(p))
        w = np.radians(om)
        phi = (np.radians(rate) + w) * t_true                        # aircraft pitch, rad, nose-down
        arc_x, arc_z = _arc(w, t_true, U)
        x_rel = x - U * t_true - arc_x - 0.5 * ax * t_true**2
        z_rel = z - arc_z - 0.5 * az * t_true**2
        c, s = np.cos(phi), np.sin(phi)
        x_film = c * x_rel + s * z_rel + (1.0 - c) * px - s * pz      # along the turned nose axis
        z_film = -s * x_rel + c * z_rel + s * px + (1.0 - c) * pz     # along the turned "down" axis
        return U * t_true + x_film, z_film, theta_deg - np.degrees(phi)


@dataclass(frozen=True)
class ApparentMass(Effect):
    """Non-circulatory lift and moment proportional to alpha-double-dot.

    dC_L = CL_addot * alpha_ddot, dC_M = CM_addot * alpha_ddot (alpha_ddot in
    rad/s^2, so the parameters are per rad/s^2, as alpha-dot is dimensional in
    Eqs. 9, 11). A coefficient term sees the state but not the accelerations, so
    alpha_ddot is approximated by its dominant part, the pitch acceleration of
    the reference model: alpha_ddot = gamma_ddot - q_dot ~ -q_dot =
    (qbar S l / I) C_M,ref(alpha, alpha-dot) (Eq. 5c), with C_M,ref the baseline
    fit's moment polynomial (``reference_cm``, the 7 coefficients of Eq. 11).
    gamma_ddot = -(qbar S / m V) dC_L/dt is about 5-10 % of q_dot for this store
    and is neglected. For a store of fixed inertia the moment part is an added
    pitch inertia, which the floating C_M coefficients absorb almost exactly:
    the diagnosis should find this effect confounded with them.
    """

    store_inertia_kg_m2: float = 1.0
    store_area_m2: float = 1.0
    store_length_m: float = 1.0
    air_density_kg_m3: float = 1.0
    reference_cm: tuple[float, ...] = (0.0,) * 7

    def alpha_ddot(self, s) -> np.ndarray:
        """The approximated alpha-double-dot (rad/s^2) for an AeroInput ``s``."""
        a, q = s.alpha_deg, s.alpha_dot
        c = self.reference_cm
        cm = (c[0] + c[1] * a + c[2] * q + c[3] * a**3 + c[4] * q**3 + c[5] * a**2 * q
              + c[6] * a * q**2)                                           # Eq. 11
        qbar = 0.5 * self.air_density_kg_m3 * s.V**2
        return qbar * self.store_area_m2 * self.store_length_m * cm / self.store_inertia_kg_m2

    def terms(self, p):
        kl, km = _col(p, 0), _col(p, 1)

        def apparent_mass(s):
            add = self.alpha_ddot(s)
            return kl * add, 0.0, km * add
        return [apparent_mass]


@dataclass(frozen=True)
class OutOfPlane(Effect):
    """Yaw out of the film plane: listed, not modelled (the length gate rejects such frames)."""


EFFECT_IDS = ("drag", "interference", "ejection", "frame-rate", "aircraft-motion", "apparent-mass",
              "out-of-plane")


# The steady manoeuvre's parameters of ``aircraft-motion`` (``catalog(manoeuvre=True)``).
MANOEUVRE_PARAMS = ("manoeuvre_deg_s", "ax_m_s2")


def catalog(cfg: FilmConfig, *, reference_cm: Sequence[float] | None = None,
            manoeuvre: bool = False) -> dict[str, Effect]:
    """The candidate effects for a film, by effect id (docs/formats.md; insertion order = :data:`EFFECT_IDS`).

    Parameters
    ----------
    cfg : the film's configuration (nominal camera speed; store and air for apparent mass).
    manoeuvre : ``aircraft-motion`` with the steady pull-up or push-over and the axial acceleration
        (six parameters per drop instead of four). Not the default: fitted beside az and the pitch
        rate, the manoeuvre trades with them (its centripetal U Omega is an az, its turning axes a
        pitch rate; only the store's rotation at release tells them apart), and on the three-drop
        pitching-aircraft study az moved from -3.0 to -4.0 (truth -3).
    reference_cm : the 7 C_M coefficients of Eq. 11 used to approximate alpha-double-dot in
        ``apparent-mass`` (the baseline fit's); the seed's Eq. 12b when not given.
    """
    if reference_cm is None:
        from dropfilm.aero import SEED_TRUTH
        reference_cm = tuple(float(c) for c in SEED_TRUTH.cm)
    N = cfg.film.frame_rate_hz
    st = cfg.store
    effects: list[Effect] = [
        Drag(
            id="drag", name="axial drag",
            explanation="The seed abandoned the drag coefficient (Eq. 6b was too noisy to use), so the "
                        "model has no axial force: a real store slows along its path and falls back "
                        "relative to the aircraft, roughly as t^2 in x. (Drag does not push: CD0 >= 0.)",
            param_names=("CD0",), units=("-",), guess=(0.1,), lower=(0.0,), upper=(2.0,), grid=((0.3,),)),
        Interference(
            id="interference", name="aircraft flow field",
            explanation="Near the aircraft the store sits in the wing's downwash and the fuselage's "
                        "flow field: extra lift and pitching moment at release that fade as the store "
                        "separates, modelled as (dCL0, dCM0) exp(-separation / decay length).",
            param_names=("dCL0", "dCM0", "decay_length_m"), units=("-", "-", "m"),
            guess=(0.0, 0.0, 1.0), lower=(-3.0, -1.0, 0.1), upper=(3.0, 1.0, 10.0),
            key=("dCL0", "dCM0"), starts=((0.0, -0.1, 0.3), (0.0, 0.1, 0.3))),
        Ejection(
            id="ejection", name="ejector impulse",
            explanation="An ejector pushes the store away, so it leaves with a downward velocity and a "
                        "pitch rate instead of the aircraft's motion: z grows like w0 t from the first "
                        "frame and theta like q0 t. (It pushes: w0 >= 0.)",
            param_names=("w0_m_s", "q0_deg_s"), units=("m/s", "deg/s"), guess=(0.0, 0.0),
            lower=(0.0, -60.0), upper=(10.0, 60.0), shared=False, starts=((1.0, 0.0),)),
        FrameRate(
            id="frame-rate", name="camera speed",
            explanation="The frame times assume the nominal camera speed; the seed's camera ran between "
                        "56 and 64 frames/s. A wrong or drifting speed stretches time, scaling every "
                        "acceleration and hence every coefficient.",
            param_names=("frame_rate_hz", "drift_hz_per_s"), units=("Hz", "Hz/s"),
            guess=(N, 0.0), lower=(0.8 * N, -0.5 * N), upper=(1.2 * N, 0.5 * N), shared=False,
            null=(N, 0.0), nominal_hz=N, starts=((0.94 * N, 0.0), (1.06 * N, 0.0)),
            # the seed's camera: 56-64 frames/s against a nominal 64, i.e. up to 12.5 % slow
            plausible=(("frame_rate_hz", 0.875 * N, N),)),
        AircraftMotion(
            id="aircraft-motion", name="aircraft motion",
            explanation="Positions are measured relative to the aircraft; after it sheds the store's "
                        "weight it rises (az < 0) and may pitch about its c.g., which the film shows as "
                        "an extra -az t^2/2 in z, -pitch_rate t in theta and a drift of the store "
                        "that grows with the pitch angle times the distance of the aircraft's c.g. "
                        "(the pivot, fitted) from the store."
                        + (" A release in a steady pull-up or push-over (manoeuvre_deg_s) curves the "
                           "aircraft's path at U, turns its axes with it and sends the store off turning "
                           "with the aircraft; ax_m_s2 is an axial acceleration." if manoeuvre else ""),
            param_names=("az_m_s2", "pitch_rate_deg_s", "pivot_x_m", "pivot_z_m") + MANOEUVRE_PARAMS[:2 * manoeuvre],
            units=("m/s^2", "deg/s", "m", "m") + ("deg/s", "m/s^2")[:2 * manoeuvre],
            guess=(0.0,) * (4 + 2 * manoeuvre),
            lower=(-10.0, -20.0, -5.0, -5.0) + (-20.0, -10.0)[:2 * manoeuvre],
            upper=(10.0, 20.0, 5.0, 5.0) + (20.0, 10.0)[:2 * manoeuvre], shared=False,
            # (ax_m_s2 is fitted but is no key: per drop it shows in x exactly as the store's drag does)
            key=("az_m_s2", "pitch_rate_deg_s") + ("manoeuvre_deg_s",)[:int(manoeuvre)]),
        ApparentMass(
            id="apparent-mass", name="apparent mass",
            explanation="Accelerating the store also accelerates the air around it: non-circulatory "
                        "lift and moment proportional to alpha-double-dot (an added mass and inertia), "
                        "approximated through the reference model's pitch acceleration.",
            param_names=("CL_addot", "CM_addot"), units=("s^2/rad", "s^2/rad"), guess=(0.0, 0.0),
            lower=(-0.5, -0.5), upper=(0.5, 0.5),
            store_inertia_kg_m2=st.pitch_inertia_kg_m2, store_area_m2=st.reference_area_m2,
            store_length_m=st.length_m, air_density_kg_m3=cfg.flight.air_density_kg_m3,
            reference_cm=tuple(float(c) for c in reference_cm)),
        OutOfPlane(
            id="out-of-plane", name="yaw out of the film plane",
            explanation="A store yawing out of the film plane looks shorter and its projected angle is "
                        "wrong; the +-0.5 mm length gate removes such frames. Not modelled here.",
            param_names=(), units=(), guess=(), lower=(), upper=(), modelled=False),
    ]
    return {e.id: e for e in effects}


def ordered(effects: Sequence[Effect]) -> list[Effect]:
    """The effects with ``frame-rate`` last (see the module doc on measurement hooks)."""
    return sorted(effects, key=lambda e: e.id == "frame-rate")
