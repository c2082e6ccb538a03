"""film.toml: the store, the flight condition and the film (docs/formats.md).

Every key is checked: a missing key, a wrong type, a non-positive physical
quantity or an unknown key (probably a typo) raises :class:`ConfigError` with
one line naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from dropfilm.errors import ConfigError, InputError, read_text


@dataclass(frozen=True)
class Store:
    """The store: length l, mass m, c.g. distance d from the tail, I_yy, area S."""

    length_m: float
    mass_kg: float
    cg_from_tail_m: float
    pitch_inertia_kg_m2: float
    reference_area_m2: float

    @property
    def k_yy(self) -> float:
        """Nondimensional radius of gyration K_yy = sqrt(I/m)/l."""
        return math.sqrt(self.pitch_inertia_kg_m2 / self.mass_kg) / self.length_m


@dataclass(frozen=True)
class Flight:
    """Parent aircraft true airspeed U and ambient density rho at release."""

    airspeed_m_s: float
    air_density_kg_m3: float


@dataclass(frozen=True)
class Film:
    """The camera and the print."""

    frame_rate_hz: float
    release_frame: int
    flight_direction: str = "right"
    print_px_per_mm: float | None = None
    length_tolerance_mm: float = 0.5
    roundel_diameter_m: float | None = None
    roundel_rings_m: tuple[float, ...] | None = None   # the marking's ring diameters, outer first


@dataclass(frozen=True)
class Hint:
    """A person's pixel positions on one frame (u, v), for when the automatic search needs help."""

    frame: int
    tail_px: tuple[float, float]
    nose_px: tuple[float, float]
    roundel_px: tuple[float, float] | None = None


@dataclass(frozen=True)
class FilmConfig:
    store: Store
    flight: Flight
    film: Film
    path: Path | None = None
    hint: Hint | None = None

    def mu(self) -> float:
        """Relative density mu = m / (rho S l)."""
        s = self.store
        return s.mass_kg / (self.flight.air_density_kg_m3 * s.reference_area_m2 * s.length_m)

    def delta_s(self) -> float:
        """Aerodynamic time delta = l / U, seconds."""
        return self.store.length_m / self.flight.airspeed_m_s


# The physically plausible ranges (inclusive) of the flight condition and the camera: a value outside is
# a typo or a unit slip (km/h for m/s, g/cm^3 for kg/m^3), and fed on it would make the identification
# fail deep inside a linear-algebra routine (a frame rate of 1e308 makes LAPACK print its own complaint).
FRAME_RATE_RANGE_HZ = (1.0, 100000.0)
AIRSPEED_RANGE_M_S = (1.0, 1000.0)
DENSITY_RANGE_KG_M3 = (0.01, 2.0)
MAX_FRAME_NUMBER = 2**53 - 1      # frames.MAX_FRAME_NUMBER: frame numbers stay exact in float64

# key -> (type, rule, required); rule "pos" = strictly positive (and finite), "nonneg" = >= 0, a tuple
# (low, high, unit) = within [low, high], None = no check
_SCHEMA: dict[str, dict[str, tuple[type, Any, bool]]] = {
    "store": {
        "length_m": (float, "pos", True),
        "mass_kg": (float, "pos", True),
        "cg_from_tail_m": (float, "pos", True),
        "pitch_inertia_kg_m2": (float, "pos", True),
        "reference_area_m2": (float, "pos", True),
    },
    "flight": {
        "airspeed_m_s": (float, AIRSPEED_RANGE_M_S + ("m/s",), True),
        "air_density_kg_m3": (float, DENSITY_RANGE_KG_M3 + ("kg/m^3",), True),
    },
    "film": {
        "frame_rate_hz": (float, FRAME_RATE_RANGE_HZ + ("frames/s",), True),
        "release_frame": (int, (-MAX_FRAME_NUMBER, MAX_FRAME_NUMBER, "(a frame number)"), True),
        "flight_direction": (str, None, False),
        "print_px_per_mm": (float, "pos", False),
        "length_tolerance_mm": (float, "pos", False),
        "roundel_diameter_m": (float, "pos", False),
        "roundel_rings_m": (list, "pos", False),
    },
}
_OPTIONAL_SECTIONS = ("hint",)


def _check_range(where: str, key: str, value, rule) -> None:
    """A (low, high, unit) rule: ``value`` within [low, high], else :class:`ConfigError` naming the range."""
    if isinstance(rule, tuple):
        lo, hi, unit = rule
        if not lo <= value <= hi:
            lo_s, hi_s = (f"{v:g}" if isinstance(v, float) else str(v) for v in (lo, hi))
            raise ConfigError(f"{where} {key}: must be between {lo_s} and {hi_s} {unit}, got {value!r}")


# What ``dropfilm init`` writes for a value it cannot guess (dropfilm.newfilm): a string, which no
# number key accepts; it is refused as not filled in, naming the key.
PLACEHOLDER = "FILL IN"


def _check_value(where: str, key: str, value: Any, kind: type, rule: Any) -> Any:
    if kind is not str and isinstance(value, str) and value.strip().upper().startswith(PLACEHOLDER):
        raise ConfigError(f"{where} {key}: not filled in yet (dropfilm init left \"{value}\" for a number; "
                          "see the comment above it for the unit and where to find it)")
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} {key}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} {key}: must be finite, got {value!r}")
        if rule == "pos" and value <= 0:
            raise ConfigError(f"{where} {key}: must be positive, got {value!r}")
        _check_range(where, key, value, rule)
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} {key}: expected an integer, got {type(value).__name__} {value!r}")
        _check_range(where, key, value, rule)
    elif kind is list:
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{where} {key}: expected a list of numbers, got {value!r}")
        value = tuple(_check_value(where, key, x, float, rule) for x in value)
        if any(b >= a for a, b in zip(value, value[1:])):
            raise ConfigError(f"{where} {key}: the diameters must be given outer first, each smaller, got {list(value)}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} {key}: expected a string, got {type(value).__name__} {value!r}")
    return value


def parse_config(data: dict[str, Any], name: str = "film.toml") -> FilmConfig:
    """Validate a parsed film.toml mapping and build a :class:`FilmConfig`."""
    for section in data:
        if section not in _SCHEMA and section not in _OPTIONAL_SECTIONS:
            raise ConfigError(f"{name}: unknown section [{section}] (expected store, flight, film, hint)")
    sections: dict[str, dict[str, Any]] = {}
    for section, schema in _SCHEMA.items():
        table = data.get(section)
        if table is None:
            raise ConfigError(f"{name}: missing section [{section}]")
        if not isinstance(table, dict):
            raise ConfigError(f"{name}: [{section}] must be a table")
        where = f"{name}: [{section}]"
        for key in table:
            if key not in schema:
                raise ConfigError(f"{where} {key}: unknown key (known: {', '.join(schema)})")
        values = {}
        for key, (kind, rule, required) in schema.items():
            if key not in table:
                if required:
                    raise ConfigError(f"{where} {key}: missing required key")
                continue
            values[key] = _check_value(where, key, table[key], kind, rule)
        sections[section] = values
    film = sections["film"]
    direction = film.get("flight_direction", "right")
    if direction not in ("right", "left"):
        raise ConfigError(f"{name}: [film] flight_direction: must be \"right\" or \"left\", got {direction!r}")
    store = Store(**sections["store"])
    if store.cg_from_tail_m >= store.length_m:
        raise ConfigError(f"{name}: [store] cg_from_tail_m: must be less than length_m ({store.length_m})")
    hint = parse_hint(data["hint"], f"{name}: [hint]") if "hint" in data else None
    return FilmConfig(store=store, flight=Flight(**sections["flight"]), film=Film(**film), hint=hint)


def _point(where: str, key: str, value: Any) -> tuple[float, float]:
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise ConfigError(f"{where} {key}: expected [u, v] in pixels, got {value!r}")
    return tuple(_check_value(where, key, x, float, None) for x in value)


def parse_hint(table: Any, where: str = "[hint]") -> Hint:
    """A ``[hint]`` table (frame, tail_px, nose_px, optional roundel_px) as a :class:`Hint`."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    known = ("frame", "tail_px", "nose_px", "roundel_px")
    for key in table:
        if key not in known:
            raise ConfigError(f"{where} {key}: unknown key (known: {', '.join(known)})")
    for key in ("frame", "tail_px", "nose_px"):
        if key not in table:
            raise ConfigError(f"{where} {key}: missing required key")
    frame = _check_value(where, "frame", table["frame"], int, None)
    tail, nose = _point(where, "tail_px", table["tail_px"]), _point(where, "nose_px", table["nose_px"])
    if math.hypot(nose[0] - tail[0], nose[1] - tail[1]) < 8.0:
        raise ConfigError(f"{where}: tail_px and nose_px are under 8 px apart")
    roundel = _point(where, "roundel_px", table["roundel_px"]) if "roundel_px" in table else None
    return Hint(frame=frame, tail_px=tail, nose_px=nose, roundel_px=roundel)


# the command line's hint words (``--hint tail=U,V ...``) and the [hint] keys they stand for
HINT_OPTION_KEYS = {"tail": "tail_px", "nose": "nose_px", "roundel": "roundel_px", "frame": "frame"}


def hint_from_option(items, default_frame: int, where: str = "--hint") -> Hint:
    """The command line's hint, the words ``tail=U,V nose=U,V [roundel=U,V] [frame=N]`` (pixels: u from
    the left edge, v down from the top), as a :class:`Hint`; ``frame`` defaults to ``default_frame``.
    The [hint] table's rules apply (:func:`parse_hint`). :class:`InputError` (one line) on a word that
    is not one of these, a key given twice, a value that is not two numbers (or a frame number)."""
    if isinstance(items, str):
        items = items.split()
    table: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().lower()
        if not sep or key not in HINT_OPTION_KEYS:
            raise InputError(f"{where} {item!r}: expected KEY=VALUE with KEY one of tail, nose, roundel, frame "
                             f"(e.g. {where} tail=412,305 nose=598,322)")
        name = HINT_OPTION_KEYS[key]
        if name in table:
            raise InputError(f"{where}: {key} given twice")
        if key == "frame":
            try:
                table[name] = int(value)
            except ValueError:
                raise InputError(f"{where} {item!r}: expected a frame number (an integer)") from None
            continue
        try:
            pt = [float(x) for x in value.split(",")]
        except ValueError:
            pt = []
        if len(pt) != 2 or not all(math.isfinite(x) for x in pt):
            raise InputError(f"{where} {item!r}: expected {key}=U,V, two pixel coordinates (e.g. {key}=412.5,305)")
        table[name] = pt
    for key in ("tail", "nose"):
        if HINT_OPTION_KEYS[key] not in table:
            raise InputError(f"{where}: {key}=U,V is missing (the store's {key} in pixels; both ends are needed)")
    table.setdefault("frame", int(default_frame))
    return parse_hint(table, where)


def load_config(path: str | Path) -> FilmConfig:
    """Read and validate a film.toml file."""
    path = Path(path)
    text = read_text(path, ConfigError, "film.toml not found")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({str(exc).splitlines()[0]})") from None
    cfg = parse_config(data, str(path))
    return FilmConfig(store=cfg.store, flight=cfg.flight, film=cfg.film, path=path, hint=cfg.hint)


def config_to_toml(cfg: FilmConfig) -> str:
    """Write a config back as film.toml text (used by the renderer and tests)."""
    lines = []
    for section, obj in (("store", cfg.store), ("flight", cfg.flight), ("film", cfg.film)):
        lines.append(f"[{section}]")
        for f in fields(obj):
            v = getattr(obj, f.name)
            if v is None:
                continue
            if isinstance(v, str):
                lines.append(f'{f.name} = "{v}"')
            elif isinstance(v, tuple):
                lines.append(f"{f.name} = [{', '.join(repr(float(x)) for x in v)}]")
            else:
                lines.append(f"{f.name} = {v!r}")
        lines.append("")
    if cfg.hint is not None:
        h = cfg.hint
        lines += ["[hint]", f"frame = {h.frame}", f"tail_px = [{h.tail_px[0]!r}, {h.tail_px[1]!r}]",
                  f"nose_px = [{h.nose_px[0]!r}, {h.nose_px[1]!r}]"]
        if h.roundel_px is not None:
            lines.append(f"roundel_px = [{h.roundel_px[0]!r}, {h.roundel_px[1]!r}]")
        lines.append("")
    return "\n".join(lines)
