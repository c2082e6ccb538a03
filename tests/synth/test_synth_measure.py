"""The independent measurements of tests/helpers/synth_measure.py on independent drawings."""

import numpy as np

from tests.helpers.synth_measure import crossing, roundel_centroid


# ---------------------------------------------------------------- the helpers' own tests
def _supersampled_disc(shape, centre, radii_colours, bg, ss=8):
    """An image of concentric discs drawn by 8 x 8 supersampling (independent of synth)."""
    H, W = shape
    big = np.ones((H * ss, W * ss, 3)) * np.asarray(bg, float)
    vv, uu = np.mgrid[0:H * ss, 0:W * ss]
    # supersample centres at (i + 0.5) / ss - 0.5 in pixel coordinates (pixel centres at integers)
    r = np.hypot((uu + 0.5) / ss - 0.5 - centre[0], (vv + 0.5) / ss - 0.5 - centre[1])
    for radius, colour in radii_colours:
        big[r <= radius] = colour
    return big.reshape(H, ss, W, ss, 3).mean(axis=(1, 3))


def test_roundel_centroid_on_an_independent_drawing():
    c = (40.37, 37.81)
    img = _supersampled_disc((80, 84), c, [(21.0, (0.1, 0.2, 0.5)), (14.0, (0.93, 0.93, 0.91)),
                                           (7.0, (0.78, 0.12, 0.13))], (0.55, 0.57, 0.56))
    u, v, d = roundel_centroid(img, (c[0] + 0.8, c[1] - 0.7), 21.0)
    # 8 x 8 supersampling quantizes each edge pixel's coverage to 1/64: < 0.01 px on the centre
    assert abs(u - c[0]) < 0.02 and abs(v - c[1]) < 0.02
    assert abs(d - 42.0) < 0.1


def test_crossing_on_a_sharp_edge():
    # A box-filtered edge at u = e: pixel coverages clip(u + 0.5 - e). Linear interpolation
    # between pixel centres finds the 50 % level exactly when e is on a pixel centre or
    # half-way, and up to 0.09 px off in between (the measurement's phase bias; e.g.
    # e = 20.3 gives 20 + (0.5 - 0.2) / 0.8 = 20.375).
    u = np.arange(40.0)
    for e, expect in ((20.0, 20.0), (20.5, 20.5), (20.3, 20.375)):
        cov = np.clip(u + 0.5 - e, 0.0, 1.0)
        img = np.tile(0.7 - 0.3 * cov, (9, 1))
        assert abs(20.0 + crossing(img, (20.0, 4.0), (1.0, 0.0)) - expect) < 1e-6
        # the area method is exact at any phase (to the integration step's rounding)
        assert abs(20.0 + crossing(img, (20.0, 4.0), (1.0, 0.0), method="area") - e) < 1e-6
