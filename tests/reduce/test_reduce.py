"""Reduction (Eqs. 1-4): c.g. trajectory -> pixels (project) -> FrameMeasurement -> reduce -> back."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dropfilm.aero import SEED_TRUTH
from dropfilm.config import Film, FilmConfig
from dropfilm.dynamics import InitialState, simulate
from dropfilm.reduce import frame_times, project, reduce
from dropfilm.trajectory import FrameMeasurement
from tests.helpers.full_tank import FLIGHT as FULL_FLIGHT, STORE as FULL_STORE

STORE, FLIGHT = FULL_STORE, FULL_FLIGHT
# Round trip in float64 through pixel coordinates of ~1e3: rounding ~1e-13 m; 1e-9 leaves room.
ROUND_TRIP_M = 1e-9


def _cfg(direction="right", release=3, print_px_per_mm=None):
    return FilmConfig(STORE, FLIGHT, Film(64.0, release, flight_direction=direction,
                                          print_px_per_mm=print_px_per_mm))


def _measurements(frames, px, psi, diam=None, sigma_roundel=float("nan")):
    out = []
    for i, f in enumerate(frames):
        out.append(FrameMeasurement(
            frame=int(f), roundel_u_px=float(px["roundel_u_px"][i]), roundel_v_px=float(px["roundel_v_px"][i]),
            tail_u_px=float(px["tail_u_px"][i]), tail_v_px=float(px["tail_v_px"][i]),
            axis_deg=float(px["axis_deg"][i]), length_px=float(px["length_px"][i]),
            aircraft_axis_deg=float(psi[i]),
            roundel_diam_px=float(px["roundel_diam_px"][i]) if diam is not None else float("nan"),
            sigma_roundel_px=sigma_roundel))
    return out


@pytest.mark.parametrize("direction", ["right", "left"])
@pytest.mark.parametrize("px_per_m,zoom", [(12.5, False), (61.0, False), (240.0, True)])
@pytest.mark.parametrize("roll_deg", [0.0, 7.5])
def test_round_trip(direction, px_per_m, zoom, roll_deg):
    cfg = _cfg(direction)
    frames = np.array([3, 4, 5, 7, 8, 11, 12, 13, 14, 16, 20, 21])     # dropped frames: 6, 9, 10, 15, ...
    t = frame_times(frames, cfg)
    np.testing.assert_allclose(t, (frames - 3) / 64.0, rtol=0, atol=1e-15)   # Eq. 4 keeps the gaps
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(x_m=0.4, z_m=0.1, theta_deg=1.8), t)
    n = len(frames)
    # chase camera zooming in, smoothly in time (the reduction takes the zoom from the film's roundel
    # diameter, a local line in the frame number through the neighbouring frames')
    k = px_per_m * (1.0 + 0.02 * (frames - frames[0]) if zoom else np.ones(n))
    base = 0.0 if direction == "right" else 180.0
    psi = base + roll_deg + 0.3 * np.sin(np.arange(n))                   # camera roll, varying per frame
    roundel = np.stack([800 + 3 * np.arange(n), 400 - 2 * np.arange(n)], axis=-1).astype(float)
    px = project(t, sim.x_m, sim.z_m, sim.theta_deg, cfg, px_per_m=k, roundel_uv=roundel,
                 aircraft_axis_deg=psi, roundel_diam_m=0.6 if zoom else None)
    traj = reduce(_measurements(frames, px, psi, diam=0.6 if zoom else None), cfg, name="rt")
    assert traj.usable.all()
    U = FLIGHT.airspeed_m_s
    # Eq. 2: positions relative to the first usable frame (x keeps U t)
    np.testing.assert_allclose(traj.x_m, sim.x_m - (sim.x_m[0] - U * t[0]), rtol=0, atol=ROUND_TRIP_M)
    np.testing.assert_allclose(traj.z_m, sim.z_m - sim.z_m[0], rtol=0, atol=ROUND_TRIP_M)
    np.testing.assert_allclose(traj.theta_deg, sim.theta_deg, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.t_s, t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(traj.scale_m_per_px, 1.0 / k, rtol=1e-12)


def test_direction_matters():
    """Reducing a left-flying film as if it flew right must not give the same trajectory (the test can fail)."""
    cfg = _cfg("left")
    frames = np.arange(1, 10) + 2
    t = frame_times(frames, cfg)
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(theta_deg=2.75), t)
    psi = np.full(len(t), 180.0)
    px = project(t, sim.x_m, sim.z_m, sim.theta_deg, cfg, px_per_m=50.0, roundel_uv=(500.0, 300.0),
                 aircraft_axis_deg=psi)
    wrong = reduce(_measurements(frames, px, np.zeros(len(t))), _cfg("right"))
    U = FLIGHT.airspeed_m_s
    right_x = sim.x_m - (sim.x_m[0] - U * t[0])
    assert np.max(np.abs(wrong.x_m - right_x)) > 1e-3        # x relative to the aircraft flips sign


@pytest.mark.parametrize("print_px_per_mm,passes", [(None, {0: True, 3.0: True, 7.0: False, 10.0: False}),
                                                     (2.4, {0: True, 3.0: True, 7.0: True, 10.0: False})])
def test_length_gate(print_px_per_mm, passes):
    """+-0.5 mm on the print against the first usable frame's apparent length.

    Store 3.0 m at 40 px/m = 120 px. Default (no print scale): +-0.5 % of the length,
    0.6 px; yaw shortens by 1 - cos(yaw): 3 deg 0.16 px, 7 deg 0.89 px, 10 deg 1.82 px.
    print_px_per_mm 2.4: +-1.2 px.
    """
    cfg = _cfg(print_px_per_mm=print_px_per_mm)
    yaws = list(passes)
    frames = np.arange(3, 3 + len(yaws))
    t = frame_times(frames, cfg)
    x = FLIGHT.airspeed_m_s * t
    z = 0.5 * 9.8 * t**2
    px = project(t, x, z, np.full(len(t), 2.0), cfg, px_per_m=40.0, roundel_uv=(500.0, 300.0),
                 yaw_deg=np.array(yaws))
    traj = reduce(_measurements(frames, px, np.zeros(len(t))), cfg)
    assert list(traj.usable) == [passes[y] for y in yaws]
    assert all(r == ("" if ok else "length-gate") for r, ok in zip(traj.reason, traj.usable))
    np.testing.assert_allclose(traj.yaw_deg, yaws, atol=1e-6)


def test_unmeasured_frames_are_kept_but_not_usable():
    cfg = _cfg()
    frames = np.arange(3, 9)
    t = frame_times(frames, cfg)
    px = project(t, FLIGHT.airspeed_m_s * t, 0.5 * 9.8 * t**2, np.full(6, 2.0), cfg, px_per_m=40.0,
                 roundel_uv=(500.0, 300.0))
    ms = _measurements(frames, px, np.zeros(6))
    ms[2] = FrameMeasurement(frame=int(frames[2]), reason="no-store")
    traj = reduce(ms, cfg)
    assert list(traj.usable) == [True, True, False, True, True, True]
    assert traj.reason[2] == "no-store" and np.isnan(traj.x_m[2])
    assert np.isfinite(traj.x_m[3])


def test_measurement_dataclass_is_frozen():
    m = FrameMeasurement(frame=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.frame = 2  # type: ignore[misc]


def _zoom_film(k, diam_noise_px=0.0, seed=0, sigma_roundel=float("nan")):
    """A 30-frame film at px_per_m k (n,) with the roundel (0.6 m) measured with the given noise."""
    cfg = _cfg("right", release=1)
    frames = np.arange(1, 31)
    t = frame_times(frames, cfg)
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(x_m=0.4, z_m=0.1, theta_deg=1.8), t)
    n = len(frames)
    psi = np.zeros(n)
    roundel = np.stack([800 + 3 * np.arange(n), 400 - 2 * np.arange(n)], axis=-1).astype(float)
    px = project(t, sim.x_m, sim.z_m, sim.theta_deg, cfg, px_per_m=k, roundel_uv=roundel,
                 aircraft_axis_deg=psi, roundel_diam_m=0.6)
    px = dict(px)
    px["roundel_diam_px"] = px["roundel_diam_px"] + np.random.default_rng(seed).normal(0.0, diam_noise_px, n)
    return cfg, sim, reduce(_measurements(frames, px, psi, diam=0.6, sigma_roundel=sigma_roundel), cfg, name="zoom")


def test_zoom_ratio_from_the_film_diameter():
    """One frame's roundel diameter error would scale that frame's whole position (1.5e-4 of a
    42 px roundel is 0.3 mm at 2 m below the aircraft): the zoom ratio is the film's diameter at
    the frame, a polynomial through the film's diameters. With 0.01 px of diameter noise (2.4e-4 of
    it; the centre's sigma a third of it, as the reader's) the scale's frame-to-frame scatter (its
    first differences / sqrt 2) is a fraction of one frame's (a 25-frame local line: about 0.1x; a
    polynomial less; held to 0.3x)."""
    k = np.full(30, 70.0)
    _, _, traj = _zoom_film(k, diam_noise_px=0.01, seed=3, sigma_roundel=0.01 / 3.0)
    assert traj.usable.all()
    rel = traj.scale_m_per_px * 70.0 - 1.0
    jitter = float(np.std(np.diff(rel)) / np.sqrt(2.0))
    assert jitter < 0.3 * 0.01 / 42.0, jitter
    # without the centre's sigma the reduction cannot judge a frame's diameter and keeps each frame's
    _, _, own = _zoom_film(k, diam_noise_px=0.01, seed=3)
    assert float(np.std(np.diff(own.scale_m_per_px * 70.0)) / np.sqrt(2.0)) > 0.6 * 0.01 / 42.0


def _scale_wander(k, seeds=range(20)):
    """The rms over seeds of the scale's relative error's scatter about its film mean (the mean is
    the reference length's, common to the film), in units of one frame's relative diameter error."""
    out = []
    for seed in seeds:
        _, _, traj = _zoom_film(k, diam_noise_px=0.01, seed=seed, sigma_roundel=0.01 / 3.0)
        out.append(float(np.std(traj.scale_m_per_px * k - 1.0)))
    return float(np.sqrt(np.mean(np.square(out)))) / (0.01 / 42.0)


def test_zoom_without_drift_keeps_one_scale():
    """A film without zoom: the film's diameter is one constant (the polynomial's degree 0, chosen by
    BIC, in most films), so the scale does not wander. A local line's value wanders with the noise
    of the ~25 frames it averages (0.26x one frame's error about the film's mean, smoothly from frame
    to frame, which is what the identification takes for motion); BIC's occasional line or cubic
    (1 film in 10) leaves 0.12x over 20 films. Held to 0.15x."""
    w = _scale_wander(np.full(30, 70.0))
    assert w < 0.15, w


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
def test_zoom_drift_followed_by_the_polynomial(shape):
    """A 5 % zoom over 30 frames, linear or quadratic in time: the scale follows it within a
    fraction of one frame's diameter error (0.28x / 0.34x over 20 films; the local line 0.25x and
    1.5x, which flattens a curving zoom). Held to 0.45x."""
    i = np.arange(30) / 29.0
    k = 70.0 * (1.0 + 0.05 * (i if shape == "linear" else i**2))
    w = _scale_wander(k)
    assert w < 0.45, w


def test_zoom_step_keeps_the_frames_own_diameter():
    """A zoom that is not smooth in time (a 3 % step between frames 15 and 16, exact diameters):
    the frames whose diameter departs from the film's line by more than ZOOM_GATE of its standard
    error keep their own, so no frame's scale is off by more than that (4 x 0.009 px of 42 px,
    8.6e-4; a frame under it may take the line's), and every frame stays usable."""
    from dropfilm.reduce import DIAMETER_PER_CENTRE_SIGMA, ZOOM_GATE
    k = np.where(np.arange(30) < 15, 70.0, 72.1)
    cfg, sim, traj = _zoom_film(k, sigma_roundel=0.003)
    assert traj.usable.all()
    bound = ZOOM_GATE * DIAMETER_PER_CENTRE_SIGMA * 0.003 / (0.6 * 70.0)
    err = np.abs(traj.scale_m_per_px * k - 1.0)
    assert float(err.max()) < bound, (float(err.max()), bound)
    # the frames away from the step (their +-12 frames all on one side) within 5e-5 (the reference length)
    assert float(err[:3].max()) < 5e-5 and float(err[-2:].max()) < 5e-5, err


def _drop(frames, cfg, hold_at_release=False):
    """A simulated drop projected to pixels; ``hold_at_release``: the body stays where the store was at
    release (a store still carried, or a part of the aircraft, taken for the released one)."""
    t = frame_times(frames, cfg)
    sim = simulate(STORE, FLIGHT, [SEED_TRUTH], InitialState(x_m=0.0, z_m=0.0, theta_deg=1.8), t)
    n = len(frames)
    psi = np.zeros(n)
    roundel = np.tile([800.0, 300.0], (n, 1))
    px = project(t, sim.x_m, sim.z_m, sim.theta_deg, cfg, px_per_m=60.0, roundel_uv=roundel,
                 aircraft_axis_deg=psi)
    if hold_at_release:
        # the same body at the release frame's pixels in every frame (its x relative to the aircraft too)
        px = {k: np.full(n, v[0]) if k in ("tail_u_px", "tail_v_px", "axis_deg", "length_px") else v
              for k, v in px.items()}
    return _measurements(frames, px, psi)


def test_a_body_that_does_not_fall_is_not_the_released_store(caplog):
    """A body that stays at the pylon (a carried store or a part of the aircraft taken for the store) is
    not the released store: over 0.6 s a released store falls more than a metre, so no frame is usable."""
    cfg = _cfg(release=1)
    frames = np.arange(1, 41)
    traj = reduce(_drop(frames, cfg), cfg)
    assert traj.usable.all()                                   # the released store falls: kept
    with caplog.at_level("WARNING", logger="dropfilm.reduce"):
        held = reduce(_drop(frames, cfg, hold_at_release=True), cfg)
    assert not held.usable.any()
    assert set(held.reason) == {"not-released"}
    assert "does not fall away from the aircraft" in caplog.text


def test_a_short_film_is_not_judged_by_its_fall():
    """Over the first 5 frames (0.06 s) a released store falls about 2 cm: too little to tell a held
    body from a released one above the least fall judged, so the frames stay usable."""
    cfg = _cfg(release=1)
    frames = np.arange(1, 6)
    held = reduce(_drop(frames, cfg, hold_at_release=True), cfg)
    assert held.usable.all()
