"""synth: scenarios, the truth's physics and conventions, determinism, the damaged film.

The truth-against-image checks (independent measurements of rendered frames) are in
tests/validation/test_synth_truth.py.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import synth
from dropfilm.aero import SEED_TRUTH
from dropfilm.config import load_config
from dropfilm.errors import InputError
from dropfilm.reduce import project, reduce
from dropfilm.trajectory import FrameMeasurement

SCENARIOS = ("clean-a", "clean-b", "clean-c", "drag", "interference", "ejection", "frame-rate",
             "aircraft-motion", "harsh", "yaw", "gray16", "damaged")
CONTRACT_PARAMS = {"drag": {"CD0"}, "interference": {"dCL0", "dCM0", "decay_length_m"},
                   "ejection": {"w0_m_s", "q0_deg_s"}, "frame-rate": {"frame_rate_hz", "drift_hz_per_s"},
                   "aircraft-motion": {"az_m_s2", "pitch_rate_deg_s"}}
SMALL = {"camera": {"width_px": 320, "height_px": 240}}


def truth_only(tmp_path, name, **over):
    """The truth of a scenario without drawing frames (fast)."""
    return synth.render_film(name, tmp_path / name, seed=1, overrides=over or None, frames=False)


def test_list_scenarios_names_and_descriptions():
    listed = synth.list_scenarios()
    assert set(SCENARIOS) <= set(listed)
    for name, desc in listed.items():
        assert desc and "\n" not in desc, name


@pytest.mark.parametrize("over, needle", [
    ({"camera": {"widht_px": 3}}, "widht_px"),
    ({"effects": {"drag": {"Cd0": 0.3}}}, "Cd0"),
    ({"effects": {"lift": {"x": 1.0}}}, "lift"),
    ({"degrade": {"noise_percent": "lots"}}, "noise_percent"),
    ({"film": {"format": "gif"}}, "format"),
])
def test_bad_scenario_input_is_one_line_naming_the_key(over, needle):
    with pytest.raises(InputError) as exc:
        synth.load_scenario("clean-a", over)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_scenario_raises_input_error():
    with pytest.raises(InputError, match="nope"):
        synth.load_scenario("nope")


@pytest.mark.parametrize("name", SCENARIOS)
def test_alpha_stays_in_the_model_range(tmp_path, name):
    """Every scenario keeps |alpha| < 30 deg over its frames (the polynomial models' range)."""
    tr = truth_only(tmp_path, name)
    a, ad = tr.table["alpha_deg"], tr.table["alpha_dot_rad_s"]
    print(f"{name:16s} theta0 {tr.table['theta_deg'][0]:6.2f} deg  alpha [{a.min():6.1f}, {a.max():6.1f}] deg  "
          f"alpha-dot [{ad.min():5.2f}, {ad.max():5.2f}] rad/s  fall {tr.table['z_m'][-1]:.2f} m")
    assert np.all(np.isfinite(a)) and np.max(np.abs(a)) < 30.0
    # the store stays in the picture (10 px margin) for the whole film
    W, H = 1600, 1200
    tail = np.stack([tr.table["tail_u_px"], tr.table["tail_v_px"]], -1)
    assert np.all((tail > 10) & (tail < [W - 10, H - 10]))
    assert 300 <= tr.table["length_px"][0] <= 500


def test_campaign_covers_nose_up_trim_and_nose_down(tmp_path):
    ths = [truth_only(tmp_path, n).table["theta_deg"] for n in ("clean-a", "clean-b", "clean-c")]
    assert ths[0][-1] < ths[0][0] - 5         # A pitches nose-up
    assert abs(ths[1][-1] - ths[1][0]) < 3    # B stays near trim
    assert ths[2][-1] > ths[2][0] + 5         # C pitches nose-down


def test_truth_json_uses_the_contract_parameter_names(tmp_path):
    for name, eid in (("drag", "drag"), ("interference", "interference"), ("ejection", "ejection"),
                      ("frame-rate", "frame-rate"), ("aircraft-motion", "aircraft-motion")):
        truth_only(tmp_path, name)
        doc = json.loads((tmp_path / name / "truth.json").read_text())
        assert doc["scenario"] == name and doc["seed"] == 1
        assert set(doc["effects"]) == {eid}
        assert set(doc["effects"][eid]) == CONTRACT_PARAMS[eid]
        assert doc["coefficients"] == pytest.approx(SEED_TRUTH.as_dict())
    truth_only(tmp_path, "clean-b")
    assert json.loads((tmp_path / "clean-b" / "truth.json").read_text())["effects"] == {}


def test_film_toml_says_nothing_of_the_concealed_effects(tmp_path):
    for name in ("frame-rate", "clean-b"):
        truth_only(tmp_path, name)
    a = (tmp_path / "frame-rate" / "film.toml").read_text()
    assert a == (tmp_path / "clean-b" / "film.toml").read_text()
    assert load_config(tmp_path / "frame-rate" / "film.toml").film.frame_rate_hz == 64.0


def _measurements(tab):
    return [FrameMeasurement(frame=int(tab["frame"][i]), roundel_u_px=tab["roundel_u_px"][i],
                             roundel_v_px=tab["roundel_v_px"][i], roundel_diam_px=tab["roundel_diam_px"][i],
                             aircraft_axis_deg=tab["aircraft_axis_deg"][i], tail_u_px=tab["tail_u_px"][i],
                             tail_v_px=tab["tail_v_px"][i], axis_deg=tab["axis_deg"][i],
                             length_px=tab["length_px"][i]) for i in range(len(tab["frame"]))]


@pytest.mark.parametrize("name, over", [
    ("clean-a", {}),
    ("harsh", {}),                                         # left flight, roll, zoom drift, jitter
    ("drag", {"camera": {"flight_direction": "left"}}),
])
def test_reduce_of_the_truth_returns_the_true_trajectory(tmp_path, name, over):
    """reduce(truth pixels) gives the true x, z, theta (no effect on the measurement): to rounding."""
    tr = truth_only(tmp_path, name, **over)
    tab = tr.table
    traj = reduce(_measurements(tab), tr.config)
    # x: reduce uses the nominal t (= true t here) and x relative to the first frame (x_0 = 0)
    np.testing.assert_allclose(traj.x_m, tab["x_m"], atol=1e-9)
    np.testing.assert_allclose(traj.z_m, tab["z_m"], atol=1e-9)
    np.testing.assert_allclose(traj.theta_deg, tab["theta_deg"], atol=1e-9)
    assert traj.usable.all()


def test_truth_agrees_with_dropfilm_project(tmp_path):
    """The truth's pixels equal dropfilm.reduce.project of the c.g. trajectory (offset by the release c.g.)."""
    tr = truth_only(tmp_path, "harsh")
    tab = tr.table
    from synth.physics import STORE_RELEASE_CG_M
    t = tab["t_true_s"]
    p = project(t, tab["x_m"] + STORE_RELEASE_CG_M[0], tab["z_m"] + STORE_RELEASE_CG_M[1], tab["theta_deg"],
                tr.config, px_per_m=tab["px_per_m"], roundel_uv=np.stack([tab["roundel_u_px"], tab["roundel_v_px"]], -1),
                aircraft_axis_deg=tab["aircraft_axis_deg"], yaw_deg=tab["yaw_deg"], roundel_diam_m=0.60)
    for k in ("tail_u_px", "tail_v_px", "axis_deg", "length_px", "roundel_diam_px"):
        np.testing.assert_allclose(p[k], tab[k], atol=1e-9, err_msg=k)


def test_drag_and_interference_coefficients(tmp_path):
    tab = truth_only(tmp_path, "drag").table
    np.testing.assert_allclose(tab["CD"], 0.3, atol=1e-12)
    np.testing.assert_allclose(tab["CL"], SEED_TRUTH.cl_of(tab["alpha_deg"], tab["alpha_dot_rad_s"]), atol=1e-9)
    tr = truth_only(tmp_path, "interference")
    tab, p = tr.table, tr.effects["interference"]
    s = np.hypot(tab["x_m"] - 110.0 * tab["t_true_s"], tab["z_m"])
    decay = np.exp(-s / p["decay_length_m"])
    np.testing.assert_allclose(tab["CL"] - SEED_TRUTH.cl_of(tab["alpha_deg"], tab["alpha_dot_rad_s"]),
                               p["dCL0"] * decay, atol=1e-9)
    np.testing.assert_allclose(tab["CM"] - SEED_TRUTH.cm_of(tab["alpha_deg"], tab["alpha_dot_rad_s"]),
                               p["dCM0"] * decay, atol=1e-9)
    assert decay[0] == 1.0 and decay[-1] < 0.01


def test_ejection_initial_state(tmp_path):
    tab = truth_only(tmp_path, "ejection").table
    base = truth_only(tmp_path, "clean-b").table
    t = tab["t_true_s"]
    # z(t) - z_base(t) = w0 t to first order; at frame 2 (t = 1/64 s) the second-order terms
    # (lift changes of order 1 m/s^2) are below 1e-3 m
    assert tab["z_m"][1] - base["z_m"][1] == pytest.approx(2.0 * t[1], abs=1e-3)
    # theta(t) - theta_base(t) = q0 t to first order (moment changes: < 0.02 deg at t = 1/64 s)
    assert tab["theta_deg"][1] - base["theta_deg"][1] == pytest.approx(5.0 * t[1], abs=0.02)


def test_frame_rate_truth_times(tmp_path):
    tab = truth_only(tmp_path, "frame-rate").table
    n = tab["frame"] - 1
    t = tab["t_true_s"]
    np.testing.assert_allclose(tab["t_s"], n / 64.0)
    assert n[-1] / t[-1] == pytest.approx(60.0, rel=1e-12)            # mean rate over the film
    rate = 1.0 / np.diff(t)                                            # instantaneous rate ~ N(t_mid)
    slope = np.polyfit(0.5 * (t[1:] + t[:-1]), rate, 1)[0]
    assert slope == pytest.approx(-8.0, rel=1e-3)


def test_aircraft_motion_moves_the_roundel_and_the_axis(tmp_path):
    tr = truth_only(tmp_path, "aircraft-motion")
    tab = tr.table
    t = tab["t_true_s"]
    np.testing.assert_allclose(tab["aircraft_axis_deg"], -1.5 * t, atol=1e-9)     # nose-up pitch, right flight
    np.testing.assert_allclose(tab["axis_deg"], tab["theta_deg"] + 1.5 * t, atol=1e-9)
    # the roundel sits 0.94 m from the pivot (the aircraft's c.g.): the image shift is
    # az t^2 / 2 plus the pitch's lever-arm part (small-angle terms dropped: < 1e-3 px)
    dv = tab["roundel_v_px"] - tab["roundel_v_px"][0]
    assert dv[-1] == pytest.approx(tab["px_per_m"][0] * (-1.5 * t[-1] ** 2 + np.radians(1.5 * t[-1]) * 0.9),
                                   abs=0.01)


def test_yaw_foreshortens_and_fails_the_gate(tmp_path):
    tab = truth_only(tmp_path, "yaw").table
    yaw = tab["yaw_deg"]
    np.testing.assert_allclose(tab["length_px"], 3.0 * tab["px_per_m"] * np.cos(np.radians(yaw)))
    # the gate's default tolerance is 0.5 % of the length: cos(yaw) >= 0.995, yaw <= 5.73 deg
    np.testing.assert_array_equal(tab["gate_pass"] == 1, yaw <= np.degrees(np.arccos(0.995)))
    assert (tab["gate_pass"] == 0).sum() >= 10


def _film_bytes(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_seed_same_bytes_different_seed_different_noise(tmp_path):
    over = {**SMALL, "frames": 13}
    synth.render_film("damaged", tmp_path / "a", seed=5, overrides=over)
    synth.render_film("damaged", tmp_path / "b", seed=5, overrides=over)
    synth.render_film("damaged", tmp_path / "c", seed=6, overrides=over)
    a, b, c = (_film_bytes(tmp_path / k) for k in "abc")
    assert a == b
    frames = [k for k in a if k.startswith("frame_")]
    assert all(a[k] != c[k] for k in frames)
    # the truth does not depend on the seed when nothing random touches the geometry
    assert a["truth.csv"] == c["truth.csv"]


def test_damaged_film_on_disk(tmp_path):
    tr = synth.render_film("damaged", tmp_path / "d", seed=2, overrides={**SMALL, "frames": 14})
    names = sorted(p.name for p in (tmp_path / "d").iterdir())
    assert "frame_0012.png" not in names and "frame_0011.png" in names and "notes.txt" in names
    assert cv2.imread(str(tmp_path / "d" / "frame_0007.png")) is None           # truncated: undecodable
    assert cv2.imread(str(tmp_path / "d" / "frame_0008.png")) is not None
    tab = synth.read_truth(tmp_path / "d")
    assert list(tab["frame"]) == list(range(1, 15))
    assert tab["dropped"][11] == 1 and tab["truncated"][6] == 1 and tab["gate_pass"][11] == 0
    np.testing.assert_allclose(tab["x_m"], tr.table["x_m"], rtol=1e-9)


def test_gray16_writes_16_bit_greyscale_tiff(tmp_path):
    synth.render_film("gray16", tmp_path / "g", seed=1, overrides={**SMALL, "frames": 2})
    im = cv2.imread(str(tmp_path / "g" / "frame_0001.tif"), cv2.IMREAD_UNCHANGED)
    assert im is not None and im.dtype == np.uint16 and im.ndim == 2
    assert len(np.unique(im)) > 1000                 # uses the 16-bit range, not 8-bit values scaled


def test_noise_and_grain_are_what_the_scenario_states(tmp_path):
    """noise_percent: additive std in % of full scale; grain_percent: multiplicative std in %."""
    zero = {"blur_sigma_px": 0.0, "grain_percent": 0.0, "noise_percent": 0.0, "flicker_percent": 0.0,
            "vignetting": 0.0, "dust_per_frame": 0, "scratches": 0}
    base = {"camera": {"width_px": 640, "height_px": 480}, "frames": 2, "film": {"bit_depth": 16}}
    imgs = {}
    for key, deg in (("clean", zero), ("noise", {**zero, "noise_percent": 2.0}),
                     ("grain", {**zero, "grain_percent": 5.0})):
        synth.render_film("clean-b", tmp_path / key, seed=3, overrides={**base, "degrade": deg})
        imgs[key] = cv2.imread(str(tmp_path / key / "frame_0001.png"), cv2.IMREAD_UNCHANGED).astype(float) / 65535
    inner = (slice(10, -10), slice(10, -10))
    noise = (imgs["noise"] - imgs["clean"])[inner]
    unclipped = (imgs["clean"][inner] > 0.1) & (imgs["clean"][inner] < 0.9)
    # 2 % of full scale; the sample std of ~9e5 values is exact to 0.2 %, clipping is excluded
    assert noise[unclipped].std() == pytest.approx(0.02, rel=0.02)
    ratio = (imgs["grain"] / np.maximum(imgs["clean"], 1e-3) - 1.0)[inner][unclipped]
    assert ratio.std() == pytest.approx(0.05, rel=0.03)


FIXTURE_ARGS = ["--seed", "1", "--size", "640x480", "--frames", "30", "--set", "degrade.grain_percent=0",
                "--set", "degrade.noise_percent=0", "--set", "film.png_compression=9"]


def _same_frames(new: dict, old: dict) -> None:
    """Rendered frames against the committed ones: the same pixels, but for the last grey level
    of a few (at most 1 in 10^4; their truncated files alike: undecodable, within 1 % in size).

    The renderer's float maths runs in numpy's vector kernels (exp, sin, ...), whose last bit
    depends on the CPU's instruction set (AVX-512 or AVX2 code paths); a pixel whose value
    falls within that of a half grey level rounds the other way. Measured on an AMD EPYC (AVX2)
    against the machine that rendered the fixtures: 1-5 pixels of 307,200 per frame, by 1."""
    assert sorted(new) == sorted(old)
    for name in old:
        if not name.startswith("frame_"):
            assert new[name] == old[name], name
            continue
        a = cv2.imdecode(np.frombuffer(new[name], np.uint8), cv2.IMREAD_UNCHANGED)
        b = cv2.imdecode(np.frombuffer(old[name], np.uint8), cv2.IMREAD_UNCHANGED)
        if b is None:
            assert a is None and abs(len(new[name]) - len(old[name])) <= 0.01 * len(old[name]), name
            continue
        assert a is not None and a.shape == b.shape and a.dtype == b.dtype, name
        diff = np.abs(a.astype(np.int64) - b)
        assert diff.max() <= 1 and np.count_nonzero(diff) <= 1e-4 * diff.size, (name, diff.max(), np.count_nonzero(diff))


def test_committed_fixtures_regenerate(tmp_path):
    """fixtures/README.md's command reproduces the committed damaged film (and clean-a's truth):
    its truth and film.toml byte for byte, its frames to the grey level (:func:`_same_frames`)."""
    from pathlib import Path

    from dropfilm.cli import main
    root = Path(__file__).resolve().parents[2] / "fixtures"
    assert main(["synth", str(tmp_path / "damaged"), "--scenario", "damaged", *FIXTURE_ARGS,
                 "--set", "film.color=false"]) == 0
    _same_frames(_film_bytes(tmp_path / "damaged"), _film_bytes(root / "damaged"))
    # the colour films: their truth (drawing 30 colour frames at PNG level 9 would take 10 s)
    over = {"camera": {"width_px": 640, "height_px": 480}, "frames": 30, "film": {"png_compression": 9},
            "degrade": {"grain_percent": 0, "noise_percent": 0}}
    for name in ("clean-a", "clean-b", "clean-c"):
        synth.render_film(name, tmp_path / name, seed=1, overrides=over, frames=False)
        for f in ("truth.csv", "truth.json", "film.toml"):
            assert (tmp_path / name / f).read_bytes() == (root / name / f).read_bytes(), (name, f)
    # the rendered fixtures stay small (foreign-1, a film from another source as it was given, is apart)
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and "foreign-1" not in p.parts)
    assert total < 10e6


def test_a_loaded_scenario_takes_overrides(tmp_path):
    sc = synth.load_scenario("clean-b")
    tr = synth.render_film(sc, tmp_path / "o", seed=1, overrides={"frames": 5}, frames=False)
    assert tr.n_frames == 5 and sc.data["frames"] == 40
    with pytest.raises(InputError, match="nope"):
        sc.with_overrides({"nope": 1})


def test_cli_synth_bad_options_exit_2(tmp_path, capsys):
    from dropfilm.cli import main
    for extra in (["--size", "640"], ["--set", "frames.x=1"], ["--set", "degrade.noise=1"], ["--set", "oops"]):
        assert main(["synth", str(tmp_path / "x"), "--scenario", "clean-a", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
