"""The roundel is painted on the aircraft, above the store: a ring-like mark on or below the store is not it."""

import shutil
from pathlib import Path

import cv2
import numpy as np

from dropfilm.extract import extract_film

FIX = Path(__file__).resolve().parents[2] / "fixtures"


def _with_decoy(tmp_path: Path) -> Path:
    """The bundled clean-a film with a copy of its roundel, 1.3 times as large (so a search ranks it first),
    pasted below the store's path in every frame: what a marking on a neighbouring store, a stencil or a
    decal on the ground looks like to a search for rings."""
    film = tmp_path / "decoy"
    shutil.copytree(FIX / "clean-a", film)
    T = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    u, v, d = float(T["roundel_u_px"][0]), float(T["roundel_v_px"][0]), float(T["roundel_diam_px"][0])
    assert float(np.max(T["tail_v_px"])) + 20 < 330 - 0.65 * d      # the decoy lies wholly below the store
    for f in sorted(film.glob("frame_*.png")):
        im = cv2.imread(str(f))
        m = int(0.7 * d)
        patch = im[int(v) - m:int(v) + m + 1, int(u) - m:int(u) + m + 1]
        big = cv2.resize(patch, None, fx=1.3, fy=1.3, interpolation=cv2.INTER_CUBIC)
        h, w = big.shape[:2]
        mask = np.zeros((h, w), np.uint8)
        cv2.circle(mask, (w // 2, h // 2), int(0.65 * d) + 2, 255, -1)
        roi = im[330 - h // 2:330 - h // 2 + h, 360 - w // 2:360 - w // 2 + w]
        roi[mask > 0] = big[mask > 0]
        cv2.imwrite(str(f), im)
    return film


def test_a_roundel_below_the_store_is_not_taken(tmp_path):
    film = _with_decoy(tmp_path)
    t = extract_film(film, tmp_path / "t.csv").trajectory
    T = np.genfromtxt(film / "truth.csv", delimiter=",", names=True)
    err = np.hypot(t.roundel_u_px - T["roundel_u_px"], t.roundel_v_px - T["roundel_v_px"])
    assert t.usable.all()
    # the roundel's precision on the bundled films is a few hundredths of a pixel
    assert float(np.max(err)) < 0.05, err
