"""The truth is the truth: independent measurements of rendered frames agree with truth.csv.

Frames are rendered at 1600 x 1200 without noise, blur or dust and measured with the
helpers of tests/helpers/synth_measure.py, which look only at the image (the truth tells them
where to look): roundel centre and diameter from its colour, the store's tips as the
50 % crossings along the stated axis, the store's midline from its two edges.

Tolerance: the issue's 0.3 px. Error budget of the measurement itself (see
test_synth_measure.py's own tests): the edges are located by the area of the profile
(exact for an area-sampled straight edge at any sub-pixel phase; the 50 % crossing would be
off by up to 0.09 px), the 8-bit quantization of a ~0.25 contrast edge moves a 50 % crossing by < 0.01 px, the
sky's gradient across the 3 px profile window by < 0.05 px; the renderer's own error
(signed distance to first order at the tips, cv2's 1/32 px warp grid for a moving aircraft)
is < 0.05 px. Measured (benchmarks/bench_synth.py, every 3rd frame of six scenarios): see the report. So a 0.3 px
tolerance can only fail on a real convention or geometry error
(a half-pixel offset, a wrong sign, a scale error of 0.1 %).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import synth
from tests.helpers.synth_measure import roundel_centroid, store_check

TOL_PX = 0.3
TOL_DEG = 0.1          # 0.3 px over the ~200 px of cylinder the midline is fitted on: 0.09 deg
QUIET = {"blur_sigma_px": 0.0, "grain_percent": 0.0, "noise_percent": 0.0, "flicker_percent": 0.0,
         "vignetting": 0.0, "dust_per_frame": 0, "scratches": 0}


def _load(folder, frame, ext):
    img = cv2.imread(str(folder / f"frame_{frame:04d}.{ext}"), cv2.IMREAD_UNCHANGED)
    img = img.astype(float) / (255.0 if img.dtype == np.uint8 else 65535.0)
    return img[..., ::-1] if img.ndim == 3 else img


def check_film(folder, tr, frames, ext="png"):
    tab = tr.table
    sgn = 1.0 if tr.config.film.flight_direction == "right" else -1.0
    rows = []
    for f in frames:
        i = f - 1
        img = _load(folder, f, ext)
        ru, rv, D = roundel_centroid(img, (tab["roundel_u_px"][i] + 0.7, tab["roundel_v_px"][i] - 0.6),
                                     0.5 * tab["roundel_diam_px"][i])
        ang = np.radians(tab["aircraft_axis_deg"][i] + sgn * tab["axis_deg"][i])
        m = store_check(img, (tab["tail_u_px"][i], tab["tail_v_px"][i]), (np.cos(ang), np.sin(ang)),
                        tab["length_px"][i], 0.15 * tab["px_per_m"][i])
        rows.append(dict(frame=f, roundel_u=ru - tab["roundel_u_px"][i], roundel_v=rv - tab["roundel_v_px"][i],
                         roundel_diam=D - tab["roundel_diam_px"][i], tail_along=m["tail_along_px"],
                         tail_lateral=m["tail_lateral_px"], length=m["length_err_px"], axis_deg=m["angle_deg"]))
    return rows


@pytest.mark.parametrize("name, over", [
    ("clean-a", {}),                                                    # pitches nose-up
    ("aircraft-motion", {}),                                            # the aircraft layer is warped
    ("harsh", {"film": {"format": "png"}, "scene": {"store_contrast": 0.35}}),   # left, roll, zoom, jitter
    ("yaw", {"frames": 28}),                                            # foreshortened store
])
def test_rendered_frames_agree_with_the_truth(tmp_path, name, over):
    over = {"frames": 22, **over, "degrade": QUIET}
    tr = synth.render_film(name, tmp_path / name, seed=4, overrides=over)
    # from frame 10 the store is clear of the pylon (which touches it at release) by > 3 px
    frames = [10, 16, int(over["frames"])]
    rows = check_film(tmp_path / name, tr, frames)
    for r in rows:
        print(name, {k: round(v, 3) for k, v in r.items()})
        for k in ("roundel_u", "roundel_v", "tail_along", "tail_lateral", "length"):
            assert abs(r[k]) < TOL_PX, (name, r["frame"], k, r[k])
        # the diameter from the disc's area: the unmixed edge ring adds ~0.04 px
        assert abs(r["roundel_diam"]) < TOL_PX
        assert abs(r["axis_deg"]) < TOL_DEG
