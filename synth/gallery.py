"""The README's pictures: one rendered frame per scenario kind, as small PNGs.

Run: ``python -m synth.gallery docs/img`` (renders at 800 x 600, writes 480 x 360 PNGs
named after the kind: clean.png, effect.png, harsh.png, yaw.png, gray16.png, damaged.png).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from synth.film import render_film

# kind -> (scenario, frame shown)
GALLERY = {"clean": ("clean-a", 36), "effect": ("ejection", 40), "harsh": ("harsh", 30),
           "yaw": ("yaw", 38), "gray16": ("gray16", 30), "damaged": ("damaged", 20)}


def make_gallery(out_dir: str | Path, *, seed: int = 1, size=(480, 360)) -> list[Path]:
    """Render one frame per scenario kind and write it as ``out_dir/<kind>.png``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind, (name, frame) in GALLERY.items():
            film = Path(tmp) / name
            tr = render_film(name, film, seed=seed, overrides={"camera": {"width_px": 800, "height_px": 600}})
            path = next(p for p in film.iterdir() if p.name.startswith(f"frame_{frame:04d}."))
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img.dtype == np.uint16:
                img = (img // 257).astype(np.uint8)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            dst = out / f"{kind}.png"
            cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
            paths.append(dst)
            del tr
    return paths


if __name__ == "__main__":
    for p in make_gallery(sys.argv[1] if len(sys.argv) > 1 else "docs/img"):
        print(p)
