"""The reader's film-level fusion of the tail with the nose (FilmReader._fuse_tails, FilmReader.finish).

The store is rigid: where a frame's apparent length agrees with its neighbours', the nose
minus the film's length is a second measurement of the tail along the axis. Checked on
synthetic fits with known errors (the combination's precision, yawing frames left alone)
and on rendered film against the renderer's truth (the yaw film's gated frames keep their
measured tail; the gate itself is tests/validation/test_extract_synth.py::test_yaw_film_gate_matches_truth).
"""

from __future__ import annotations

import numpy as np
import pytest

from dropfilm.locate import store as store_mod
from dropfilm.locate.track import FilmReader


def _fits(rng, n, sig_t, sig_n, yaw_frames=(), yaw_px=0.0, zoom_per_frame=0.0):
    """StoreFits of a store flying along +u, length 400 px growing by a zoom drift, with the
    tail's and nose's along-axis errors drawn at the given sigmas; the true tails."""
    fits, true_tail = {}, {}
    for f in range(1, n + 1):
        L = 400.0 * (1.0 + zoom_per_frame * f) - (yaw_px if f in yaw_frames else 0.0)
        t = np.array([300.0 + 3.0 * f, 200.0 + 0.5 * f])
        et, en = rng.normal(0.0, sig_t), rng.normal(0.0, sig_n)
        pose = store_mod.StorePose(tail_u=t[0] + et, tail_v=t[1], phi_deg=0.0, length=L + en - et, radius=20.0,
                                   tail_a=100.0, nose_a=160.0)
        fits[f] = store_mod.StoreFit(pose=pose, sigma_tail=sig_t, sigma_phi_deg=0.01, sigma_length=np.hypot(sig_t, sig_n),
                                     quality=1.0, blur=1.0, snr=20.0, n_edge_points=700, var_across=0.0,
                                     sigma_tail_along=sig_t, sigma_nose_along=sig_n)
        true_tail[f] = t
    return fits, true_tail


def test_fusion_reaches_the_combined_precision():
    rng = np.random.default_rng(20261212)
    sig_t, sig_n = 0.10, 0.12
    errs_before, errs_after, sig_after, along_after = [], [], [], []
    for _ in range(40):                                   # 40 films of 30 frames
        fits, truth = _fits(rng, 30, sig_t, sig_n, zoom_per_frame=1e-3)
        fused = FilmReader._fuse_tails(fits)
        for f, (u, v, s, s_along) in fused.items():
            errs_before.append(fits[f].pose.tail_u - truth[f][0])
            errs_after.append(u - truth[f][0])
            assert v == pytest.approx(fits[f].pose.tail_v, abs=1e-9)   # along the axis only
            sig_after.append(s)
            along_after.append(s_along)
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    n = len(errs_after)
    assert n > 0.95 * 40 * 30                                # at 2.5 sigma ~1 % are left out
    # the combination of the two ends (plus the film length's own error from ~24 neighbours):
    # sqrt(1 / (1/0.1^2 + 1/0.12^2)) = 0.0768 px, inflated ~2 % by the neighbours' line fit
    expected = 1.0 / np.sqrt(1 / sig_t**2 + 1 / sig_n**2)
    assert rms(errs_before) == pytest.approx(sig_t, rel=0.06)      # 1200 draws: 2 % sampling error
    assert rms(errs_after) == pytest.approx(expected, rel=0.08)
    # the reported sigma is per coordinate: sqrt(0.5 var_along) with no across-axis variance here
    assert np.median(sig_after) * np.sqrt(2) == pytest.approx(rms(errs_after), rel=0.1)
    # and the along-axis sigma on its own (the axis is along u here)
    assert np.median(along_after) == pytest.approx(rms(errs_after), rel=0.1)


def test_yawing_frames_keep_their_measured_tail():
    rng = np.random.default_rng(7)
    yaw = set(range(14, 19))
    fits, _ = _fits(rng, 30, 0.1, 0.1, yaw_frames=yaw, yaw_px=1.0)    # 1 px shorter: 7 sigma of the difference
    fused = FilmReader._fuse_tails(fits)
    assert not (yaw & set(fused))
    assert len(fused) >= 23                               # the others are fused (2.5 sigma gate)


def test_too_few_frames_no_fusion():
    fits, _ = _fits(np.random.default_rng(1), 4, 0.1, 0.1)
    assert FilmReader._fuse_tails(fits) == {}


import synth


def _read(film):
    from dropfilm.config import load_config
    from dropfilm.frames import iter_frames, list_frames, to_gray
    cfg = load_config(film / "film.toml")
    reader = FilmReader(cfg)
    ms = [reader.measure(f.frame, f.image, f.path.name).measurement
          for f in iter_frames(list_frames(film), convert=to_gray) if f.image is not None]
    return reader, ms, reader.finish(ms)


def test_yaw_film_gated_frames_not_fused(tmp_path):
    film = tmp_path / "yaw"
    synth.render_film("yaw", film, seed=3, overrides={"frames": 10, "yaw": {"start_frame": 4,
                                                                            "rate_deg_per_frame": 2.5}})
    reader, ms, out = _read(film)
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    gate = dict(zip(tab["frame"].astype(int), tab["gate_pass"].astype(bool)))
    assert any(not g for g in gate.values())
    for m in out:
        # the frame's store as finish refits it (the film's limb shape, pixel-phase bias and cylinder, the
        # caps' sky, then the film's cap shape), before the fusion
        ref = reader.refit_poses[m.frame]
        # yawing beyond the gate (>= 0.5 % shorter, ~2 px): never fused, the tail is the refit's
        if not gate[m.frame]:
            assert (m.tail_u_px, m.tail_v_px) == (ref.tail_u, ref.tail_v), m.frame
        assert m.length_px == ref.length                  # the length (and so the gate) as measured


def test_mild_film_tail_along_axis_improves(tmp_path):
    """Rendered 1600 x 1200 clean-a, blur 1 px, grain 3 %, 16 frames: the fused tail's RMS error
    (measured 0.083 px; 0.102 px before fusion) is below the issue's 0.1 px."""
    film = tmp_path / "mild"
    synth.render_film("clean-a", film, seed=11, overrides={
        "camera": {"width_px": 1600, "height_px": 1200}, "frames": 16,
        "degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0}})
    _, _, out = _read(film)
    tab = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    idx = [list(tab["frame"]).index(m.frame) for m in out]
    err = np.hypot([m.tail_u_px for m in out] - tab["tail_u_px"][idx], [m.tail_v_px for m in out] - tab["tail_v_px"][idx])
    assert len(out) == 16
    assert float(np.sqrt(np.mean(err**2))) < 0.095
