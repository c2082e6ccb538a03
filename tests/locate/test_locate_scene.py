"""The drawn scene of tests/helpers/scene.py against its own truth."""

import numpy as np

from tests.helpers.scene import Scene, draw


def test_drawn_roundel_centroid_matches_truth():
    # the roundel's dark outer ring is symmetric about the centre: its darkness-weighted
    # centroid over the roundel box must be the centre to within the supersampling error (~0.02 px)
    sc = Scene(blur=0.0, grain=0.0)
    img = draw(sc)
    cu, cv_ = sc.roundel_uv
    R = sc.roundel_r
    v, u = np.mgrid[0:sc.height, 0:sc.width]
    m = (np.hypot(u - cu, v - cv_) < R + 2) & (img < 0.3)
    w = (0.3 - img) * m
    assert abs(np.sum(w * u) / w.sum() - cu) < 0.05
    assert abs(np.sum(w * v) / w.sum() - cv_) < 0.05
