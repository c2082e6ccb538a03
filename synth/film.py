"""render_film: a scenario and a seed -> a film folder (film.toml + frames) and its truth.

Writes ``out_dir/film.toml``, ``out_dir/frame_0001.png ...`` (or .jpg/.tif), and the truth
``out_dir/truth.csv`` (one row per frame, dropped frames included) and
``out_dir/truth.json`` (scenario, seed, concealed effects in the contract's parameter
names, true coefficients, conventions). All randomness comes from
``numpy.random.default_rng(seed)``: the same scenario and seed give the same bytes.

With ``randomize`` (always on for the ``random`` scenario) the film's look is drawn from the
seed (:mod:`synth.appearance`) and written to truth.json under ``appearance``; the trajectory
is the scenario's, the look changes the picture only.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from dropfilm.aero import SEED_TRUTH
from dropfilm.config import FilmConfig, config_to_toml
from dropfilm.errors import InputError
from dropfilm.trajectory import atomic_write_text

from synth import appearance as looks
from synth import physics, render

try:                      # tifffile writes TIFF ten times faster than cv2; cv2 is the fallback
    import tifffile
except ImportError:       # pragma: no cover - tifffile is in the project's environment
    tifffile = None
from synth.degrade import degrade_frame, quantize, scratch_tracks, to_gray
from synth.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

TRUTH_COLUMNS = ("frame", "t_s", "t_true_s", "dropped", "roundel_u_px", "roundel_v_px", "roundel_diam_px",
                 "aircraft_axis_deg", "tail_u_px", "tail_v_px", "axis_deg", "length_px", "px_per_m",
                 "x_m", "z_m", "theta_deg", "alpha_deg", "alpha_dot_rad_s", "CL", "CD", "CM", "yaw_deg",
                 "gate_pass", "truncated")
_INT_COLUMNS = ("frame", "dropped", "gate_pass", "truncated")


@dataclass(frozen=True)
class FilmTruth:
    """The truth of a rendered film.

    ``table``: column name -> array (T,), the columns of truth.csv (TRUTH_COLUMNS);
    ``effects``: contract effect id -> parameters; ``coefficients``: the store's true
    C_L (Eq. 13) and C_M (Eq. 12b) coefficients; ``config``: the film.toml written.
    """

    scenario: str
    seed: int
    table: dict
    effects: dict
    coefficients: dict
    config: FilmConfig
    out_dir: Path
    files: tuple = field(default=())

    @property
    def n_frames(self) -> int:
        return int(len(self.table["frame"]))


def truth_table(sc: Scenario, cfg: FilmConfig, seed: int):
    """Trajectory, camera and per-frame truth columns (no drawing). Returns (table, geometry, camera, effects)."""
    rng = np.random.default_rng([seed, 1])
    n = int(sc.data["frames"])
    frames = np.arange(1, n + 1)
    effects = physics.effect_params(sc)
    t_nom = (frames - cfg.film.release_frame) / cfg.film.frame_rate_hz        # Eq. 4
    t_true = physics.true_times(frames, cfg, effects)
    sim = physics.simulate_truth(sc, cfg, t_true, effects)
    if not np.all(np.isfinite(sim.z_m)):
        raise InputError(f"scenario {sc.name}: the store tumbles (|alpha| > 90 deg) within the film")
    roundel, phi = physics.aircraft_pose(t_true, effects, cfg.flight.airspeed_m_s)
    U = cfg.flight.airspeed_m_s
    cg = np.array(physics.STORE_RELEASE_CG_M)[None, :] + np.stack([sim.x_m - U * t_true, sim.z_m], -1)
    geo = physics.FrameGeometry(roundel_XZ=roundel, phi=phi, cg_XZ=cg, theta=np.radians(sim.theta_deg),
                                yaw_deg=physics.yaw_schedule(sc, frames))
    cam = physics.make_camera(sc, t_nom, rng)
    meas = physics.measurements(geo, cam, cfg)
    dropped = np.isin(frames, sc.data["film"]["dropped_frames"])
    truncated = np.isin(frames, sc.data["film"]["truncated_frames"]) & ~dropped
    gate = physics.gate_pass(meas["length_px"], cam.k, ~dropped & ~truncated, cfg)
    table = dict(frame=frames, t_s=t_nom, t_true_s=t_true, dropped=dropped.astype(int), **meas,
                 x_m=sim.x_m, z_m=sim.z_m, theta_deg=sim.theta_deg, alpha_deg=sim.alpha_deg,
                 alpha_dot_rad_s=sim.alpha_dot, CL=sim.CL, CD=sim.CD, CM=sim.CM, yaw_deg=geo.yaw_deg,
                 gate_pass=gate.astype(int), truncated=truncated.astype(int))
    return {k: np.asarray(table[k]) for k in TRUTH_COLUMNS}, geo, cam, effects


def _store_colour(scene: dict) -> np.ndarray:
    sky = 0.5 * (np.asarray(scene["sky_top_rgb"]) + np.asarray(scene["sky_horizon_rgb"]))
    mean_shade = float(render.store_shade(np.linspace(-1, 1, 201)).mean())     # across the body
    metal = np.array([0.93, 0.95, 1.0])
    lum = float(sky @ [0.2126, 0.7152, 0.0722]) * (1.0 - scene["store_contrast"])
    return (metal * lum / mean_shade / float(metal @ [0.2126, 0.7152, 0.0722])).astype(np.float32)


def render_frames(sc: Scenario, cfg: FilmConfig, seed: int, geo, cam, look: dict | None = None,
                  t_true: np.ndarray | None = None, masks: dict | None = None):
    """Yield (index, linear float32 image) for every frame, degraded per the scenario.

    With ``look`` (a :func:`synth.appearance.draw_appearance` dict) the frames are drawn in that
    look (:func:`render_look_frames`; ``t_true``, the frames' true times, moves the terrain);
    without, in the scenario's own look, as always.
    """
    if look is not None:
        yield from render_look_frames(sc, cfg, seed, geo, cam, look, t_true, masks)
        return
    d = sc.data
    rng = np.random.default_rng([seed, 2])
    W, H = cam.width, cam.height
    sky = render.render_sky(W, H, d["scene"], rng)
    layer = np.dstack(render.render_aircraft(cam, d["scene"], rng))
    colour = _store_colour(d["scene"])
    scratches = scratch_tracks(int(d["degrade"]["scratches"]), W, rng)
    cache: dict = {}
    drift = d["scene"]["cloud_drift_px_per_frame"] * cam.sgn * W / 1600.0
    for i in range(geo.theta.size):
        img = render.sky_frame(sky, W, H, drift * i)
        M = render.aircraft_warp(cam, i, geo.roundel_XZ[i], float(geo.phi[i]))
        render.composite_aircraft(img, layer, M)
        render.draw_store(img, cam, i, geo.cg_XZ[i], float(geo.theta[i]), float(geo.yaw_deg[i]), d["shape"],
                          cfg.store.length_m, cfg.store.cg_from_tail_m, colour)
        if not d["film"]["color"]:
            img = to_gray(img)
        yield i, degrade_frame(img, d["degrade"], rng, i, scratches, cache)


def render_look_frames(sc: Scenario, cfg: FilmConfig, seed: int, geo, cam, look: dict,
                       t_true: np.ndarray | None = None, masks: dict | None = None):
    """Yield (index, linear float32 image) for every frame, drawn in ``look`` and degraded per the scenario.

    The textures (sky, terrain, camouflage, weathering) come from the look's texture generator
    (:func:`synth.appearance.look_generators`), one child each for the background, the aircraft
    and the store, so that a change of one part of a look leaves the others' textures alone;
    the degradation's randomness is ``default_rng([seed, 2])``, as without a look. ``masks``
    (a dict) receives the store's coverage masks of the frame last yielded
    (:func:`synth.render.draw_store_look`).
    """
    d = sc.data
    rng = np.random.default_rng([seed, 2])
    _, texture = looks.look_generators(seed)
    rng_bg, rng_ac, rng_store = texture.spawn(3)
    W, H = cam.width, cam.height
    n = geo.theta.size
    if t_true is None:
        t_true = np.arange(n) / cfg.film.frame_rate_hz
    bgd = look["background"]
    background = render.Background(cam, bgd, t_true, cfg.flight.airspeed_m_s, rng_bg)
    layer = np.dstack(render.render_aircraft_look(cam, look, rng_ac))
    if bgd["kind"] == "terrain":
        ground = np.mean(looks.TERRAIN_PALETTES[bgd["palette"]], axis=0)
    else:
        ground = np.asarray(bgd.get("ground_rgb", (0.12, 0.11, 0.09)))
    store = render.StoreLook(look["store"], cfg.store.length_m, float(cam.k[0]), cam.sgn,
                             bgd["sky_top_rgb"], ground, rng_store)
    scratches = scratch_tracks(int(d["degrade"]["scratches"]), W, rng)
    cache: dict = {}
    gain = np.float32(look["exposure"] * (1.0 - look["veil"]))
    veil = (np.float32(look["veil"] * look["exposure"]) * np.asarray(bgd["sky_horizon_rgb"], np.float32))
    for i in range(n):
        img = background.frame(i)
        M = render.aircraft_warp(cam, i, geo.roundel_XZ[i], float(geo.phi[i]))
        render.composite_aircraft(img, layer, M)
        render.draw_store_look(img, cam, i, geo.cg_XZ[i], float(geo.theta[i]), float(geo.yaw_deg[i]), store,
                               cfg.store.length_m, cfg.store.cg_from_tail_m, masks)
        # exposure and veiling glare (lens flare, haze between the camera and the aircraft)
        img *= gain
        img += veil
        if not d["film"]["color"]:
            img = to_gray(img)
        yield i, degrade_frame(img, d["degrade"], rng, i, scratches, cache)


def resolve_look(scenario: str | Scenario, seed: int, overrides: dict | None = None, *, randomize: bool = False,
                 appearance: dict | None = None) -> tuple[Scenario, dict | None]:
    """The scenario to render and its look (None: the scenario's own look).

    A look is drawn when ``randomize`` is given, when the scenario (or an override) sets
    ``randomize = true``, or is taken as given in ``appearance``. Its film-level choices
    (:func:`synth.appearance.scenario_overrides`) are merged over the scenario, and the
    caller's ``overrides`` over those (an explicit override wins; the look then lists the
    keys under ``"overridden"``).
    """
    if isinstance(scenario, Scenario):
        sc = scenario.with_overrides(overrides) if overrides else scenario
    else:
        sc = load_scenario(scenario, overrides)
    if not (randomize or appearance is not None or sc.data["randomize"]):
        return sc, None
    look = dict(appearance) if appearance is not None else looks.appearance_for_seed(seed)
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    set_by_look = looks.scenario_overrides(look)
    sc = base.with_overrides(set_by_look)
    if overrides:
        sc = sc.with_overrides(overrides)
        clash = sorted(f"{sec}.{key}" for sec, tab in set_by_look.items() for key in tab
                       if isinstance(overrides.get(sec), dict) and key in overrides[sec])
        if clash:
            look["overridden"] = clash
    return sc, look


def _encode(img: np.ndarray, fmt: str, bit_depth: int, jpeg_quality: int, png_compression: int = 1) -> bytes:
    q = quantize(img, bit_depth)
    if fmt == "tif" and tifffile is not None:
        buf = io.BytesIO()
        tifffile.imwrite(buf, q, photometric="minisblack" if q.ndim == 2 else "rgb", metadata=None)
        return buf.getvalue()
    if q.ndim == 3:
        q = cv2.cvtColor(q, cv2.COLOR_RGB2BGR)            # cv2 wants BGR
    ext = {"png": ".png", "jpg": ".jpg", "tif": ".tif"}[fmt]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpg" else []
    if fmt == "png":
        params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        if png_compression <= 1:
            # fast: one filter (the default tries them all, 3x slower) and Huffman coding only
            # (string matching gains nothing on grainy frames); smaller and 30 % faster
            params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
                       cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    ok, buf = cv2.imencode(ext, q, params)
    if not ok:
        raise RuntimeError(f"cv2 could not encode a {fmt} frame")
    return buf.tobytes()


def _write_truth_csv(path: Path, table: dict) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for r in range(len(table["frame"])):
        w.writerow([int(table[c][r]) if c in _INT_COLUMNS else f"{float(table[c][r]):.10g}"
                    for c in TRUTH_COLUMNS])
    atomic_write_text(path, buf.getvalue())


def read_truth(out_dir: str | Path) -> dict:
    """Read ``truth.csv`` back as a dict of column arrays (ints for the integer columns)."""
    path = Path(out_dir) / "truth.csv"
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([int(r[c]) if c in _INT_COLUMNS else float(r[c]) for r in rows]) for c in TRUTH_COLUMNS}


def render_film(scenario: str | Scenario, out_dir, seed: int = 0, *, overrides: dict | None = None,
                frames: bool = True, randomize: bool = False, appearance: dict | None = None) -> FilmTruth:
    """Render a scenario to ``out_dir`` (film.toml, frames, truth.csv, truth.json).

    Parameters
    ----------
    scenario : a built-in scenario name, a scenario TOML path, or a :class:`Scenario`.
    out_dir : folder to write (created; existing frame files of the same names are replaced).
    seed : seeds every random thing (noise, clouds, jitter, dust).
    overrides : nested mapping merged over the scenario (see :func:`load_scenario`).
    frames : False writes film.toml and the truth only (fast; for tests of the truth).
    randomize : draw the film's look from the seed (:mod:`synth.appearance`; always on for the
        ``random`` scenario), written to truth.json under ``appearance``.
    appearance : render in this look (a dict as truth.json's ``appearance``) instead of the seed's.

    Returns
    -------
    FilmTruth
    """
    sc, look = resolve_look(scenario, seed, overrides, randomize=randomize, appearance=appearance)
    cfg = physics.film_config(sc)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, geo, cam, effects = truth_table(sc, cfg, seed)
    film = sc.data["film"]
    written = []
    if frames:
        ext = film["format"]

        def write(i: int, img: np.ndarray) -> str:
            data = _encode(img, ext, int(film["bit_depth"]), int(film["jpeg_quality"]), int(film["png_compression"]))
            if table["truncated"][i]:
                data = data[: len(data) * 2 // 5]
            name = f"frame_{int(table['frame'][i]):04d}.{ext}"
            (out / name).write_bytes(data)
            return name

        # encoding (which releases the GIL) overlaps the drawing of the next frame;
        # each frame is encoded on its own, so the bytes do not depend on the timing
        with ThreadPoolExecutor(max_workers=2) as pool:
            pending: list = []
            for i, img in render_frames(sc, cfg, seed, geo, cam, look, table["t_true_s"]):
                if table["dropped"][i]:
                    continue
                pending.append(pool.submit(write, i, img))
                if len(pending) > 2:
                    written.append(pending.pop(0).result())
            written.extend(f.result() for f in pending)
        for name in film["stray_files"]:
            (out / name).write_text("Drop test notes: roll 3, scanned at 1600 dpi. Frame 7 was damaged.\n",
                                    encoding="utf-8")
    atomic_write_text(out / "film.toml", config_to_toml(cfg))
    _write_truth_csv(out / "truth.csv", table)
    coeffs = SEED_TRUTH.as_dict()
    doc = {
        "scenario": sc.name, "seed": int(seed), "description": sc.description,
        "effects": effects, "coefficients": coeffs,
        "release": {"theta_deg": float(sc.data["release"]["theta_deg"]),
                    "w0_m_s": effects.get("ejection", {}).get("w0_m_s", 0.0),
                    "q0_deg_s": effects.get("ejection", {}).get("q0_deg_s", 0.0)},
        "out_of_plane_yaw": dict(sc.data["yaw"]),
        "camera": {k: v for k, v in sc.data["camera"].items()},
        "degrade": dict(sc.data["degrade"]),
        "dropped_frames": [int(f) for f in table["frame"][table["dropped"] == 1]],
        "truncated_frames": [int(f) for f in table["frame"][table["truncated"] == 1]],
        "notes": ("x_m, z_m: store c.g., inertial (x includes U t_true), from its release position; theta_deg "
                  "inertial; axis_deg = theta - aircraft pitch; pixel columns as a perfect reader reports "
                  "them (dropfilm.reduce conventions); t_s nominal (film.toml), t_true_s the true exposure time."),
    }
    if look is not None:
        doc["appearance"] = look
    atomic_write_text(out / "truth.json", json.dumps(doc, indent=1, sort_keys=False) + "\n")
    log.info("rendered %s (seed %d): %d frames to %s", sc.name, seed, len(written), out)
    return FilmTruth(scenario=sc.name, seed=int(seed), table=table, effects=effects, coefficients=coeffs,
                     config=cfg, out_dir=out, files=tuple(written))


def render_frame(scenario: str | Scenario, frame: int = 1, seed: int = 0, *, overrides: dict | None = None,
                 randomize: bool = False, appearance: dict | None = None, masks: dict | None = None):
    """One frame as render_film draws it, before encoding: (linear float32 image, truth table, look).

    For checks of the drawing against the truth: nothing is written. ``frame`` is the frame
    number (1 = release); the frames before it are drawn too (the degradation's random stream
    runs through them). With a look, ``masks`` (a dict) receives the store's coverage masks
    of that frame: "body" (the body of revolution alone) and "fins", full-frame float32.
    """
    sc, look = resolve_look(scenario, seed, overrides, randomize=randomize, appearance=appearance)
    cfg = physics.film_config(sc)
    table, geo, cam, _ = truth_table(sc, cfg, seed)
    for i, img in render_frames(sc, cfg, seed, geo, cam, look, table["t_true_s"], masks):
        if i == frame - 1:
            return img, table, look
    raise InputError(f"frame {frame}: the film has {geo.theta.size} frames")
