"""The origin of x_m, z_m (Eq. 3: the store at release) when the release frame is not measured.

Without the release frame the reduction extrapolates the c.g.'s position at t = 0 from the first
usable frames (reduce.release_origin: a weighted quadratic in t per axis) instead of taking the
first usable frame as the origin, which put z_m = 0 there although the store had fallen tens of
mm by then. Unit tests on measurements projected from a known trajectory (no film), then a
rendered film with its first six frames blanked out.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

import synth
from dropfilm.aero import SEED_TRUTH
from dropfilm.config import Film, FilmConfig
from dropfilm.dynamics import InitialState, simulate
from dropfilm.extract import extract_film
from dropfilm.reduce import ORIGIN_FRAMES, ORIGIN_MIN_FRAMES, frame_times, project, reduce
from dropfilm.trajectory import FrameMeasurement, read_trajectory_csv
from tests.helpers.full_tank import FLIGHT as FULL_FLIGHT, STORE as FULL_STORE

STORE, FLIGHT = FULL_STORE, FULL_FLIGHT
U = FLIGHT.airspeed_m_s
KNOCKED = 6                       # frames 1-6 not measured, as a film whose first frames lost the roundel
# A trajectory exactly quadratic in t relative to the aircraft is extrapolated exactly; float64 through
# pixel coordinates of ~1e3 and a fit on t scaled to [0, 1]: ~1e-12 m; 1e-9 leaves room.
EXACT_M = 1e-9
# The quadratic's neglected change of force (the lift building up): on the seed's drop from frames 7-14
# the extrapolated origin puts z_m 1.4-1.6 mm too far down, x_m within 0.1 mm (reduce's module doc,
# measured on the rendered scenarios' exact truth); these bounds leave a little room.
MODEL_BIAS_Z_M = 2.0e-3
MODEL_BIAS_X_M = 0.2e-3


def _cfg(release=1):
    return FilmConfig(STORE, FLIGHT, Film(64.0, release, flight_direction="right", roundel_diameter_m=0.6))


def _measurements(frames, px, psi, sigma_tail_px=float("nan")):
    return [FrameMeasurement(
        frame=int(f), roundel_u_px=float(px["roundel_u_px"][i]), roundel_v_px=float(px["roundel_v_px"][i]),
        roundel_diam_px=float(px["roundel_diam_px"][i]), aircraft_axis_deg=float(psi[i]),
        tail_u_px=float(px["tail_u_px"][i]), tail_v_px=float(px["tail_v_px"][i]),
        axis_deg=float(px["axis_deg"][i]), length_px=float(px["length_px"][i]), sigma_tail_px=sigma_tail_px)
        for i, f in enumerate(frames)]


def _knock_out(ms, last=KNOCKED):
    """Frames up to ``last`` not measured (the reader's row for a frame without the roundel)."""
    return [FrameMeasurement(frame=m.frame, reason="no-roundel") if m.frame <= last else m for m in ms]


def _quadratic_film(n=24, zoom=True):
    """Pixel measurements of a c.g. moving with a constant acceleration relative to the aircraft (and a
    release velocity: an ejector's push down, a slow drift aft), pitching, seen by a camera that rolls
    and zooms in: the truth (x_m, z_m relative to the store at release) and the measurements."""
    cfg = _cfg()
    frames = np.arange(1, n + 1)
    t = frame_times(frames, cfg)
    x = U * t - 0.02 * t - 0.35 * t**2              # drag: -0.7 m/s^2 relative to the aircraft
    z = 0.4 * t + 4.5 * t**2                        # w0 = 0.4 m/s, 9 m/s^2 down (gravity less the lift)
    theta = 2.25 + 6.0 * t                          # pitching nose-down
    k = 56.0 * (1.0 + (0.004 * (frames - 1) if zoom else 0.0))
    psi = 0.5 + 0.2 * np.sin(frames)
    roundel = np.stack([360 + 0.5 * frames, 80 - 0.3 * frames], axis=-1).astype(float)
    px = project(t, x, z, theta, cfg, px_per_m=k, roundel_uv=roundel, aircraft_axis_deg=psi, roundel_diam_m=0.6)
    return cfg, frames, t, x, z, px, psi


@pytest.mark.parametrize("zoom", [False, True])
def test_origin_extrapolated_exactly_from_a_constant_acceleration(zoom):
    cfg, frames, t, x, z, px, psi = _quadratic_film(zoom=zoom)
    traj = reduce(_knock_out(_measurements(frames, px, psi)), cfg)
    first = KNOCKED                                   # index of frame 7, the first usable
    assert not traj.usable[:first].any() and traj.usable[first:].all()
    # without the extrapolation z_m was 0 at frame 7 (the first usable frame the origin), the store 77 mm down
    assert z[first] > 0.07
    np.testing.assert_allclose(traj.z_m[first:], z[first:], rtol=0, atol=EXACT_M)
    np.testing.assert_allclose(traj.x_m[first:], x[first:], rtol=0, atol=EXACT_M)
    o = traj.origin
    assert o is not None and o.method == "extrapolated" and o.degree == 2 and o.release_frame == 1
    assert o.frames == tuple(range(KNOCKED + 1, KNOCKED + 1 + ORIGIN_FRAMES))
    # no sigmas from this reader: the error from the residuals, which an exact quadratic does not have
    assert o.sigma_z0_m < EXACT_M and o.sigma_x0_m < EXACT_M
    assert o.text() == ("release frame 1 not measured: origin extrapolated from frames 7-14 "
                        "(x0 +-0.0 mm, z0 +-0.0 mm)")
    # the origin record survives the selection of the usable rows
    assert traj.used().origin is o


def test_measured_release_frame_is_the_origin_as_before():
    """With the release frame measured nothing is extrapolated: it is the origin, x_m = z_m = 0 there."""
    cfg, frames, t, x, z, px, psi = _quadratic_film()
    traj = reduce(_measurements(frames, px, psi), cfg)
    assert traj.origin is None
    assert traj.x_m[0] == 0.0 and traj.z_m[0] == 0.0
    np.testing.assert_allclose(traj.z_m, z, rtol=0, atol=EXACT_M)
    # a frame before the release (t < 0) measured, the release frame not: that frame stays the origin
    later = dataclasses.replace(cfg, film=dataclasses.replace(cfg.film, release_frame=3))
    ms = _measurements(frames, px, psi)
    ms[2] = FrameMeasurement(frame=3, reason="no-store")
    assert reduce(ms, later).origin is None


def test_too_few_usable_frames_keep_the_first_as_origin():
    cfg, frames, t, x, z, px, psi = _quadratic_film(n=KNOCKED + ORIGIN_MIN_FRAMES - 1)
    traj = reduce(_knock_out(_measurements(frames, px, psi)), cfg)
    o = traj.origin
    assert o.method == "first-frame" and o.frames == (KNOCKED + 1,)
    assert traj.z_m[KNOCKED] == 0.0 and traj.x_m[KNOCKED] == U * t[KNOCKED]
    assert o.text() == "release frame 1 not measured: origin at frame 7 (too few usable frames to extrapolate)"


def test_simulated_drop_within_the_model_bias():
    """The seed's drop (Eq. 5 integrated, not a quadratic): the quadratic's extrapolation from frames 7-14
    is off by the neglected change of force only, within the bias the module doc gives."""
    cfg = _cfg()
    frames = np.arange(1, 31)
    t = frame_times(frames, cfg)
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=2.25), t)
    psi = np.zeros(len(t))
    px = project(t, sim.x_m, sim.z_m, sim.theta_deg, cfg, px_per_m=56.0, roundel_uv=(360.0, 80.0),
                 aircraft_axis_deg=psi, roundel_diam_m=0.6)
    traj = reduce(_knock_out(_measurements(frames, px, psi)), cfg)
    dz = traj.z_m[KNOCKED:] - sim.z_m[KNOCKED:]
    dx = traj.x_m[KNOCKED:] - sim.x_m[KNOCKED:]
    assert np.all(np.abs(dz) < MODEL_BIAS_Z_M) and np.all(np.abs(dx) < MODEL_BIAS_X_M)
    assert sim.z_m[KNOCKED] > 20 * MODEL_BIAS_Z_M        # (what the first-frame origin left out: 47 mm)


def test_origin_error_follows_the_frames_sigmas():
    """The origin's standard error is the weighted fit's: over noise seeds the extrapolated z0's scatter
    matches it (the tail's pixel noise with its sigma given, as the reader gives it)."""
    cfg, frames, t, x, z, px, psi = _quadratic_film(zoom=False)
    sigma_px = 0.05
    rng = np.random.default_rng(7)
    err, reported = [], []
    c, sn = np.cos(np.radians(psi[KNOCKED])), np.sin(np.radians(psi[KNOCKED]))
    for _ in range(200):
        du, dv = rng.normal(0, sigma_px, (2, len(t)))
        noisy = dict(px, tail_u_px=px["tail_u_px"] + du, tail_v_px=px["tail_v_px"] + dv)
        traj = reduce(_knock_out(_measurements(frames, noisy, psi, sigma_tail_px=sigma_px)), cfg)
        # the origin's error alone: z_m's at frame 7 less the frame's own noise along e_z = (-sin, cos)
        own = (-sn * du[KNOCKED] + c * dv[KNOCKED]) / 56.0
        err.append(traj.z_m[KNOCKED] - z[KNOCKED] - own)
        reported.append(traj.origin.sigma_z0_m)
    err, reported = np.array(err), np.array(reported)
    # one frame's sigma 0.05 px / 56 px/m = 0.89 mm; a quadratic through frames 7-14 extrapolated to
    # t = 0 carries 6.73x it, 6.0 mm: the fit's formal error, which the residuals' scale only raises
    # (where chi^2 per degree of freedom exceeds 1: 15 % on average with 5 degrees of freedom)
    formal = 6.73 * sigma_px / 56.0
    assert np.all(reported > formal * (1 - 1e-3)) and np.min(reported) < formal * (1 + 1e-3)
    assert np.mean(reported) < 1.25 * formal
    # the scatter of 200 seeds (its own error 5 %) is the formal error (measured: 0.94 of it)
    ratio = np.std(err) / formal
    assert 0.85 < ratio < 1.15, ratio


@pytest.fixture(scope="module")
def knocked_film(tmp_path_factory):
    """clean-b, seed 2, 640 x 480, 16 frames, its first six frames overwritten with a blank grey image
    (of the film's size: read, but no roundel found)."""
    film = tmp_path_factory.mktemp("release") / "film"
    synth.render_film("clean-b", film, seed=2, overrides={"frames": 16, "camera": {"width_px": 640, "height_px": 480}})
    for f in range(1, KNOCKED + 1):
        path = film / f"frame_{f:04d}.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), np.full_like(img, 128))
    summary = extract_film(film, film.parent / "trajectory.csv")
    return film, summary


def test_rendered_film_without_its_release_frames(knocked_film):
    film, summary = knocked_film
    traj = read_trajectory_csv(summary.output)
    truth = synth.read_truth(film)
    tz, tx, px_per_m = truth["z_m"], truth["x_m"], float(truth["px_per_m"][0])
    assert list(truth["frame"]) == list(traj.frame)
    assert list(traj.reason[:KNOCKED]) == ["no-roundel"] * KNOCKED and traj.usable[KNOCKED:].all()
    i = KNOCKED                                         # frame 7, the first usable
    # The tolerance from the reader's precision: one frame's z error is its tail's and axis's pixel errors
    # times the scale (1 / px_per_m = 17.9 mm per px here), sigma_z_m, ~0.25 mm on this film; the quadratic
    # through frames 7-14 extrapolated to t = 0 carries G = 6.7 times it (computed below from the frames'
    # times); 4 of those (the frames' errors are correlated over a few frames, which the sigmas do not
    # say), the frame's own error, and the model's bias (MODEL_BIAS_*): ~8 mm in z. The first usable
    # frame as origin was 49.8 mm off (z_m = 0 there, truth's z_m at frame 7).
    use = np.flatnonzero(traj.usable)[:ORIGIN_FRAMES]
    tt = traj.t_s[use] / traj.t_s[use].max()
    V = np.vander(tt, 3, increasing=True)
    G = float(np.sqrt(np.linalg.inv(V.T @ V)[0, 0]))
    assert 6.0 < G < 7.5
    assert abs(1.0 / px_per_m - traj.scale_m_per_px[i]) < 0.01 / px_per_m     # the scale the sigmas are in
    s_frame = {ch: float(np.median(getattr(traj, f"sigma_{ch}_m")[use])) for ch in "xz"}
    for ch, tr, bias in (("z", tz, MODEL_BIAS_Z_M), ("x", tx, MODEL_BIAS_X_M)):
        tol = 4.0 * np.hypot(G * s_frame[ch], getattr(traj, f"sigma_{ch}_m")[i]) + bias
        got = getattr(traj, f"{ch}_m")[i]
        assert abs(got - tr[i]) < tol, (ch, got, tr[i], tol)
    assert tz[i] > 5 * (4.0 * G * s_frame["z"] + MODEL_BIAS_Z_M)      # (z_m = 0 there would fail by far)
    o = summary.trajectory.origin
    assert o.method == "extrapolated" and o.frames == tuple(range(7, 15))
    assert "; release frame 1 not measured: origin extrapolated from frames 7-14 (x0 +-" in summary.text()
    for ch in "xz":
        # the reported error of the origin is the fit's of these frames
        reported = getattr(o, f"sigma_{ch}0_m")
        assert 0.5 * G * s_frame[ch] < reported < 3.0 * G * s_frame[ch], (ch, reported, G * s_frame[ch])
