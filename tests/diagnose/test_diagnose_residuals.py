"""Locating a mismatch: noise floor from the frames, structure tests, shapes, frames.

These use residuals built directly (white noise plus a known shape), so each
test knows the answer: no fit is involved.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from dropfilm.diagnose import aicc, analyse_residuals, describe_shape, ljung_box_p, noise_floor
from tests.helpers.full_tank import CONFIG as FULL_TANK

CFG = FULL_TANK
U = 110.0
SIG = {"x_m": 1e-3, "z_m": 1e-3, "theta_deg": 0.05}


def _drops(seed, n=40, k=3, gap=None):
    """Smooth drop-like trajectories (x = U t + small, z ~ g t^2 / 2, theta oscillating) plus noise."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(k):
        fr = np.arange(1, n + 1)
        if gap is not None:
            fr = np.delete(fr, gap)
        t = (fr - 1) / 64.0
        x = U * t - 0.05 * t**2 + rng.normal(0, SIG["x_m"], t.size)
        z = 0.5 * 9.0 * t**2 + 0.1 * i * t + rng.normal(0, SIG["z_m"], t.size)
        th = 2.0 + 3.0 * np.sin(4.0 * t + i) + rng.normal(0, SIG["theta_deg"], t.size)
        out.append(SimpleNamespace(name=f"d{i}", cfg=CFG, frame=fr, t_s=t, x_m=x, z_m=z, theta_deg=th, source=""))
    return out


def _fit(drops, extra=None, seed=0):
    """A stand-in fit record: simulated = the noise-free part, i.e. residual = noise (+ extra)."""
    rng = np.random.default_rng(seed)
    resim = []
    for d in drops:
        meas = {c: getattr(d, c) for c in ("x_m", "z_m", "theta_deg")}
        sim = {c: meas[c] - rng.normal(0, SIG[c], d.t_s.size) for c in meas}
        if extra:
            for c, f in extra.items():
                sim[c] = sim[c] - f(d)
        resim.append(SimpleNamespace(frame=d.frame, t_s=d.t_s, measured=meas, simulated=sim))
    return SimpleNamespace(resim=resim, free=np.ones(22, bool))


@pytest.mark.parametrize("seed", range(4))
def test_noise_floor_from_third_differences(seed):
    # 3 drops x 37 third differences: the trimmed RMS scatters by ~10 % (measured
    # over 400 seeds), so 30 % is 3 sigma; the smooth parts add < 0.05 mm.
    nf = noise_floor(_drops(seed))
    for c, s in SIG.items():
        assert nf[c] == pytest.approx(s, rel=0.30)


def test_noise_floor_skips_dropped_frames():
    # A dropped frame breaks the runs instead of making a spurious jump of z'' dt^2 * 2.
    nf = noise_floor(_drops(1, gap=[10, 25]))
    assert nf["z_m"] == pytest.approx(SIG["z_m"], rel=0.30)


def test_ljung_box_white_and_correlated():
    rng = np.random.default_rng(3)
    white = rng.normal(size=120)
    assert ljung_box_p(white) > 1e-3
    ar = np.zeros(120)
    for i in range(1, 120):
        ar[i] = 0.8 * ar[i - 1] + rng.normal()
    assert ljung_box_p(ar) < 1e-6


@pytest.mark.parametrize("seed", range(5))
def test_white_residual_is_not_structured(seed):
    drops = _drops(seed)
    res = analyse_residuals(_fit(drops, seed=seed + 10), drops, SIG)
    assert not any(r.structured for r in res)
    for r in res:
        assert r.rms == pytest.approx(SIG[r.channel], rel=0.2)   # 120 samples: rms to ~7 %


def test_t_squared_z_residual_is_located_and_described():
    drops = _drops(5)
    # 4 mm at the last frame, t^2: what an unmodelled constant force does.
    extra = {"z_m": lambda d: 4e-3 * (d.t_s / d.t_s.max()) ** 2}
    res = {r.channel: r for r in analyse_residuals(_fit(drops, extra), drops, SIG)}
    z = res["z_m"]
    assert z.structured and z.shape == "t^2"
    assert z.frames is not None and z.frames[1] == 40 and z.frames[0] > 5   # grows: the end stands out, not the release
    assert not res["x_m"].structured and not res["theta_deg"].structured
    assert "grows as t^2" in z.text() and "frames" in z.text()


def test_oscillation_and_decay_shapes():
    rng = np.random.default_rng(7)
    t = [np.arange(40) / 64.0 for _ in range(3)]
    sep = [0.5 * 9.0 * tt**2 for tt in t]
    osc = [3.0 * np.sin(2 * np.pi * 3.0 / tt.max() * tt + 0.3) + rng.normal(size=40) for tt in t]
    assert describe_shape(osc, t, sep)[0] == "oscillation"
    dec = [4.0 * np.exp(-s / 0.5) + rng.normal(size=40) * 0.3 for s in sep]
    assert describe_shape(dec, t, sep)[0] == "separation-decay"
    drift = [3.0 * tt / tt.max() + rng.normal(size=40) * 0.3 for tt in t]
    assert describe_shape(drift, t, sep)[0] == "drift"


def test_aicc_prefers_the_smaller_model_at_equal_fit():
    assert aicc(100.0, 120, 10) < aicc(100.0, 120, 11)
    assert aicc(50.0, 120, 11) < aicc(100.0, 120, 10)
    # small-sample correction: 2k(k+1)/(n-k-1)
    assert aicc(120.0, 120, 10) == pytest.approx(20 + 220 / 109)


def test_cli_diagnose_bad_input_exits_2(tmp_path, capsys):
    from dropfilm.cli import main
    rc = main(["diagnose", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "d.json")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.csv" in err[0]
    assert not (tmp_path / "d.json").exists()


def test_too_few_frames_for_a_noise_floor_is_an_input_error():
    from dropfilm.diagnose import diagnose
    from dropfilm.errors import InputError
    d = _drops(0, n=40)[0]
    short = SimpleNamespace(**{**d.__dict__, "frame": d.frame[::2], "t_s": d.t_s[::2], "x_m": d.x_m[::2],
                               "z_m": d.z_m[::2], "theta_deg": d.theta_deg[::2]})
    with pytest.raises(InputError, match="noise floor"):
        diagnose([short], fit=lambda *a, **k: None)


def _with_length(drops, seed, shrink=None, sigma=2e-4, length=3.0):
    """Apparent lengths: constant + white noise (sigma m), optionally times cos(yaw(t))."""
    rng = np.random.default_rng(seed)
    for d in drops:
        L = np.full(d.t_s.size, length)
        if shrink is not None:
            L = L * np.cos(np.radians(shrink(d.t_s)))
        d.length_m = L + rng.normal(0, sigma, d.t_s.size)
    return drops


@pytest.mark.parametrize("seed", range(3))
def test_constant_apparent_length_is_not_structured(seed):
    from dropfilm.diagnose import analyse_length
    r = analyse_length(_with_length(_drops(seed), seed + 10))
    assert r is not None and not r.structured, r.text()
    assert r.noise == pytest.approx(2e-4, rel=0.3)     # the floor from the lengths themselves


def test_yaw_out_of_the_film_plane_shows_in_the_length_channel():
    from dropfilm.diagnose import analyse_length
    # yaw from frame 21 on at 0.4 deg/frame: cos(8 deg) = 0.990, 29 mm shorter at frame 40,
    # ~145 noise sigmas; the frames it starts in are where the smoothed residual stands out
    yaw = lambda t: np.clip(t * 64.0 - 20.0, 0, None) * 0.4      # noqa: E731
    r = analyse_length(_with_length(_drops(5), 15, shrink=yaw))
    assert r.structured and r.channel == "length_m"
    assert r.frames is not None and r.frames[1] >= 35 and r.frames[0] <= 30
    assert "apparent length" in r.text()


def test_no_lengths_no_length_channel():
    from dropfilm.diagnose import analyse_length
    assert analyse_length(_drops(0)) is None


def test_a_drop_the_model_does_not_reach_is_left_out_not_a_crash():
    # a fit whose model does not reach one drop's frames (all NaN there: output_error warns that it is not
    # trustworthy) is described from the drops it does reach; a channel it reaches nowhere is left out
    drops = _drops(3)
    fit = _fit(drops, extra={"z_m": lambda d: 5e-3 * (d.t_s / d.t_s.max()) ** 2})
    fit.resim[1].simulated["z_m"] = np.full(drops[1].t_s.size, np.nan)
    out = {r.channel: r for r in analyse_residuals(fit, drops, SIG)}
    assert set(out) == {"x_m", "z_m", "theta_deg"}
    assert out["z_m"].n == 2 * drops[0].t_s.size and out["z_m"].shape == "t^2"
    for d in range(3):
        fit.resim[d].simulated["theta_deg"] = np.full(drops[d].t_s.size, np.nan)
    assert {r.channel for r in analyse_residuals(fit, drops, SIG)} == {"x_m", "z_m"}
