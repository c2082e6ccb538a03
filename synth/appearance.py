"""Random looks: what a film looks like, drawn from the seed (``randomize``; always on for ``random``).

The frame reader must work on the range of looks real drop-test film shows, not on synth's
one look. :func:`draw_appearance` draws a *look* from a generator: the store's paint
(lighter or darker than what is behind it, or both along its outline; light from any side;
matt or metallic; bands, stripes, stencils), its shape (fins none, dorsal, ventral or
cruciform; ellipsoidal or ogive nose and tail), the roundel (2-4 rings in any colours, low
visibility, an outer ring that nearly matches the fuselage), the aircraft (fuselage tone,
panel lines, stencils, wing and pylon shapes, stores on neighbouring pylons), the background
(clear, cumulus, overcast, haze, terrain), the degradation class (mild or heavy), the flight
direction and the output format. It renders nothing and is cheap; the result is plain JSON
(names, numbers, lists), written to truth.json under ``appearance``.

The look changes the picture only. The trajectory and the scenario's physics are untouched;
:func:`scenario_overrides` turns the look's film-level choices (flight direction, camera
shake, format, degradation strengths) into scenario keys, which change the truth's pixel
columns through the same code as any scenario does.

Randomness: ``numpy.random.default_rng(seed).spawn(2)`` gives the look's generator and the
textures' generator (:func:`look_generators`); the trajectory's and the degradation's
generators (``default_rng([seed, 1])``, ``default_rng([seed, 2])`` in synth.film) are not
touched, so the camera's shake and the noise stay those of the same seed without a look.
"""

from __future__ import annotations

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])
LOOK_VERSION = 1

BACKGROUNDS = ("clear", "cumulus", "overcast", "haze", "terrain")
FIN_LAYOUTS = ("none", "dorsal", "ventral", "cruciform")
TIP_SHAPES = ("ellipsoidal", "ogive")
STORE_TONES = ("darker", "lighter", "both")
FINISHES = ("matt", "metallic")

# Paint hues (linear RGB); the tone draw rescales their luma against the background.
STORE_PAINTS = {
    "olive": (0.16, 0.18, 0.09), "dark_grey": (0.10, 0.10, 0.11), "light_grey": (0.55, 0.56, 0.57),
    "white": (0.80, 0.80, 0.78), "aluminium": (0.60, 0.62, 0.66), "sand": (0.52, 0.42, 0.26),
    "dark_green": (0.06, 0.11, 0.06), "black": (0.03, 0.03, 0.035), "blue_grey": (0.25, 0.30, 0.36),
    "dayglo": (0.90, 0.22, 0.04),
}
FUSELAGE_PAINTS = {
    "grey": (0.30, 0.31, 0.32), "dark_sea_grey": (0.12, 0.14, 0.16), "green": (0.10, 0.14, 0.08),
    "sand": (0.45, 0.36, 0.22), "white": (0.80, 0.80, 0.80), "blue_grey": (0.22, 0.27, 0.33),
    "aluminium": (0.55, 0.57, 0.60), "light_grey": (0.50, 0.50, 0.52),
}
MARK_COLOURS = {
    "black": (0.02, 0.02, 0.02), "white": (0.85, 0.85, 0.83), "yellow": (0.85, 0.62, 0.03),
    "red": (0.60, 0.04, 0.04), "brown": (0.20, 0.09, 0.03), "blue": (0.03, 0.08, 0.35),
    "green": (0.03, 0.25, 0.05),
}
_R = {"blue": (0.03, 0.07, 0.30), "white": (0.85, 0.85, 0.83), "red": (0.60, 0.04, 0.05),
      "saffron": (0.95, 0.38, 0.04), "green": (0.03, 0.30, 0.06), "yellow": (0.85, 0.65, 0.03),
      "black": (0.02, 0.02, 0.02), "orange": (0.95, 0.30, 0.02), "light_blue": (0.25, 0.50, 0.80)}
# National markings, outer ring first.
ROUNDEL_PALETTES = {
    "uk": ("blue", "white", "red"), "india": ("saffron", "white", "green"), "france": ("red", "white", "blue"),
    "italy": ("green", "white", "red"), "netherlands": ("red", "white", "blue", "orange"),
    "type_a1": ("yellow", "blue", "white", "red"), "japan": ("white", "red"), "finland": ("white", "light_blue"),
    "brazil": ("green", "yellow", "blue"), "belgium": ("red", "yellow", "black"),
}
STORE_WORDS = ("FUEL", "370 GAL", "NO STEP", "LIFT HERE", "LOT 4471", "TANK ASSY", "820 KG", "DANGER",
               "FUZE", "ARMING", "SUSPEND", "JP-8", "EMPTY", "TEST 07", "HANDLE", "NO PUSH")
AIRCRAFT_WORDS = ("NO STEP", "RESCUE", "DANGER", "JET INTAKE", "FUEL", "WALKWAY", "LIFT", "EARTH", "OXYGEN",
                  "GROUND POWER", "NO PUSH", "HYD")


def look_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The look's and the textures' generators: ``numpy.random.default_rng(seed).spawn(2)``."""
    look, texture = np.random.default_rng(seed).spawn(2)
    return look, texture


def appearance_for_seed(seed: int) -> dict:
    """The look of a seed (what ``randomize`` renders with that seed)."""
    return draw_appearance(look_generators(seed)[0])


def luma(rgb) -> float:
    """Rec. 709 luminance of a linear RGB colour."""
    return float(np.asarray(rgb, float) @ LUMA)


def _r(x, nd: int = 4):
    """Round a number or a nested list of numbers (the look stores what the renderer uses)."""
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_r(v, nd) for v in x]
    return round(float(x), nd)


def _u(rng, lo, hi, nd: int = 4) -> float:
    return _r(rng.uniform(lo, hi), nd)


def _pick(rng, options, p=None):
    return options[int(rng.choice(len(options), p=p))]


def _with_luma(rgb, target: float, cap: float = 0.97) -> list:
    """``rgb`` rescaled to the luma ``target`` (channels capped at ``cap``, the cap's loss then made up
    on the other channels so the luma is kept where it can be)."""
    c = np.asarray(rgb, float) * (target / max(luma(rgb), 1e-6))
    for _ in range(4):
        over = c > cap
        if not over.any():
            break
        c = np.minimum(c, cap)
        rest = target - luma(c)
        free = ~over & (c < cap)
        if rest <= 0 or not free.any():
            break
        c[free] += rest / float(LUMA[free].sum())
    return _r(np.clip(c, 0.003, cap))


def _tint(rng, rgb, amount: float) -> list:
    """A colour with a small random change of hue (each channel scaled by 1 +- amount)."""
    return _r(np.clip(np.asarray(rgb) * (1.0 + rng.uniform(-amount, amount, 3)), 0.003, 0.97))


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV to linear RGB (h in [0, 1))."""
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]) ** 2.2


# ---------------------------------------------------------------- the look
def draw_appearance(rng: np.random.Generator) -> dict:
    """Draw a look (plain JSON) from ``rng``; see the module doc. Renders nothing."""
    degradation = "heavy" if rng.random() < 0.4 else "mild"
    flight = _pick(rng, ("right", "left"))
    background = draw_background(rng)
    bg_luma = background["reference_luma"]
    store = draw_store(rng, bg_luma, background)
    aircraft = draw_aircraft(rng, bg_luma, 0.5 * store["shape"]["diameter_m"])
    roundel = draw_roundel(rng, aircraft["fuselage_rgb"])
    film = draw_film(rng, degradation)
    degrade, camera = draw_degradation(rng, degradation)
    look = {
        "version": LOOK_VERSION,
        "degradation": degradation, "terrain": background["kind"] == "terrain",
        "flight_direction": flight, "background": background, "store": store, "roundel": roundel,
        "aircraft": aircraft, "film": film, "degrade": degrade, "camera": camera,
        "exposure": _u(rng, 0.75, 1.1), "veil": _u(rng, 0.0, 0.05) if degradation == "mild" else _u(rng, 0.02, 0.1),
    }
    return look


def draw_background(rng) -> dict:
    """Sky (clear, cumulus, overcast, haze) or terrain, with the colours and the texture's parameters."""
    kind = _pick(rng, BACKGROUNDS, p=[0.2, 0.22, 0.16, 0.16, 0.26])
    top = _hsv(rng.uniform(0.56, 0.64), rng.uniform(0.35, 0.65), rng.uniform(0.55, 0.85))
    hor = _hsv(rng.uniform(0.55, 0.62), rng.uniform(0.08, 0.25), rng.uniform(0.82, 0.97))
    bg = {"kind": kind, "sky_top_rgb": _r(top), "sky_horizon_rgb": _r(hor),
          "cloud_drift_px_per_frame": _u(rng, -3.0, 3.0), "glare": 0.0, "horizon_v_frac": 2.0}
    if kind in ("clear", "cumulus", "haze") and rng.random() < 0.3:
        # a distant horizon low in the frame, seen when the chase flies level with the aircraft
        bg["horizon_v_frac"] = _u(rng, 0.8, 0.97)
        bg["ground_rgb"] = _r(_hsv(rng.uniform(0.1, 0.3), rng.uniform(0.2, 0.5), rng.uniform(0.35, 0.55)))
    if kind == "clear":
        bg["glare"] = _u(rng, 0.0, 0.15)
        bg["glare_corner"] = int(rng.integers(0, 4))
    elif kind == "cumulus":
        bg.update(cloud_cover=_u(rng, 0.15, 0.55), cloud_scale=_u(rng, 0.6, 1.6), cloud_top=_u(rng, 0.85, 0.98),
                  cloud_base=_u(rng, 0.5, 0.78), cloud_edge=_u(rng, 0.08, 0.3))
    elif kind == "overcast":
        level = rng.uniform(0.35, 0.8)
        grey = np.array([1.0, 1.0, 1.0]) * level * (1 + rng.uniform(-0.04, 0.04, 3))
        bg.update(sky_top_rgb=_r(grey * rng.uniform(0.8, 1.0)), sky_horizon_rgb=_r(grey * rng.uniform(1.0, 1.15)),
                  texture_contrast=_u(rng, 0.02, 0.09), texture_scale=_u(rng, 0.5, 2.0))
    elif kind == "haze":
        level = rng.uniform(0.6, 0.85)
        haze = _hsv(rng.uniform(0.5, 0.65), rng.uniform(0.03, 0.15), level ** (1 / 2.2))
        bg.update(sky_top_rgb=_r(haze * rng.uniform(0.8, 0.95)), sky_horizon_rgb=_r(np.clip(haze * 1.1, 0, 0.97)),
                  cloud_cover=_u(rng, 0.0, 0.3), texture_contrast=_u(rng, 0.01, 0.04), texture_scale=_u(rng, 0.5, 2.0))
    if kind == "terrain":
        bg.update(draw_terrain(rng))
    bg["reference_luma"] = _r(reference_luma(bg))
    return bg


TERRAIN_PALETTES = {       # field colours (linear RGB): a season or a climate
    "summer": ((0.06, 0.12, 0.03), (0.10, 0.16, 0.04), (0.22, 0.20, 0.07), (0.30, 0.25, 0.10),
               (0.08, 0.10, 0.04), (0.16, 0.11, 0.06)),
    "autumn": ((0.16, 0.11, 0.06), (0.25, 0.19, 0.09), (0.10, 0.12, 0.05), (0.32, 0.26, 0.12),
               (0.12, 0.08, 0.05)),
    "winter": ((0.14, 0.13, 0.11), (0.20, 0.18, 0.15), (0.09, 0.10, 0.07), (0.35, 0.35, 0.36),
               (0.11, 0.09, 0.07)),
    "desert": ((0.40, 0.30, 0.18), (0.48, 0.38, 0.24), (0.33, 0.26, 0.16), (0.52, 0.45, 0.33),
               (0.28, 0.22, 0.14)),
}


def draw_terrain(rng) -> dict:
    """Ground behind the store (the chase above it): fields, roads, water, woods, haze and motion."""
    palette = _pick(rng, tuple(TERRAIN_PALETTES))
    water = _pick(rng, ("none", "lake", "river"), p=[0.4, 0.3, 0.3])
    return {
        "palette": palette, "field_size_m": _u(rng, 80.0, 400.0), "field_angle_deg": _u(rng, 0.0, 180.0),
        "hedges": bool(rng.random() < 0.5), "furrows": _u(rng, 0.0, 0.25),
        "roads": int(rng.integers(0, 5)), "water": water,
        "water_rgb": _r((0.03, 0.05, 0.07) if rng.random() < 0.6 else (0.45, 0.50, 0.55)),
        "woods": _u(rng, 0.0, 0.3), "texture_contrast": _u(rng, 0.04, 0.15),
        "height_m": _u(rng, 300.0, 2500.0), "depression_deg": _u(rng, 3.0, 28.0),
        "aircraft_range_m": _u(rng, 15.0, 35.0), "visibility": _u(rng, 6.0, 25.0),
        "texel_scale": _u(rng, 0.6, 1.0),
    }


def reference_luma(bg: dict) -> float:
    """The background's luma behind the store (mid-frame), for the store's and the fuselage's tone."""
    sky = 0.5 * (luma(bg["sky_top_rgb"]) + luma(bg["sky_horizon_rgb"]))
    if bg["kind"] != "terrain":
        return sky
    ground = float(np.mean([luma(c) for c in TERRAIN_PALETTES[bg["palette"]]]))
    haze = 1.0 - np.exp(-3.0 / bg["visibility"])       # about three heights of range at mid-frame
    return ground * (1 - haze) + luma(bg["sky_horizon_rgb"]) * haze


# ---------------------------------------------------------------- the store
def draw_store(rng, bg_luma: float, background: dict) -> dict:
    """The store's shape (body of revolution, fins) and paint (tone, light, finish, markings)."""
    from synth.render import store_light_levels

    length = 3.0                                        # the scenario's store length (the markings' stations)
    diameter = _u(rng, 0.24, 0.38)
    nose = _pick(rng, TIP_SHAPES)
    tail = _pick(rng, TIP_SHAPES)
    nose_len = _u(rng, 0.35, 0.95) if nose == "ellipsoidal" else _u(rng, 0.5, 1.1)
    tail_len = _u(rng, 0.3, 0.8) if tail == "ellipsoidal" else _u(rng, 0.4, 0.9)
    fins = _pick(rng, FIN_LAYOUTS)
    shape = {"diameter_m": diameter, "nose": nose, "nose_length_m": nose_len, "tail": tail,
             "tail_length_m": tail_len, "fins": fins}
    if fins != "none":
        root = _u(rng, 0.18, 0.5)
        # the root's leading edge within the last third (station from the tail tip); the trailing
        # edge may reach a little past the tail tip, as on a boat-tailed bomb
        le = _u(rng, max(root - 0.1, 0.12), max(length / 3.0, root - 0.1 + 0.01))
        shape["fin"] = {"root_le_m": le, "root_chord_m": root, "tip_chord_m": _r(root * rng.uniform(0.3, 1.0)),
                        "span_m": _u(rng, 0.07, 0.3), "sweep_m": _u(rng, 0.0, 0.3),
                        "roll_deg": _u(rng, 0.0, 90.0) if fins == "cruciform" else 0.0}
    tone = _pick(rng, STORE_TONES)
    finish = _pick(rng, FINISHES)
    if tone == "both":
        az = float(rng.choice([-1.0, 1.0]) * rng.uniform(50.0, 130.0))   # from above or below: one limb lit
    else:
        az = float(rng.uniform(-180.0, 180.0))
    light = {"azimuth_deg": _r(az, 2), "axial": _u(rng, -0.5, 0.5), "ambient": _u(rng, 0.15, 0.45)}
    if finish == "metallic":
        light.update(specular=_u(rng, 0.25, 0.8), shininess=_u(rng, 15.0, 120.0), reflection=_u(rng, 0.1, 0.4))
    else:
        light.update(specular=_u(rng, 0.0, 0.06), shininess=8.0, reflection=0.0)
    hue = _pick(rng, tuple(STORE_PAINTS))
    lo, mean, hi = store_light_levels(light)            # shading levels (min, mean, max) for albedo 1
    if tone == "darker":
        target = bg_luma * rng.uniform(0.25, 0.75) / mean
    elif tone == "lighter":
        target = min(bg_luma * rng.uniform(1.12, 1.6), 0.92) / mean
    else:                                               # the background level between the shadowed and the lit limb
        target = bg_luma / (lo + rng.uniform(0.3, 0.7) * (hi - lo))
    base = _with_luma(STORE_PAINTS[hue], min(target, 0.92))
    paint = {"tone": tone, "finish": finish, "hue": hue, "base_rgb": base, "light": light,
             "weathering": _u(rng, 0.0, 0.06), "bands": [], "stripes": [], "stencils": []}
    cyl0, cyl1 = tail_len, length - nose_len             # the cylinder's stations from the tail tip
    if rng.random() < 0.6:
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.35:                     # a band at the nose: a radome or a painted tip
                a0, a1 = length - _u(rng, 0.08, 0.6), length + 0.01
            else:
                c, w = rng.uniform(0.05, 0.95) * length, rng.uniform(0.03, 0.25)
                a0, a1 = c - w / 2, c + w / 2
            paint["bands"].append({"from_m": _r(a0), "to_m": _r(a1), "rgb": _mark(rng, base)})
    if rng.random() < 0.45:
        for _ in range(int(rng.integers(1, 3))):
            a0 = rng.uniform(0.0, 0.5) * length
            paint["stripes"].append({"nb": _u(rng, -0.8, 0.8), "half_width_nb": _u(rng, 0.03, 0.12),
                                     "from_m": _r(a0), "to_m": _r(a0 + rng.uniform(0.3, 0.9) * (length - a0)),
                                     "rgb": _mark(rng, base)})
    if rng.random() < 0.6:
        for _ in range(int(rng.integers(1, 6))):
            paint["stencils"].append({"text": _pick(rng, STORE_WORDS), "at_m": _u(rng, cyl0 + 0.2, max(cyl1 - 0.2, cyl0 + 0.21)),
                                      "nb": _u(rng, -0.55, 0.55), "height_m": _u(rng, 0.018, 0.06),
                                      "tone": _pick(rng, ("dark", "light"))})
    return {"shape": shape, "paint": paint}


def _mark(rng, base) -> list:
    """A marking's colour: one of the usual paints, or the base paint much darker or lighter."""
    r = rng.random()
    if r < 0.6:
        return _r(MARK_COLOURS[_pick(rng, tuple(MARK_COLOURS))])
    return _r(np.clip(np.asarray(base) * (rng.uniform(0.2, 0.5) if r < 0.8 else rng.uniform(1.6, 2.5)), 0.003, 0.95))


# ---------------------------------------------------------------- the roundel
def draw_roundel(rng, fuselage_rgb) -> dict:
    """Rings (outer first: diameter in m, linear RGB); the outer diameter is the truth's, 0.60 m."""
    from synth.physics import ROUNDEL_DIAMETER_M

    style = _pick(rng, ("national", "colours", "low_visibility"), p=[0.45, 0.35, 0.2])
    fl = luma(fuselage_rgb)
    if style == "national":
        palette = _pick(rng, tuple(ROUNDEL_PALETTES))
        colours = [np.asarray(_R[c]) * rng.uniform(0.75, 1.05) for c in ROUNDEL_PALETTES[palette]]
    else:
        palette = style
        n = int(rng.choice([2, 3, 4], p=[0.3, 0.45, 0.25]))
        if style == "colours":
            colours = [_hsv(rng.uniform(), rng.uniform(0.2, 1.0), rng.uniform(0.3, 1.0)) for _ in range(n)]
        else:                   # the fuselage's paint a few per cent lighter or darker, slightly tinted
            colours = []
            sign = rng.choice([-1, 1])
            for k in range(n):
                step = rng.uniform(0.02, 0.08) * (1 if k % 2 else -1) * sign
                colours.append(np.asarray(fuselage_rgb) * (1 + step) * (1 + rng.uniform(-0.04, 0.04, 3)))
    n = len(colours)
    # the centre disc and the rings' widths (fractions of the outer radius), each ring at least 0.08
    centre = rng.uniform(0.18, 0.45) if n > 1 else 1.0
    widths = rng.uniform(0.6, 1.4, n - 1)
    widths = (1.0 - centre) * widths / widths.sum()
    radii = [1.0]
    for w in widths[:-1]:
        radii.append(radii[-1] - w)
    radii.append(centre)
    outer_match = "none" if style == "low_visibility" else _pick(rng, ("none", "luma", "near"), p=[0.55, 0.25, 0.2])
    if outer_match == "luma":                           # another hue at the fuselage's luma (saffron on mid-grey)
        colours[0] = np.asarray(_with_luma(colours[0], fl * (1 + rng.uniform(-0.03, 0.03))))
    elif outer_match == "near":                         # nearly the fuselage's paint
        colours[0] = np.asarray(fuselage_rgb) * (1 + rng.choice([-1, 1]) * rng.uniform(0.015, 0.06)) \
            * (1 + rng.uniform(-0.02, 0.02, 3))
    rings = [{"diameter_m": _r(ROUNDEL_DIAMETER_M * r, 5), "rgb": _r(np.clip(c, 0.003, 0.97))}
             for r, c in zip(radii, colours)]
    contrast = luma(rings[0]["rgb"]) / fl - 1.0
    return {"style": style, "palette": palette, "rings": rings, "outer_match": outer_match,
            "outer_luma_contrast": _r(contrast), "low_visibility": style == "low_visibility"}


# ---------------------------------------------------------------- the aircraft
def draw_aircraft(rng, bg_luma: float, store_radius_m: float) -> dict:
    """Fuselage paint, tone and lighting; markings; the wing, the pylon and stores on neighbouring pylons.

    The wing is seen edge-on: its picture is the union of its sections along the span, from
    inboard (s = -0.4) through the dropped store's pylon (s = 0) to the tip (s = 1), each moved
    aft by the sweep, shortened by the taper and raised by the dihedral. Its lower surface stays
    clear of the store's top at release (the thickness is cut to fit).
    """
    from synth.render import STORE_RELEASE_Z_M

    tone = _pick(rng, ("lighter", "darker"))
    hue = _pick(rng, tuple(FUSELAGE_PAINTS))
    ratio = rng.uniform(1.15, 1.7) if tone == "lighter" else rng.uniform(0.3, 0.8)
    fus = _with_luma(FUSELAGE_PAINTS[hue], min(bg_luma * ratio, 0.9))
    ac = {
        "tone": tone, "hue": hue, "fuselage_rgb": fus, "shade_gradient": _u(rng, -0.05, 0.16),
        "top_m": _u(rng, -1.25, -0.9), "bottom_m": _u(rng, 0.45, 0.6), "nose_x_m": _u(rng, 4.0, 5.5),
        "nose_length_m": _u(rng, 2.0, 3.2), "canopy": bool(rng.random() < 0.6),
        "camouflage": None, "cheat_line": None,
    }
    if rng.random() < 0.6:
        z0 = rng.uniform(-0.8, -0.3)
        ac["cheat_line"] = {"z_m": [_r(z0), _r(z0 + rng.uniform(0.04, 0.12))],
                            "rgb": _r(np.asarray(fus) * rng.uniform(0.25, 0.6)) if rng.random() < 0.7
                            else _r(MARK_COLOURS[_pick(rng, tuple(MARK_COLOURS))])}
    if rng.random() < 0.25:
        ac["camouflage"] = {"rgb": _r(np.clip(np.asarray(fus) * rng.uniform(0.55, 1.4) * (1 + rng.uniform(-0.2, 0.2, 3)),
                                              0.003, 0.95)), "scale_m": _u(rng, 0.6, 2.0)}
    line_tone = rng.uniform(0.5, 0.85) if rng.random() < 0.75 else rng.uniform(1.1, 1.3)
    ac["panel_lines"] = {"x_m": sorted(_r(rng.uniform(-9.0, 4.5, int(rng.integers(3, 11))))),
                         "z_m": sorted(_r(rng.uniform(-0.9, 0.5, int(rng.integers(0, 3))))),
                         "tone": _r(line_tone), "width_m": _u(rng, 0.006, 0.02)}
    stencils = []
    for _ in range(int(rng.integers(1, 6))):
        stencils.append({"text": _pick(rng, AIRCRAFT_WORDS), "x_m": _u(rng, -8.0, 3.5), "z_m": _u(rng, -0.9, 0.4),
                         "height_m": _u(rng, 0.03, 0.09), "tone": _pick(rng, ("dark", "light"))})
    if rng.random() < 0.5:                              # a serial number, large, aft of the roundel
        letters = "ABCDEFGHKLMNPRSTWXZ"
        serial = f"{letters[int(rng.integers(0, 19))]}{letters[int(rng.integers(0, 19))]}{int(rng.integers(100, 999))}"
        stencils.append({"text": serial, "x_m": _u(rng, -6.5, -2.0), "z_m": _u(rng, -0.4, 0.2),
                         "height_m": _u(rng, 0.18, 0.32), "tone": _pick(rng, ("dark", "light"))})
    ac["stencils"] = stencils
    chord, z_ch, taper = rng.uniform(2.4, 3.6), rng.uniform(0.6, 0.76), rng.uniform(0.35, 1.0)
    # the thickest section is the innermost (s = -0.4): its lower surface clear of the store by 6 cm
    t_max = (STORE_RELEASE_Z_M - store_radius_m - 0.06 - z_ch) / (0.5 * chord * (1.0 + 0.4 * (1.0 - taper)))
    wing = {"x_te_m": _u(rng, -2.2, -1.3), "chord_m": _r(chord), "z_chord_m": _r(z_ch),
            "thickness": _r(min(rng.uniform(0.08, 0.15), t_max)), "tone": _u(rng, 0.7, 1.0),
            "sweep_m": _u(rng, -2.5, 0.3), "taper": _r(taper), "dihedral_m": _u(rng, 0.0, 0.25)}
    ac["wing"] = wing
    ac["pylon"] = {"shape": _pick(rng, ("trapezoid", "swept", "rounded")), "x_front_m": _u(rng, 0.7, 1.3),
                   "x_back_m": _u(rng, -0.7, -0.2), "tone": _u(rng, 0.5, 0.9)}
    others = []
    stations = list(rng.permutation([-0.35, 0.45, 0.85]))
    for _ in range(int(rng.choice([0, 1, 2], p=[0.35, 0.4, 0.25]))):
        kind = _pick(rng, ("tank", "bomb", "missile", "pod"))
        L = {"tank": (3.0, 4.5), "bomb": (1.8, 3.0), "missile": (2.5, 3.8), "pod": (1.5, 2.8)}[kind]
        D = {"tank": (0.35, 0.55), "bomb": (0.25, 0.40), "missile": (0.15, 0.25), "pod": (0.25, 0.40)}[kind]
        st = float(stations.pop())
        sec = wing_section(wing, st)
        scale = rng.uniform(0.85, 0.98)                 # farther from the camera than the dropped store
        length, diam = rng.uniform(*L), rng.uniform(*D)
        x = sec["x_te_m"] + sec["chord_m"] * rng.uniform(0.3, 0.6)
        if abs(x - 0.35) < 0.8:                         # not right behind the dropped store (c.g. at x = 0.35 m)
            x = 0.35 + (0.8 if x >= 0.35 else -0.8)
        z = sec["z_chord_m"] + 0.5 * wing["thickness"] * sec["chord_m"] + rng.uniform(0.12, 0.3) + 0.5 * diam * scale
        others.append({"kind": kind, "station": _r(st), "x_m": _r(x), "z_m": _r(z), "length_m": _r(length),
                       "diameter_m": _r(diam), "scale": _r(scale),
                       "rgb": _with_luma(STORE_PAINTS[_pick(rng, tuple(STORE_PAINTS))],
                                         bg_luma * rng.uniform(0.3, 1.4))})
    ac["other_stores"] = others
    return ac


def wing_section(wing: dict, s: float) -> dict:
    """The wing's section at span station s (0 at the dropped store's pylon, 1 at the tip, < 0 inboard)."""
    return {"x_te_m": wing["x_te_m"] + wing["sweep_m"] * s,
            "chord_m": wing["chord_m"] * max(1.0 + (wing["taper"] - 1.0) * s, 0.2),
            "z_chord_m": wing["z_chord_m"] - wing["dihedral_m"] * abs(s)}


# ---------------------------------------------------------------- the film
def draw_film(rng, degradation: str) -> dict:
    """Output format: PNG, JPEG or 16-bit TIFF (heavy films mostly JPEG, as a harsh copy would be)."""
    fmt = _pick(rng, ("jpg", "png"), p=[0.75, 0.25]) if degradation == "heavy" else \
        _pick(rng, ("png", "jpg", "tif"), p=[0.4, 0.3, 0.3])
    color = bool(rng.random() < (0.5 if fmt == "tif" else 0.8))
    quality = int(rng.integers(55, 81) if degradation == "heavy" else rng.integers(85, 96))
    return {"format": fmt, "bit_depth": 16 if fmt == "tif" else 8, "color": color, "jpeg_quality": quality}


def draw_degradation(rng, degradation: str) -> tuple[dict, dict]:
    """The degradation strengths (the scenario's [degrade]) and the camera's roll and shake."""
    if degradation == "mild":        # like clean-a/b/c
        deg = {"blur_sigma_px": _u(rng, 0.6, 1.0), "grain_percent": _u(rng, 0.5, 2.5),
               "noise_percent": _u(rng, 0.1, 0.6), "flicker_percent": _u(rng, 0.0, 1.5),
               "vignetting": _u(rng, 0.0, 0.2), "dust_per_frame": int(rng.integers(0, 5)),
               "scratches": int(rng.integers(0, 2))}
        cam = {"roll_deg": _u(rng, -1.0, 1.0), "zoom_rate_per_s": 0.0, "jitter_px": 0.0, "jitter_roll_deg": 0.0}
    else:                            # like harsh
        deg = {"blur_sigma_px": _u(rng, 1.3, 1.8), "grain_percent": _u(rng, 4.0, 8.0),
               "noise_percent": _u(rng, 1.5, 3.0), "flicker_percent": _u(rng, 2.0, 5.0),
               "vignetting": _u(rng, 0.2, 0.45), "dust_per_frame": int(rng.integers(15, 36)),
               "scratches": int(rng.integers(1, 5))}
        cam = {"roll_deg": _u(rng, -3.0, 3.0), "zoom_rate_per_s": _u(rng, -0.04, 0.04),
               "jitter_px": _u(rng, 1.0, 3.0), "jitter_roll_deg": _u(rng, 0.05, 0.2)}
    return deg, cam


def scenario_overrides(look: dict) -> dict:
    """The scenario keys the look sets: flight direction and shake, format, degradation strengths."""
    return {"camera": {"flight_direction": look["flight_direction"], **look["camera"]},
            "film": dict(look["film"]), "degrade": dict(look["degrade"])}
