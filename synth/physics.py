"""The truth of a synthetic film: the store's motion, the camera and what a perfect reader measures.

The store's trajectory comes from the product's simulator
(:func:`dropfilm.dynamics.simulate`, seed Eq. 5) with the seed's C_L (Eq. 13) and
C_M (Eq. 12b). The concealed physics are implemented here, independently of
:mod:`dropfilm.effects`, so that the diagnosis is tested against a separate truth:

* ``drag``: a coefficient term C_D = CD0.
* ``interference``: dC_L = dCL0 exp(-s/L), dC_M = dCM0 exp(-s/L), s the distance of the
  c.g. from its release position (``AeroInput.separation_m``), L = decay_length_m.
* ``ejection``: w(0) = w0_m_s (down positive), q(0) = q0_deg_s (nose-down positive).
* ``frame-rate``: the camera runs at N(t) = N_0 + drift t frames/s with the mean over
  the film (release to last frame) equal to frame_rate_hz; frame n is exposed at the true
  time t solving N_0 t + drift t^2 / 2 = n - release_frame. film.toml keeps the nominal 64.
* ``aircraft-motion``: after jettison the parent aircraft's c.g. moves by az t^2 / 2 along
  z (down positive) and the aircraft pitches by pitch_rate t (nose-down positive) about
  its c.g.; the chase camera keeps formation with the pre-release flight path, so the
  aircraft (and with it the roundel and the reference edge) moves in the image. With
  ``manoeuvre_deg_s`` = Omega the aircraft flies a steady pull-up (< 0) or push-over (> 0)
  through the release: its c.g. on a circle of radius U / Omega, its attitude turning at
  Omega as well, and the store leaving as a point of that rotating body (pitch rate Omega,
  velocity Omega x r from the aircraft's c.g.); ``ax_m_s2`` moves the c.g. by ax t^2 / 2
  along x.

Frames. The *formation frame* (X forward, Z down, metres) moves with the pre-release
flight path at speed U; its origin is the roundel centre at release. The store's c.g.
is at ``P0 + (x - U t, z)`` (x, z from the simulator, starting at 0). The aircraft body
frame has its origin at the roundel and its axes turned by phi (nose-down) from the
formation frame. The camera maps formation coordinates to pixels by a similarity
``pix = A @ (X, Z) + b`` (scale k px/m, roll, mirror for a left-flying aircraft), with
u the column (right), v the row (down), (0, 0) the centre of the top-left pixel, the
conventions of :mod:`dropfilm.reduce`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropfilm.aero import SEED_TRUTH
from dropfilm.config import Film, FilmConfig, Flight, Store
from dropfilm.dynamics import SimResult, simulate
from dropfilm.reduce import length_tolerance_px

from synth.scenario import EFFECT_PARAMS, Scenario

REFERENCE_WIDTH_PX = 1600.0
ROUNDEL_DIAMETER_M = 0.60
# The scene in the aircraft body frame (m, origin at the roundel, x forward, z down).
STORE_RELEASE_CG_M = (0.35, 1.20)       # the store's c.g. at release, under the pylon
AIRCRAFT_CG_M = (0.9, 0.25)             # the parent aircraft's c.g. (pivot of its pitch)


@dataclass(frozen=True)
class Camera:
    """Per-frame similarity maps formation (X, Z) metres -> image (u, v) pixels.

    ``A`` has shape (T, 2, 2) (columns: the images of unit X and unit Z), ``b`` (T, 2);
    ``k`` (T,) px per metre; ``psi_deg`` (T,) the image angle of +X; ``sgn`` +1 for a
    right-flying aircraft, -1 for a left-flying one.
    """

    A: np.ndarray
    b: np.ndarray
    k: np.ndarray
    psi_deg: np.ndarray
    sgn: float
    width: int
    height: int

    def to_image(self, i: int, XZ: np.ndarray) -> np.ndarray:
        """Formation coordinates (..., 2) to pixels (..., 2) in frame i."""
        return XZ @ self.A[i].T + self.b[i]

    def to_formation(self, i: int, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) to formation coordinates (..., 2) in frame i."""
        return (uv - self.b[i]) @ np.linalg.inv(self.A[i]).T


def film_config(sc: Scenario) -> FilmConfig:
    """The film.toml a user would have for this scenario (nominal camera speed, no effects)."""
    d = sc.data
    f = d["film"]
    film = Film(frame_rate_hz=float(f["frame_rate_hz"]), release_frame=int(f["release_frame"]),
                flight_direction=d["camera"]["flight_direction"],
                print_px_per_mm=float(f["print_px_per_mm"]) or None,
                roundel_diameter_m=ROUNDEL_DIAMETER_M if f["write_roundel_diameter"] else None)
    return FilmConfig(store=Store(**{k: float(v) for k, v in d["store"].items()}),
                      flight=Flight(**{k: float(v) for k, v in d["flight"].items()}), film=film)


def effect_params(sc: Scenario) -> dict[str, dict[str, float]]:
    """The scenario's concealed effects with every contract parameter filled in."""
    return {eid: {**EFFECT_PARAMS[eid], **{k: float(v) for k, v in p.items()}}
            for eid, p in sc.data["effects"].items()}


def true_times(frames: np.ndarray, cfg: FilmConfig, effects: dict) -> np.ndarray:
    """True exposure times (s) of the frame numbers, per the frame-rate effect (module doc)."""
    n = np.asarray(frames, float) - cfg.film.release_frame
    fr = effects.get("frame-rate")
    if fr is None:
        return n / cfg.film.frame_rate_hz
    mean, drift = fr["frame_rate_hz"], fr["drift_hz_per_s"]
    t_last = n.max() / mean
    n0 = mean - 0.5 * drift * t_last         # N(t) = n0 + drift t has mean `mean` over [0, t_last]
    if abs(drift) < 1e-12:
        return n / n0
    return (-n0 + np.sqrt(n0 * n0 + 2.0 * drift * n)) / drift


def _terms(effects: dict) -> list:
    terms = [SEED_TRUTH]
    if "drag" in effects:
        cd0 = effects["drag"]["CD0"]
        terms.append(lambda s: (0.0, cd0 * np.ones_like(s.t), 0.0))
    if "interference" in effects:
        p = effects["interference"]

        def interference(s, dcl0=p["dCL0"], dcm0=p["dCM0"], L=p["decay_length_m"]):
            e = np.exp(-s.separation_m / L)
            return dcl0 * e, 0.0, dcm0 * e
        terms.append(interference)
    return terms


def simulate_truth(sc: Scenario, cfg: FilmConfig, t_true: np.ndarray, effects: dict) -> SimResult:
    """The store's trajectory at the true frame times (x, z start at 0; x includes U t)."""
    ej = effects.get("ejection", {"w0_m_s": 0.0, "q0_deg_s": 0.0})
    y0 = np.array([0.0, 0.0, cfg.flight.airspeed_m_s, ej["w0_m_s"],
                   np.radians(float(sc.data["release"]["theta_deg"])), np.radians(ej["q0_deg_s"])])
    om = np.radians(effects.get("aircraft-motion", {}).get("manoeuvre_deg_s", 0.0))
    if om:
        # released from a body turning at om: the store's c.g., at r from the aircraft's, has the velocity
        # d/dt R(om t) r = om (-r_z, r_x) on top of the aircraft's, and the body's pitch rate
        r = np.array(STORE_RELEASE_CG_M) - np.array(AIRCRAFT_CG_M)
        y0[2] += -om * r[1]
        y0[3] += om * r[0]
        y0[5] += om
    return simulate(cfg.store, cfg.flight, _terms(effects), y0, t_true)


def aircraft_pose(t_true: np.ndarray, effects: dict, airspeed_m_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Roundel position (T, 2) in the formation frame and aircraft pitch phi (T,) in rad
    (``airspeed_m_s``, U, is needed for a steady manoeuvre only)."""
    am = effects.get("aircraft-motion", {"az_m_s2": 0.0, "pitch_rate_deg_s": 0.0})
    om = np.radians(am.get("manoeuvre_deg_s", 0.0))
    phi = (np.radians(am["pitch_rate_deg_s"]) + om) * t_true
    g = np.array(AIRCRAFT_CG_M)
    # the c.g. leaves the pre-release path (the formation frame's, at U) on a circle turning at om
    # (x = U sin(om t) / om, z = U (1 - cos(om t)) / om), and accelerates by (ax, az)
    U = float(airspeed_m_s)
    if om and not U > 0:
        raise ValueError("aircraft_pose: a steady manoeuvre needs the airspeed")
    ang = om * t_true
    arc = (np.stack([U * np.sin(ang) / om - U * t_true, U * (1.0 - np.cos(ang)) / om], axis=-1) if om
           else np.zeros((t_true.size, 2)))
    G = g[None, :] + arc + np.stack([0.5 * am.get("ax_m_s2", 0.0) * t_true**2,
                                     0.5 * am["az_m_s2"] * t_true**2], axis=-1)
    c, s = np.cos(phi), np.sin(phi)
    rot_g = np.stack([c * g[0] - s * g[1], s * g[0] + c * g[1]], axis=-1)
    return G - rot_g, phi


def make_camera(sc: Scenario, t_nominal: np.ndarray, rng: np.random.Generator) -> Camera:
    """The chase camera per frame: scale, zoom drift, roll, jitter (module doc)."""
    cam = sc.data["camera"]
    W, H = int(cam["width_px"]), int(cam["height_px"])
    ref = W / REFERENCE_WIDTH_PX
    sgn = 1.0 if cam["flight_direction"] == "right" else -1.0
    T = t_nominal.size
    k = cam["px_per_m"] * ref * (1.0 + cam["zoom_rate_per_s"] * t_nominal)
    jit = rng.normal(0.0, 1.0, (T, 2)) * cam["jitter_px"] * ref
    roll_j = rng.normal(0.0, 1.0, T) * cam["jitter_roll_deg"]
    jit[0] = 0.0
    roll_j[0] = 0.0
    roll = np.radians(cam["roll_deg"] + cam["roll_rate_deg_s"] * t_nominal + roll_j)
    ufrac = cam["roundel_u_frac"] if sgn > 0 else 1.0 - cam["roundel_u_frac"]
    o0 = np.array([ufrac * (W - 1), cam["roundel_v_frac"] * (H - 1)])
    centre = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    c, s = np.cos(roll), np.sin(roll)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)          # (T, 2, 2) image rotation
    M = np.diag([sgn, 1.0])                                                   # mirror for left flight
    A = k[:, None, None] * (R @ M)
    b = centre + (k / k[0])[:, None] * np.einsum("tij,j->ti", R, o0 - centre) + jit
    psi = np.degrees(np.arctan2(A[:, 1, 0], A[:, 0, 0]))
    return Camera(A=A, b=b, k=k, psi_deg=psi, sgn=sgn, width=W, height=H)


@dataclass(frozen=True)
class FrameGeometry:
    """Per-frame truth geometry (arrays of shape (T,) or (T, 2))."""

    roundel_XZ: np.ndarray     # roundel centre, formation frame, m
    phi: np.ndarray            # aircraft pitch, rad (nose-down positive)
    cg_XZ: np.ndarray          # store c.g., formation frame, m
    theta: np.ndarray          # store attitude, rad, inertial (nose-down positive)
    yaw_deg: np.ndarray        # out-of-plane yaw of the store


def yaw_schedule(sc: Scenario, frames: np.ndarray) -> np.ndarray:
    """Out-of-plane yaw (deg) per frame: a ramp from start_frame, capped at max_deg."""
    y = sc.data["yaw"]
    if y["rate_deg_per_frame"] == 0 or y["start_frame"] <= 0:
        return np.zeros(frames.size)
    ramp = np.clip(frames - y["start_frame"], 0, None) * y["rate_deg_per_frame"]
    return np.minimum(ramp, y["max_deg"]) if y["max_deg"] > 0 else ramp


def measurements(geo: FrameGeometry, cam: Camera, cfg: FilmConfig) -> dict[str, np.ndarray]:
    """What a perfect reader reports per frame (the conventions of :mod:`dropfilm.reduce`)."""
    T = geo.theta.size
    st = cfg.store
    ru = np.array([cam.to_image(i, geo.roundel_XZ[i]) for i in range(T)])
    cosy = np.cos(np.radians(geo.yaw_deg))
    e = np.stack([np.cos(geo.theta), np.sin(geo.theta)], -1)
    tail_XZ = geo.cg_XZ - (st.cg_from_tail_m * cosy)[:, None] * e
    tail = np.array([cam.to_image(i, tail_XZ[i]) for i in range(T)])
    psi_ac = cam.psi_deg + cam.sgn * np.degrees(geo.phi)
    return dict(roundel_u_px=ru[:, 0], roundel_v_px=ru[:, 1], roundel_diam_px=ROUNDEL_DIAMETER_M * cam.k,
                aircraft_axis_deg=psi_ac, tail_u_px=tail[:, 0], tail_v_px=tail[:, 1],
                axis_deg=np.degrees(geo.theta - geo.phi), length_px=st.length_m * cam.k * cosy,
                px_per_m=cam.k.copy())


def gate_pass(length_px: np.ndarray, zoom_k: np.ndarray, present: np.ndarray, cfg: FilmConfig) -> np.ndarray:
    """Whether each frame passes the length gate of :func:`dropfilm.reduce.reduce` (reference: first present)."""
    i0 = int(np.argmax(present))
    corrected = length_px * zoom_k[i0] / zoom_k
    tol = length_tolerance_px(cfg, length_px[i0])
    return present & (np.abs(corrected - length_px[i0]) <= tol)
