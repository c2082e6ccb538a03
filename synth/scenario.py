"""Scenarios: small TOML files in ``synth/scenarios/`` that describe one synthetic film.

A scenario names the store, the flight condition, the release attitude, the
camera, the degradations of the film and the concealed physics (contract
effect ids). A file may start from another with ``base = "clean-b"``; its
tables are then merged key by key over the base. Every key must be one of
:data:`DEFAULTS` (a typo raises :class:`dropfilm.errors.InputError` naming the
file and the key); effect parameters must be the contract's names.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from dropfilm.errors import InputError

SCENARIO_DIR = "scenarios"

# Every key a scenario may set, with its default. Physical units in the names.
DEFAULTS: dict[str, Any] = {
    "description": "",
    "kind": "clean",                 # the README picture group this scenario illustrates
    "frames": 40,                    # number of frames (release frame included)
    "randomize": False,              # draw the film's look from the seed (synth.appearance); the physics stay
    "store": {                       # written to film.toml [store]
        "length_m": 3.0, "mass_kg": 199.5, "cg_from_tail_m": 1.815,
        "pitch_inertia_kg_m2": 55.6, "reference_area_m2": 0.0707,
    },
    "shape": {                       # the store's outline (seed Fig. 1): elliptic nose + cylinder + elliptic tail
        "diameter_m": 0.30, "nose_length_m": 0.85, "tail_length_m": 0.75,
        "fin": True, "fin_span_m": 0.14, "fin_root_m": 0.38,
    },
    "flight": {"airspeed_m_s": 110.0, "air_density_kg_m3": 1.112},
    "release": {"theta_deg": 2.25},  # release attitude (nose-down positive); w0, q0 only via [effects.ejection]
    "film": {                        # what film.toml says of the film (nominal)
        "frame_rate_hz": 64.0, "release_frame": 1, "print_px_per_mm": 0.0,
        "write_roundel_diameter": True, "format": "png", "bit_depth": 8, "color": True,
        "jpeg_quality": 92, "png_compression": 1, "dropped_frames": [], "truncated_frames": [], "stray_files": [],
    },
    "camera": {
        "width_px": 1600, "height_px": 1200,
        "px_per_m": 140.0,           # image scale at a width of 1600 px (scales with width_px)
        "roundel_u_frac": 0.56,      # roundel's image position at release, fraction of width (right-flying)
        "roundel_v_frac": 0.17,      # ... fraction of height
        "flight_direction": "right",
        "roll_deg": 0.0,             # chase camera roll relative to the aircraft, deg (image angle)
        "roll_rate_deg_s": 0.0,
        "zoom_rate_per_s": 0.0,      # relative change of the image scale per second
        "jitter_px": 0.0,            # std of the frame-to-frame shake of the view, px (at 1600 px width)
        "jitter_roll_deg": 0.0,      # std of the frame-to-frame roll shake, deg
    },
    "scene": {
        "sky_top_rgb": [0.36, 0.52, 0.78], "sky_horizon_rgb": [0.72, 0.80, 0.90],
        "cloud_cover": 0.35,         # 0 = clear, 1 = overcast
        "cloud_drift_px_per_frame": 1.5,
        "store_contrast": 0.45,      # (sky - store) / sky at the store's mean shade
        "fuselage_rgb": [0.55, 0.57, 0.56],
    },
    "degrade": {
        "blur_sigma_px": 0.0,        # Gaussian optical blur, px
        "grain_percent": 0.0,        # film grain, std as % of the local signal (multiplicative, ~1.5 px grains)
        "noise_percent": 0.0,        # scan/sensor noise, std as % of full scale (additive, white)
        "flicker_percent": 0.0,      # exposure flicker, std of the per-frame gain, %
        "vignetting": 0.0,           # fractional darkening at the image corners
        "dust_per_frame": 0,         # dust specks per frame
        "scratches": 0,              # vertical scratches persisting along the film
    },
    "yaw": {                         # out-of-plane yaw of the store (foreshortens it)
        "start_frame": 0, "rate_deg_per_frame": 0.0, "max_deg": 0.0,
    },
    "effects": {},                   # concealed physics: {effect id: {contract parameter: value}}
}

# Contract effect ids and their parameters (contract.md), with the values meaning "absent".
EFFECT_PARAMS: dict[str, dict[str, float]] = {
    "drag": {"CD0": 0.0},
    "interference": {"dCL0": 0.0, "dCM0": 0.0, "decay_length_m": 1.0},
    "ejection": {"w0_m_s": 0.0, "q0_deg_s": 0.0},
    "frame-rate": {"frame_rate_hz": 64.0, "drift_hz_per_s": 0.0},
    "aircraft-motion": {"az_m_s2": 0.0, "pitch_rate_deg_s": 0.0},
}
# Parameters a scenario may give, absent from truth.json unless given (so that the scenarios
# written before them render byte for byte as they did): a steady pull-up (< 0) or push-over
# (> 0) at this pitch rate, deg/s nose-down positive, and an axial acceleration, m/s^2.
OPTIONAL_PARAMS: dict[str, dict[str, float]] = {
    "aircraft-motion": {"manoeuvre_deg_s": 0.0, "ax_m_s2": 0.0},
}


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario: ``name`` and the full nested parameter mapping ``data``."""

    name: str
    data: dict
    source: str = ""

    @property
    def description(self) -> str:
        return str(self.data["description"])

    def with_overrides(self, overrides: dict) -> "Scenario":
        """This scenario with a nested mapping of overrides merged over it (checked like a file)."""
        _check(overrides, DEFAULTS, "overrides:")
        data = _merge(self.data, overrides)
        _validate(data, f"{self.name}:")
        return Scenario(name=self.name, data=data, source=self.source)


def _scenario_files() -> dict[str, Path]:
    folder = resources.files("synth") / SCENARIO_DIR
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if str(p).endswith(".toml")}


def _merge(base: dict, top: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _check(data: dict, ref: dict, where: str) -> None:
    for k, v in data.items():
        if where.endswith(" effects"):
            if k not in EFFECT_PARAMS:
                raise InputError(f"{where}.{k}: unknown effect id (known: {', '.join(EFFECT_PARAMS)})")
            if not isinstance(v, dict):
                raise InputError(f"{where}.{k}: must be a table of parameters")
            for p, val in v.items():
                known = {**EFFECT_PARAMS[k], **OPTIONAL_PARAMS.get(k, {})}
                if p not in known:
                    raise InputError(f"{where}.{k}.{p}: unknown parameter (known: {', '.join(known)})")
                if isinstance(val, bool) or not isinstance(val, (int, float)):
                    raise InputError(f"{where}.{k}.{p}: expected a number, got {val!r}")
            continue
        if k not in ref:
            raise InputError(f"{where} {k}: unknown key (known: {', '.join(ref)})")
        if isinstance(ref[k], dict):
            if not isinstance(v, dict):
                raise InputError(f"{where} {k}: must be a table")
            _check(v, ref[k], f"{where} [{k}]" if k != "effects" else f"{where} effects")
        elif isinstance(ref[k], bool):
            if not isinstance(v, bool):
                raise InputError(f"{where} {k}: expected true or false, got {v!r}")
        elif isinstance(ref[k], (int, float)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"{where} {k}: expected a number, got {v!r}")
        elif isinstance(ref[k], str) and not isinstance(v, str):
            raise InputError(f"{where} {k}: expected a string, got {v!r}")
        elif isinstance(ref[k], list) and not isinstance(v, list):
            raise InputError(f"{where} {k}: expected a list, got {v!r}")


def _read(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: scenario not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({str(exc).splitlines()[0]})") from None


def _resolve(path: Path, files: dict[str, Path], depth: int = 0) -> dict:
    raw = _read(path)
    base = raw.pop("base", None)
    if base is None:
        return raw
    if depth > 8 or base not in files:
        raise InputError(f"{path}: base {base!r} is not a scenario (known: {', '.join(sorted(files))})")
    return _merge(_resolve(files[base], files, depth + 1), raw)


def list_scenarios() -> dict[str, str]:
    """The built-in scenarios: ``{name: one-line description}``, sorted by name."""
    files = _scenario_files()
    return {name: load_scenario(name).description for name in sorted(files)}


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load a built-in scenario by name, or a scenario TOML file by path.

    Parameters
    ----------
    name_or_path : a built-in name (``"clean-a"``) or the path of a ``.toml`` file.
    overrides : nested mapping merged over the scenario, e.g.
        ``{"camera": {"width_px": 640, "height_px": 480}, "frames": 30}``.

    Raises
    ------
    InputError : unknown scenario, unknown key or a value of the wrong type.
    """
    files = _scenario_files()
    text = str(name_or_path)
    if text in files:
        path, name = files[text], text
    elif text.endswith(".toml"):
        path, name = Path(text), Path(text).stem
    else:
        raise InputError(f"scenario {text!r}: unknown (known: {', '.join(sorted(files))})")
    raw = _resolve(path, files)
    where = f"{path.name}:"
    _check(raw, DEFAULTS, where)
    data = _merge(DEFAULTS, raw)
    if overrides:
        _check(overrides, DEFAULTS, "overrides:")
        data = _merge(data, overrides)
    _validate(data, where)
    return Scenario(name=name, data=data, source=str(path))


def _validate(d: dict, where: str) -> None:
    cam = d["camera"]
    if cam["flight_direction"] not in ("right", "left"):
        raise InputError(f"{where} [camera] flight_direction: must be \"right\" or \"left\"")
    if int(cam["width_px"]) < 64 or int(cam["height_px"]) < 48:
        raise InputError(f"{where} [camera] width_px/height_px: image too small (at least 64 x 48)")
    if int(d["frames"]) < 2:
        raise InputError(f"{where} frames: at least 2 frames")
    film = d["film"]
    if film["format"] not in ("png", "jpg", "tif"):
        raise InputError(f"{where} [film] format: must be png, jpg or tif")
    if film["bit_depth"] not in (8, 16):
        raise InputError(f"{where} [film] bit_depth: must be 8 or 16")
    if film["bit_depth"] == 16 and film["format"] == "jpg":
        raise InputError(f"{where} [film] bit_depth: JPEG frames are 8-bit")
    if int(film["release_frame"]) != 1:
        raise InputError(f"{where} [film] release_frame: the renderer starts the film at release (1)")
