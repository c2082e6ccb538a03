"""What the camera, the film and the scanner do to a rendered frame.

Strengths are physical and stated in the scenario's ``[degrade]`` table:
blur sigma in pixels, film grain as the standard deviation in percent of the local
signal (multiplicative, grains about 1.5 px across), scan noise in percent of full
scale (additive, white), exposure flicker as the standard deviation of the per-frame
gain in percent, vignetting as the fractional darkening at the corners, dust specks
per frame and vertical scratches that persist along the film. Each call draws its
randomness from the generator it is given.
"""

from __future__ import annotations

import cv2
import numpy as np


def scratch_tracks(n: int, width: int, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Persistent vertical scratches: (u position px, wander px per frame, sign of contrast)."""
    return [(float(rng.uniform(0.05, 0.95) * width), float(rng.normal(0.0, 0.6)),
             float(rng.choice([-1.0, 1.0]))) for _ in range(n)]


def _apply_mask(img, m, v0, u0):
    """Dark specks (m < 0) darken toward black, bright ones (emulsion scratched off) lighten toward white."""
    h, w = m.shape
    roi = img[v0:v0 + h, u0:u0 + w]
    mm = m[..., None] if img.ndim == 3 else m
    roi *= 1.0 + np.minimum(mm, 0.0)
    roi += np.maximum(mm, 0.0) * (1.0 - roi)


def _dust_and_scratches(img, deg, scratches, i, rng):
    H, W = img.shape[:2]
    ref = W / 1600.0
    for _ in range(int(deg["dust_per_frame"])):
        cu, cv = rng.uniform(0, W), rng.uniform(0, H)
        r = max(1.0, rng.uniform(0.8, 3.5) * ref)
        val = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 0.9))
        u0, v0 = max(int(cu - r) - 2, 0), max(int(cv - r) - 2, 0)
        u1, v1 = min(int(cu + r) + 3, W), min(int(cv + r) + 3, H)
        if u1 <= u0 or v1 <= v0:
            continue
        m = np.zeros((v1 - v0, u1 - u0), np.float32)
        cv2.circle(m, (int((cu - u0) * 16), int((cv - v0) * 16)), int(r * 16), val, -1,
                   lineType=cv2.LINE_AA, shift=4)
        _apply_mask(img, m, v0, u0)
    for u, wander, sign in scratches:
        x0 = u + wander * i
        x1 = x0 + float(rng.normal(0, 2.0))
        if not (0 <= x0 < W):
            continue
        lo, hi = max(int(min(x0, x1)) - 3, 0), min(int(max(x0, x1)) + 4, W)
        m = np.zeros((H, hi - lo), np.float32)
        cv2.line(m, (int((x0 - lo) * 16), 0), (int((x1 - lo) * 16), (H - 1) * 16), sign * 0.5, 1,
                 lineType=cv2.LINE_AA, shift=4)
        _apply_mask(img, m, 0, lo)


def _vignette(H: int, W: int, strength: float) -> np.ndarray:
    yy, xx = np.ogrid[:H, :W]
    r2 = ((xx - (W - 1) / 2) / (W / 2)) ** 2 + ((yy - (H - 1) / 2) / (H / 2)) ** 2
    return (1.0 - strength * r2 / 2.0).astype(np.float32)


def degrade_frame(img: np.ndarray, deg: dict, rng: np.random.Generator, i: int,
                  scratches: list, cache: dict | None = None) -> np.ndarray:
    """Apply the scenario's degradations to a linear float32 image in [0, 1] (H, W[, 3]).

    The scan noise of the three colour channels is one white field drawn per frame and
    displaced by random whole-pixel offsets per channel (independent in effect, and a
    third of the cost of three draws); the grain field is drawn at half resolution and
    enlarged (grains of about 1.5 px). ``cache`` keeps the vignetting map between frames.
    """
    H, W = img.shape[:2]
    cache = {} if cache is None else cache
    if deg["dust_per_frame"] or scratches:
        _dust_and_scratches(img, deg, scratches, i, rng)
    if deg["blur_sigma_px"] > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(deg["blur_sigma_px"]))
    gain = 1.0 + 0.01 * deg["flicker_percent"] * float(rng.standard_normal())
    # the multiplicative effects (vignetting, flicker, grain) make one (H, W) gain map
    factor = None
    if deg["vignetting"] > 0:
        if "vig" not in cache:
            cache["vig"] = _vignette(H, W, float(deg["vignetting"]))
        factor = cache["vig"] * np.float32(gain)
    elif gain != 1.0:
        factor = np.full((H, W), gain, np.float32)
    if deg["grain_percent"] > 0:
        g = rng.standard_normal(((H + 1) // 2, (W + 1) // 2), dtype=np.float32)
        g = cv2.resize(g, (W, H), interpolation=cv2.INTER_LINEAR)
        g *= np.float32(0.01 * deg["grain_percent"]) / (g.std() + 1e-6)
        g += np.float32(1.0)
        factor = g if factor is None else cv2.multiply(factor, g)
    if factor is not None:
        img = cv2.multiply(img, cv2.merge([factor] * 3)) if img.ndim == 3 else cv2.multiply(img, factor)
    if deg["noise_percent"] > 0:
        n = rng.standard_normal((H, W), dtype=np.float32) * np.float32(0.01 * deg["noise_percent"])
        if img.ndim == 3:
            shifts = rng.integers(1, min(H, W) // 2, size=(2, 2))
            n = cv2.merge([n, np.roll(n, tuple(shifts[0]), axis=(0, 1)), np.roll(n, tuple(shifts[1]), axis=(0, 1))])
        img = cv2.add(img, n)
    return np.clip(img, 0.0, 1.0, out=img)


def to_gray(img: np.ndarray) -> np.ndarray:
    """Luminance of a linear RGB image (Rec. 709 weights)."""
    return img @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def quantize(img: np.ndarray, bit_depth: int) -> np.ndarray:
    """Encode a [0, 1] image to 8 or 16 bits, linearly (so the 50 % level of an edge stays on it)."""
    top = 255.0 if bit_depth == 8 else 65535.0
    out = np.round(np.clip(img, 0.0, 1.0) * top)
    return out.astype(np.uint8 if bit_depth == 8 else np.uint16)
