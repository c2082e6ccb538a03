"""Drawing the scene: sky, parent aircraft and store, antialiased by analytic coverage.

Every edge is drawn with the coverage ``clip(0.5 - sd, 0, 1)`` of the pixel centred
on the sample, sd being the signed distance (pixels, positive outside) of the pixel
centre from the shape's outline. The 50 % level of that ramp lies exactly on the
outline, which is what makes the truth exact to a small fraction of a pixel; the
distance is exact on straight edges and on the store's axis, and accurate to second
order in (1 px / radius of curvature) elsewhere. The wing and the pylon, which no
measurement relies on, are supersampled (4 x 4) instead.

Layers: the sky is drawn once per film on a padded canvas and shifted per frame (the
clouds drift); the aircraft is drawn once per film, in the pose of the release frame,
as premultiplied colour + alpha on a padded canvas and warped per frame by the
similarity that the camera and the aircraft's motion imply; the store is drawn per
frame inside its bounding box only. Colours are linear RGB in [0, 1].
"""

from __future__ import annotations

import cv2
import numpy as np

from synth.physics import ROUNDEL_DIAMETER_M, Camera

PAD_FRAC = 0.2        # padding of the sky and aircraft canvases, fraction of the image size
ROUNDEL_RINGS = ((0.30, (0.10, 0.20, 0.52)), (0.20, (0.93, 0.93, 0.91)), (0.10, (0.78, 0.12, 0.13)))
FUSELAGE_TOP_M, FUSELAGE_BOTTOM_M = -1.05, 0.55      # body frame z of the fuselage side's edges
CHEAT_LINE_M = (-0.62, -0.54)                        # the straight reference edge: a dark painted stripe
PANEL_X_M = (-7.4, -5.9, -4.3, -2.7, -1.1, 1.1, 2.6, 4.0)
PANEL_Z_M = 0.45
WING = dict(x_te=-1.75, chord=3.0, z_chord=0.70, thickness=0.13)


def coverage_from_sd(sd_px: np.ndarray) -> np.ndarray:
    """Pixel coverage of a shape from the signed distance of the pixel centre (px, > 0 outside)."""
    return np.clip(0.5 - sd_px, 0.0, 1.0)


def sd_box(a, b, a0, a1, b0, b1):
    """Signed distance to the axis-aligned box [a0, a1] x [b0, b1] (exact)."""
    da = np.maximum(a0 - a, a - a1)
    db = np.maximum(b0 - b, b - b1)
    out = np.hypot(np.maximum(da, 0.0), np.maximum(db, 0.0))
    return out + np.minimum(np.maximum(da, db), 0.0)


def sd_ellipse(a, b, p, q):
    """Signed distance (first order, exact on the axes) to the ellipse (a/p)^2 + (b/q)^2 = 1."""
    F = np.sqrt((a / p) ** 2 + (b / q) ** 2)
    g = np.sqrt((a / p**2) ** 2 + (b / q**2) ** 2)
    return (F - 1.0) * F / np.maximum(g, 1e-9)


def sd_convex(a, b, verts):
    """Signed distance (exact on the edges, conservative at corners) to a convex polygon.

    ``verts`` (N, 2) in counter-clockwise order in the (a, b) plane.
    """
    v = np.asarray(verts, float)
    out = None
    for i in range(len(v)):
        p, q = v[i], v[(i + 1) % len(v)]
        e = q - p
        n = np.array([e[1], -e[0]]) / np.hypot(*e)      # outward for counter-clockwise order
        d = (a - p[0]) * n[0] + (b - p[1]) * n[1]
        out = d if out is None else np.maximum(out, d)
    return out


def _over(dst_rgb, dst_a, cov, colour):
    """Composite a shape of coverage ``cov`` and colour (3,) or (..., 3) over premultiplied layers."""
    c = cov[..., None]
    dst_rgb *= 1.0 - c
    dst_rgb += c * np.asarray(colour, np.float32)
    dst_a *= 1.0 - cov
    dst_a += cov


# ---------------------------------------------------------------- sky
def render_sky(width: int, height: int, scene: dict, rng: np.random.Generator) -> np.ndarray:
    """The sky on a canvas padded by PAD_FRAC on each side: gradient plus soft clouds, (H', W', 3).

    Drawn at a quarter of the resolution and enlarged: the sky has no sharp detail.
    """
    pw, ph = int(PAD_FRAC * width), int(PAD_FRAC * height)
    W, H = width + 2 * pw + int(0.2 * width), height + 2 * ph
    w4, h4 = W // 4 + 1, H // 4 + 1
    v = (np.arange(h4, dtype=np.float32) * 4 - ph) / max(height - 1, 1)
    s = np.clip(v, -0.2, 1.2)[:, None, None]
    top = np.asarray(scene["sky_top_rgb"], np.float32)
    hor = np.asarray(scene["sky_horizon_rgb"], np.float32)
    sky = (top * (1.0 - s) + hor * s) * np.ones((1, w4, 1), np.float32)
    cover = float(scene["cloud_cover"])
    # the cloud field is drawn whatever the cover, so that the film's later random draws (the aircraft,
    # the grain) are the same under a clear sky as under clouds: the two skies compare film for film
    field = np.zeros((h4, w4), np.float32)
    for octave, amp in ((6, 1.0), (14, 0.5), (30, 0.25), (64, 0.12)):
        g = rng.standard_normal((max(2, octave * H // W + 1), octave + 1)).astype(np.float32)
        field += amp * cv2.resize(g, (w4, h4), interpolation=cv2.INTER_CUBIC)
    if cover > 0:
        field = cv2.GaussianBlur(field, (0, 0), sigmaX=max(0.5, width / 1600.0))
        field = (field - field.mean()) / (field.std() + 1e-6)
        thresh = float(np.quantile(field, 1.0 - cover))
        dens = (np.clip((field - thresh) / 1.2, 0.0, 1.0) ** 1.5)[..., None]
        cloud = np.array([0.93, 0.94, 0.96], np.float32) - 0.12 * np.clip(field - thresh - 0.8, 0, 1)[..., None]
        sky = sky * (1.0 - 0.85 * dens) + 0.85 * dens * cloud
    return cv2.resize(sky.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)


def sky_frame(sky: np.ndarray, width: int, height: int, shift_px: float) -> np.ndarray:
    """The frame's sky: the canvas seen through the image window, shifted by ``shift_px`` along u.

    The shift is rounded to whole pixels (a copy, no resampling) and stays inside the
    canvas (it reflects at the canvas's ends).
    """
    pw, ph = int(PAD_FRAC * width), int(PAD_FRAC * height)
    span = sky.shape[1] - width
    u0 = int(round(pw + shift_px)) % (2 * span)
    u0 = u0 if u0 <= span else 2 * span - u0
    return sky[ph:ph + height, u0:u0 + width].copy()


# ---------------------------------------------------------------- aircraft
def _body_grid(cam: Camera, u0: int, v0: int, w: int, h: int, pad_u: int, pad_v: int):
    """Body-frame coordinates (x, z) in metres of canvas pixels [u0, u0+w) x [v0, v0+h) (frame 0)."""
    uu, vv = np.meshgrid(np.arange(u0, u0 + w, dtype=np.float64) - pad_u,
                         np.arange(v0, v0 + h, dtype=np.float64) - pad_v)
    xz = cam.to_formation(0, np.stack([uu, vv], -1))
    return xz[..., 0], xz[..., 1]


def _supersampled(inside, cam: Camera, box, pad, ss: int = 4) -> np.ndarray:
    """Coverage of a shape given by ``inside(x, z) -> bool`` over canvas box (u0, v0, w, h)."""
    u0, v0, w, h = box
    off = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((h, w), np.float32)
    for du in off:
        for dv in off:
            x, z = _body_grid(cam, 0, 0, w, h, pad[0] - u0 - du, pad[1] - v0 - dv)
            acc += inside(x, z)
    return acc / (ss * ss)


def _canvas_box(cam: Camera, pts_m, pad, shape, margin=3):
    uv = cam.to_image(0, np.asarray(pts_m, float)) + np.array(pad)
    u0 = int(np.clip(np.floor(uv[:, 0].min()) - margin, 0, shape[1]))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + margin, 0, shape[1]))
    v0 = int(np.clip(np.floor(uv[:, 1].min()) - margin, 0, shape[0]))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + margin, 0, shape[0]))
    return u0, v0, max(u1 - u0, 0), max(v1 - v0, 0)


def _wing_surfaces(x):
    """Upper and lower surface z (m, down positive) of the edge-on wing at body x (NACA 00xx-like)."""
    c, t = WING["chord"], WING["thickness"]
    xc = np.clip((WING["x_te"] + c - x) / c, 0.0, 1.0)      # 0 at the leading edge
    yt = 5 * t * c * (0.2969 * np.sqrt(xc) - 0.1260 * xc - 0.3516 * xc**2 + 0.2843 * xc**3 - 0.1036 * xc**4)
    camber = 0.02 * c * np.sin(np.pi * xc)
    return WING["z_chord"] - camber - yt, WING["z_chord"] - camber + yt


def render_aircraft(cam: Camera, scene: dict, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The aircraft in its release pose (frame 0) on the padded canvas: premultiplied RGB and alpha."""
    W, H = cam.width, cam.height
    pad = (int(PAD_FRAC * W), int(PAD_FRAC * H))
    shape = (H + 2 * pad[1], W + 2 * pad[0])
    rgb = np.zeros(shape + (3,), np.float32)
    alpha = np.zeros(shape, np.float32)
    k = float(cam.k[0])
    X, Z = _body_grid(cam, 0, 0, shape[1], shape[0], *pad)
    big = 40.0

    def draw(pts_m, sd_of, colour, mask_of=None):
        """Composite the shape whose signed distance (m) is sd_of(x, z) inside the canvas box of pts_m."""
        u0, v0, w, h = _canvas_box(cam, pts_m, pad, shape)
        if not (w and h):
            return
        x, z = X[v0:v0 + h, u0:u0 + w], Z[v0:v0 + h, u0:u0 + w]
        cov = coverage_from_sd(sd_of(x, z) * k)
        if mask_of is not None:
            cov = cov * mask_of(x, z)
        _over(rgb[v0:v0 + h, u0:u0 + w], alpha[v0:v0 + h, u0:u0 + w], cov.astype(np.float32),
              colour(x, z) if callable(colour) else colour)

    # fuselage side: a long box (its tail off the picture) with an elliptic nose
    nose_x0 = 4.6
    zc, hz = 0.5 * (FUSELAGE_TOP_M + FUSELAGE_BOTTOM_M), 0.5 * (FUSELAGE_BOTTOM_M - FUSELAGE_TOP_M)
    base = np.asarray(scene["fuselage_rgb"], np.float32)

    def fus_sd(x, z):
        return np.minimum(sd_box(x, z, -big, nose_x0, FUSELAGE_TOP_M, FUSELAGE_BOTTOM_M),
                          sd_ellipse(x - nose_x0, z - zc, 2.6, hz))

    def fus_colour(x, z):
        shade = 1.06 - 0.10 * np.clip((z - FUSELAGE_TOP_M) / (2 * hz), 0, 1)
        return (base * shade[..., None]).astype(np.float32)

    def inside_fus(x, z):
        return fus_sd(x, z) < 0

    fus_box = [[-big, FUSELAGE_TOP_M], [nose_x0 + 2.7, FUSELAGE_BOTTOM_M], [-big, FUSELAGE_BOTTOM_M],
               [nose_x0 + 2.7, FUSELAGE_TOP_M]]
    draw(fus_box, fus_sd, fus_colour)
    # panel lines (thin dark bands) and the cheat line (the straight reference edge)
    line = np.asarray(base * 0.55, np.float32)
    hw = 0.008
    for px in PANEL_X_M:
        draw([[px - 0.05, FUSELAGE_TOP_M], [px + 0.05, FUSELAGE_BOTTOM_M], [px - 0.05, FUSELAGE_BOTTOM_M],
              [px + 0.05, FUSELAGE_TOP_M]], lambda x, z, px=px: np.abs(x - px) - hw, line, inside_fus)
    draw([[-big, PANEL_Z_M - 0.05], [nose_x0 + 0.5, PANEL_Z_M + 0.05], [-big, PANEL_Z_M + 0.05],
          [nose_x0 + 0.5, PANEL_Z_M - 0.05]], lambda x, z: np.abs(z - PANEL_Z_M) - hw, line, inside_fus)
    draw([[-big, CHEAT_LINE_M[0] - 0.05], [nose_x0 + 1.0, CHEAT_LINE_M[1] + 0.05],
          [-big, CHEAT_LINE_M[1] + 0.05], [nose_x0 + 1.0, CHEAT_LINE_M[0] - 0.05]],
         lambda x, z: sd_box(x, z, -big, nose_x0 + 0.9, *CHEAT_LINE_M), (0.12, 0.13, 0.16), inside_fus)
    # canopy glazing behind the nose
    draw([[1.7, FUSELAGE_TOP_M - 0.5], [4.9, FUSELAGE_TOP_M], [1.7, FUSELAGE_TOP_M], [4.9, FUSELAGE_TOP_M - 0.5]],
         lambda x, z: np.maximum(sd_ellipse(x - 3.3, z - FUSELAGE_TOP_M, 1.5, 0.45), z - FUSELAGE_TOP_M),
         (0.20, 0.26, 0.30))
    # roundel: concentric discs, outer diameter ROUNDEL_DIAMETER_M
    for radius, colour in ROUNDEL_RINGS:
        rr = radius * ROUNDEL_DIAMETER_M / 0.60
        draw([[-rr, -rr], [rr, rr], [-rr, rr], [rr, -rr]], lambda x, z, rr=rr: np.hypot(x, z) - rr, colour)
    # wing edge-on (airfoil section) and pylon, supersampled
    def wing_inside(xx, zz):
        zu, zl = _wing_surfaces(xx)
        return ((xx >= WING["x_te"]) & (xx <= WING["x_te"] + WING["chord"]) & (zz >= zu) & (zz <= zl))
    box = _canvas_box(cam, [[WING["x_te"], 0.4], [WING["x_te"] + WING["chord"], 1.0],
                            [WING["x_te"], 1.0], [WING["x_te"] + WING["chord"], 0.4]], pad, shape)
    _paste(rgb, alpha, box, _supersampled(wing_inside, cam, box, pad), base * 0.85)
    pyl = np.array([[-0.45, 0.70], [0.95, 0.70], [0.70, 1.06], [-0.25, 1.06]])

    def pylon_inside(xx, zz):
        return sd_convex(xx, zz, pyl) <= 0
    box = _canvas_box(cam, pyl, pad, shape)
    _paste(rgb, alpha, box, _supersampled(pylon_inside, cam, box, pad), base * 0.7)
    return rgb, alpha


def _paste(rgb, alpha, box, cov, colour):
    u0, v0, w, h = box
    if w and h:
        _over(rgb[v0:v0 + h, u0:u0 + w], alpha[v0:v0 + h, u0:u0 + w], cov, colour)


def aircraft_warp(cam: Camera, i: int, roundel_XZ: np.ndarray, phi: float) -> np.ndarray | None:
    """The 2 x 3 affine map from the aircraft canvas to frame i (None when it is the identity shift)."""
    W, H = cam.width, cam.height
    pad = np.array([int(PAD_FRAC * W), int(PAD_FRAC * H)], float)
    c, s = np.cos(phi), np.sin(phi)
    rot = np.array([[c, -s], [s, c]])
    L = cam.A[i] @ rot @ np.linalg.inv(cam.A[0])
    t = -L @ (pad + cam.b[0]) + cam.A[i] @ roundel_XZ + cam.b[i]
    return np.hstack([L, t[:, None]])


def composite_aircraft(frame: np.ndarray, layer: np.ndarray, M: np.ndarray) -> None:
    """Warp the aircraft layer (premultiplied RGB + alpha, (H', W', 4)) into the frame, over it (in place).

    A whole-pixel shift (no aircraft motion, no camera motion) is a copy, exact.
    """
    H, W = frame.shape[:2]
    if np.allclose(M[:, :2], np.eye(2), atol=1e-12) and np.allclose(M[:, 2], np.round(M[:, 2]), atol=1e-9):
        u0, v0 = int(round(-M[0, 2])), int(round(-M[1, 2]))
        out = np.ascontiguousarray(layer[v0:v0 + H, u0:u0 + W])
    else:
        out = cv2.warpAffine(layer, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rgb, a = out[..., :3], out[..., 3]
    if frame.dtype == np.float32:
        inv = cv2.merge([1.0 - a] * 3)
        cv2.multiply(frame, inv, dst=frame)
        cv2.add(frame, np.ascontiguousarray(rgb), dst=frame)
        return
    frame *= 1.0 - a[..., None]
    frame += rgb


# ---------------------------------------------------------------- store
def store_profile(shape: dict, store_len: float, d: float, cos_yaw: float):
    """Axial stations (m from the c.g., foreshortened by yaw) of the store outline."""
    Ln, Lt = shape["nose_length_m"] * cos_yaw, shape["tail_length_m"] * cos_yaw
    a_tail = -d * cos_yaw
    a_nose = (store_len - d) * cos_yaw
    return a_tail, a_tail + Lt, a_nose - Ln, a_nose, Lt, Ln


def store_shade(nb: np.ndarray) -> np.ndarray:
    """Shading factor across the store at nb = b / R (-1 upper edge, +1 lower edge), light from above.

    A metal body of revolution lit from above and from the camera's side. The shading
    depends on the distance from the axis only (bands parallel to the axis, also on the
    nose and tail caps) and its limb darkening is softened, so that the level just inside
    every edge is nearly constant: the silhouette is then measurable to a small fraction
    of a pixel, as the truth requires.
    """
    nb = np.clip(nb, -1.0, 1.0)
    nz = np.sqrt(1.0 - 0.85 * nb * nb)
    return 0.62 + 0.45 * np.clip(-0.4 * nb + 0.9 * nz, 0.0, None)


def store_highlight(nb: np.ndarray) -> np.ndarray:
    """Specular highlight bands (additive), away from the edges."""
    nb = np.clip(nb, -1.0, 1.0)
    return (0.22 * np.exp(-((nb + 0.35) / 0.10) ** 2) + 0.06 * np.exp(-((nb - 0.55) / 0.10) ** 2)).astype(np.float32)


def draw_store(frame: np.ndarray, cam: Camera, i: int, cg_XZ, theta: float, yaw_deg: float,
               shape: dict, store_len: float, d: float, base_colour) -> tuple[int, int, int, int]:
    """Draw the store into ``frame`` (in place) and return the pixel box drawn (u0, v0, w, h)."""
    H, W = frame.shape[:2]
    k = float(cam.k[i])
    cy = float(np.cos(np.radians(yaw_deg)))
    R = 0.5 * shape["diameter_m"]
    a_tail, a_tc, a_nc, a_nose, Lt, Ln = store_profile(shape, store_len, d, cy)
    span = max(R, shape["fin_span_m"] + 0.5 * R) if shape["fin"] else R
    e = np.array([np.cos(theta), np.sin(theta)])
    n = np.array([-np.sin(theta), np.cos(theta)])
    corners = [np.asarray(cg_XZ) + a * e + b * n for a in (a_tail, a_nose) for b in (-span, span)]
    uv = cam.to_image(i, np.array(corners))
    u0 = int(np.clip(np.floor(uv[:, 0].min()) - 3, 0, W))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + 4, 0, W))
    v0 = int(np.clip(np.floor(uv[:, 1].min()) - 3, 0, H))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + 4, 0, H))
    if u1 <= u0 or v1 <= v0:
        return u0, v0, 0, 0
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    XZ = cam.to_formation(i, np.stack([uu, vv], -1)) - np.asarray(cg_XZ)
    a = XZ[..., 0] * e[0] + XZ[..., 1] * e[1]
    b = XZ[..., 0] * n[0] + XZ[..., 1] * n[1]
    sd = np.minimum(np.minimum(sd_ellipse(a - a_tc, b, Lt, R), sd_ellipse(a - a_nc, b, Ln, R)),
                    sd_box(a, b, a_tc, a_nc, -R, R))
    body = coverage_from_sd(sd * k)
    shade = store_shade(b / R)[..., None] * np.asarray(base_colour, np.float32)
    shade = shade + store_highlight(b / R)[..., None]
    col = np.asarray(base_colour, np.float32)
    roi = frame[v0:v1, u0:u1]
    if shape["fin"]:
        f0 = a_tail + 0.12 * cy
        fr = shape["fin_root_m"] * cy
        s_ = R * 0.45 + shape["fin_span_m"]
        for sgn in (1.0, -1.0):
            verts = np.array([[f0, 0.0], [f0 + fr, 0.0], [f0 + 0.75 * fr, sgn * s_], [f0 + 0.2 * fr, sgn * s_]])
            if sgn < 0:
                verts = verts[::-1]
            cov = coverage_from_sd(sd_convex(a, b, verts) * k)
            _over(roi, np.zeros(cov.shape, np.float32), cov.astype(np.float32), col * 0.78)
    _over(roi, np.zeros(body.shape, np.float32), body.astype(np.float32), shade.astype(np.float32))
    return u0, v0, u1 - u0, v1 - v0
