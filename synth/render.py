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


# ================================================================ random looks (synth.appearance)
# Everything below draws a look of synth.appearance (``randomize``); the functions above, which
# draw the scenarios' own look, are not used by it and stay as they were.
LUMA_RGB = np.array([0.2126, 0.7152, 0.0722], np.float32)
STORE_RELEASE_Z_M = 1.20          # physics.STORE_RELEASE_CG_M[1]: the store's axis at release (body frame)


def _fbm(rng: np.random.Generator, h: int, w: int, octaves, aspect: float = 1.0) -> np.ndarray:
    """Fractal noise (h, w), zero mean and unit std: random grids of ``cells`` columns enlarged bicubically.

    ``octaves``: (cells across the width, amplitude) pairs; ``aspect`` > 1 stretches the
    features along the width (clouds are wider than tall).
    """
    field = np.zeros((h, w), np.float32)
    for cells, amp in octaves:
        cells = max(2, int(round(cells)))
        g = rng.standard_normal((max(2, int(cells * h / w * aspect) + 1), cells + 1)).astype(np.float32)
        field += np.float32(amp) * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    return (field - field.mean()) / (field.std() + 1e-6)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _text_mask(text: str, height_px: float, mirror: bool) -> np.ndarray:
    """Stencilled text as a float32 coverage patch (rows down, columns along the reading direction).

    Drawn antialiased at twice the size and halved (area average), so that letters a few pixels
    high become the soft small marks they are on film. ``mirror`` flips it left to right: the
    patch is laid on a surface whose x axis runs leftward in the image (a left-flying aircraft),
    where it then reads correctly.
    """
    font = cv2.FONT_HERSHEY_SIMPLEX
    h2 = max(2.0 * height_px, 2.0)
    scale = h2 / 22.0
    thick = max(1, int(round(scale * 2.2)))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    m = thick + 2
    img = np.zeros((th + base + 2 * m, tw + 2 * m), np.uint8)
    cv2.putText(img, text, (m, m + th), font, scale, 255, thick, cv2.LINE_AA)
    img = cv2.resize(img, ((img.shape[1] + 1) // 2, (img.shape[0] + 1) // 2), interpolation=cv2.INTER_AREA)
    out = img.astype(np.float32) / 255.0
    return out[:, ::-1].copy() if mirror else out


# ---------------------------------------------------------------- background
class Background:
    """The film's background: a sky canvas shifted per frame, or terrain seen in perspective.

    Sky (clear, cumulus, overcast, haze): drawn once on the padded canvas of
    :func:`render_sky` and shifted per frame by whole pixels (:func:`sky_frame`; the clouds
    drift). Terrain: a ground texture (fields, hedges, woods, water, roads) drawn once, mapped
    per frame through a camera pitched down at ``depression_deg`` from ``height_m`` above the
    ground; the ground slides backward at the airspeed (true time), rows farther away move
    less, haze grows with range up to a horizon that is level with the formation frame (it
    rolls with the camera). A mip pyramid of the texture keeps the far rows from aliasing.
    """

    def __init__(self, cam: Camera, bg: dict, t_true: np.ndarray, airspeed: float, rng: np.random.Generator):
        self.cam, self.bg = cam, bg
        self.W, self.H = cam.width, cam.height
        self.kind = bg["kind"]
        if self.kind == "terrain":
            self._init_terrain(t_true, airspeed, rng)
        else:
            self.canvas = self._sky_canvas(rng)
            self.drift = float(bg["cloud_drift_px_per_frame"]) * self.W / 1600.0

    def frame(self, i: int) -> np.ndarray:
        if self.kind == "terrain":
            return self._terrain_frame(i)
        return sky_frame(self.canvas, self.W, self.H, self.drift * i)

    # ------------------------------------------------ sky
    def _sky_canvas(self, rng) -> np.ndarray:
        bg, W, H = self.bg, self.W, self.H
        pw, ph = int(PAD_FRAC * W), int(PAD_FRAC * H)
        CW, CH = W + 2 * pw + int(0.2 * W), H + 2 * ph
        f = 2 if self.kind == "cumulus" else 4       # cumulus edges are crisp: drawn at half size
        w2, h2 = CW // f + 1, CH // f + 1
        v = (np.arange(h2, dtype=np.float32) * f - ph) / max(H - 1, 1)          # image row fraction
        u = (np.arange(w2, dtype=np.float32) * f - pw) / max(W - 1, 1)
        s = np.clip(v, -0.2, 1.2)[:, None, None]
        top = np.asarray(bg["sky_top_rgb"], np.float32)
        hor = np.asarray(bg["sky_horizon_rgb"], np.float32)
        sky = (top * (1.0 - s) + hor * s) * np.ones((1, w2, 1), np.float32)
        ref = W / 1600.0
        if self.kind in ("overcast", "haze"):
            sc = float(bg["texture_scale"])
            tex = _fbm(rng, h2, w2, ((4 / sc, 1.0), (9 / sc, 0.5), (20 / sc, 0.25), (45 / sc, 0.12)), aspect=1.6)
            sky *= (1.0 + float(bg["texture_contrast"]) * tex)[..., None]
        if self.kind in ("cumulus", "haze") and bg.get("cloud_cover", 0.0) > 0:
            sc = float(bg.get("cloud_scale", 1.0))
            field = _fbm(rng, h2, w2, ((3 / sc, 1.0), (6 / sc, 0.5), (12 / sc, 0.25), (25 / sc, 0.14),
                                       (50 / sc, 0.07), (100 / sc, 0.035)), aspect=2.0)
            thresh = float(np.quantile(field, 1.0 - float(bg["cloud_cover"])))
            if self.kind == "cumulus":
                dens = _smoothstep((field - thresh) / float(bg["cloud_edge"]))
                # lit tops, grey bases: a smoothed field's fall below a point (a cloud's lower side)
                # darkens it, and so does the depth below the cloud's top (self-shadowing)
                fb = cv2.GaussianBlur(field, (0, 0), sigmaX=max(2.0, 0.01 * w2))
                dz = max(1, int(round(0.02 * h2)))
                fall = fb - np.roll(fb, -dz, axis=0)
                fall /= fall.std() + 1e-6
                inside = (fb > thresh).astype(np.float32)
                depth = cv2.GaussianBlur(inside, (0, 0), sigmaX=max(2.0, 0.02 * h2))
                depth = np.clip(depth - np.roll(depth, dz, axis=0), 0.0, 1.0)      # just under a lit top: bright
                t = np.clip(0.45 + 0.35 * fall - 0.6 * depth, 0.0, 1.0)
                shade = float(bg["cloud_top"]) - (float(bg["cloud_top"]) - float(bg["cloud_base"])) * t
                cloud = shade[..., None] * np.array([1.0, 1.0, 1.02], np.float32)
                sky = sky * (1.0 - dens[..., None]) + dens[..., None] * cloud
            else:                                   # haze: faint, soft veils
                dens = 0.5 * np.clip((field - thresh) / 1.5, 0.0, 1.0)[..., None]
                sky = sky * (1.0 - dens) + dens * np.clip(hor * 1.05, 0, 1)
        if bg.get("glare", 0.0) > 0:                # the sun just outside a corner
            cu, cv_ = [(-0.1, -0.1), (1.1, -0.1), (-0.1, 1.1), (1.1, 1.1)][int(bg["glare_corner"])]
            r = np.hypot(u[None, :] - cu, (v[:, None] - cv_) * H / W)
            sky += (float(bg["glare"]) * np.exp(-r / 0.45))[..., None] * np.array([1.0, 0.97, 0.9], np.float32)
        if bg.get("horizon_v_frac", 2.0) < 1.0:     # distant ground below a level horizon
            vh = float(bg["horizon_v_frac"])
            ground = np.asarray(bg["ground_rgb"], np.float32)
            tex = _fbm(rng, h2, w2, ((8, 1.0), (30, 0.5), (90, 0.3)), aspect=4.0)
            depth = np.clip((v - vh) / 0.25, 0.0, 1.0)[:, None, None]
            haze = 0.92 - 0.5 * depth                 # the ground emerges from the haze below the horizon
            g = ground * (1.0 + 0.08 * tex[..., None])
            gsky = g * (1.0 - haze) + hor * haze
            below = np.clip((v - vh) * H / f + 0.5, 0.0, 1.0)[:, None, None]
            sky = sky * (1.0 - below) + gsky * below
        return cv2.resize(np.clip(sky, 0.0, 1.0).astype(np.float32), (CW, CH), interpolation=cv2.INTER_LINEAR)

    # ------------------------------------------------ terrain
    def _init_terrain(self, t_true, airspeed, rng) -> None:
        bg, cam, W, H = self.bg, self.cam, self.W, self.H
        self.f_px = float(cam.k[0]) * float(bg["aircraft_range_m"])      # focal length, px
        self.dep = np.radians(float(bg["depression_deg"]))
        self.h = float(bg["height_m"])
        # the texel: a little larger than a pixel at the bottom of the picture (the nearest ground)
        yb = 0.5 * (H - 1) / self.f_px
        s_bottom = self.h / (np.sin(self.dep) + yb * np.cos(self.dep))
        self.texel_m = s_bottom / self.f_px / float(bg["texel_scale"])
        self.slide = np.asarray(t_true, float) * airspeed * cam.sgn / self.texel_m     # texels, per frame
        self.T = int(2 ** np.clip(round(np.log2(2048 * W / 1600.0)), 9, 12))
        self.levels = _terrain_texture(rng, bg, self.T, self.texel_m)
        self.sky_top = np.asarray(bg["sky_top_rgb"], np.float32)
        self.haze = np.asarray(bg["sky_horizon_rgb"], np.float32)
        a = np.radians(float(bg["field_angle_deg"]))       # the field grid's angle to the flight path
        self.rot = (np.float32(np.cos(a)), np.float32(np.sin(a)))
        self._maps: dict = {}

    def _horizon_angle(self, i: int) -> float:
        """The horizon's image angle in frame i (rad, in (-90, 90] deg): that of the formation's X axis."""
        return float(np.arctan(np.tan(np.radians(self.cam.psi_deg[i]))))

    def _terrain_maps(self, ang: float):
        """For a horizon angle: the ground coordinates (texels, before a frame's slide) of the pixels,
        each mip level's weight and row band, and the constant part (haze and sky)."""
        W, H = self.W, self.H
        ca, sa = np.float32(np.cos(ang)), np.float32(np.sin(ang))
        du = np.arange(W, dtype=np.float32)[None, :] - np.float32((W - 1) / 2)
        dv = np.arange(H, dtype=np.float32)[:, None] - np.float32((H - 1) / 2)
        xp = (du * ca + dv * sa) / np.float32(self.f_px)          # along the horizon (ray slope)
        yp = (-du * sa + dv * ca) / np.float32(self.f_px)         # down, across it
        sd, cd = np.float32(np.sin(self.dep)), np.float32(np.cos(self.dep))
        den = sd + yp * cd                                       # > 0 below the horizon
        s = np.float32(self.h) / np.maximum(den, np.float32(1e-4))
        s = np.minimum(s, np.float32(self.h * 400.0))             # range; beyond, the haze hides the ground
        gx = s * xp / np.float32(self.texel_m)                    # ground across the view (texels)
        gy = -s * (cd - yp * sd) / np.float32(self.texel_m)       # ... and along it (away: up the texture)
        haze = 1.0 - np.exp(-s / np.float32(self.h * float(self.bg["visibility"])))
        # texels per pixel: across (s / f), along the view by 1 / sin of the ray's angle below the horizon
        sin_e = np.clip(den / np.sqrt(1 + xp * xp + yp * yp), 1e-3, 1.0)
        minif = s / np.float32(self.f_px * self.texel_m) / np.sqrt(sin_e)
        level = np.clip(np.log2(np.maximum(minif, 1.0)), 0.0, len(self.levels) - 1.0)
        up = np.clip(-den / 0.12, 0.0, 1.0)                      # the sky above the horizon: gradient upward
        sky = self.haze * (1.0 - up[..., None]) + self.sky_top * up[..., None]
        # the horizon, antialiased; the ground fades into the haze there, so the sky joins it without an edge
        wsky = np.clip(0.5 - den * np.float32(self.f_px) / np.sqrt(1 + yp * yp), 0.0, 1.0)
        ground_w = (1.0 - haze) * (1.0 - wsky)
        const = (haze * (1.0 - wsky))[..., None] * self.haze + wsky[..., None] * sky
        # the ground coordinates turned to the field grid's axes (the slide is along the flight path)
        c, s_ = self.rot
        tx = gx * c + gy * s_
        ty = -gx * s_ + gy * c
        parts = []
        for L in range(len(self.levels)):
            w = np.clip(1.0 - np.abs(level - L), 0.0, 1.0) * ground_w
            rows = np.flatnonzero((w > 1e-4).any(axis=1))
            if rows.size:
                r0, r1 = int(rows[0]), int(rows[-1]) + 1
                n = self.T / 2 ** L
                # the texture is periodic: its coordinates wrapped into one period here, once; a frame adds
                # its slide (also wrapped) and the remap's wrap border takes the sum's overflow (< 2 periods,
                # well inside the 16-bit range cv2.remap's fixed-point maps hold)
                bx = np.mod(tx[r0:r1] / np.float32(2 ** L), np.float32(n)).astype(np.float32)
                by = np.mod(ty[r0:r1] / np.float32(2 ** L), np.float32(n)).astype(np.float32)
                parts.append((L, r0, r1, cv2.merge([w[r0:r1].astype(np.float32)] * 3), bx, by))
        return parts, np.ascontiguousarray(const, np.float32)

    def _terrain_frame(self, i: int) -> np.ndarray:
        """Frame i's ground: drawn at a cached horizon angle, then turned by the frame's difference
        from it (the shake of the camera's roll, a fraction of a degree: the whole picture turns so).
        The cache is one angle, redrawn when a roll rate takes the difference past half a degree."""
        ang = self._horizon_angle(i)
        if not self._maps or abs(ang - self._maps["angle"]) > np.radians(0.5):
            self._maps = {"angle": ang, "maps": self._terrain_maps(ang)}
        parts, const = self._maps["maps"]
        img = const.copy()
        c, s_ = self.rot
        off = float(self.slide[i])
        for L, r0, r1, w3, bx, by in parts:
            n = self.T / 2 ** L
            ox = np.float32(np.mod(off * float(c) / 2 ** L, n))
            oy = np.float32(np.mod(-off * float(s_) / 2 ** L, n))
            part = cv2.remap(self.levels[L], bx + ox, by + oy, cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_WRAP)
            img[r0:r1] += cv2.multiply(part, w3)
        turn = ang - self._maps["angle"]
        if abs(turn) > 1e-9:
            # an image angle turns +u toward +v (clockwise on the screen): cv2's angle is the opposite sense
            M = cv2.getRotationMatrix2D(((self.W - 1) / 2.0, (self.H - 1) / 2.0), -np.degrees(turn), 1.0)
            img = cv2.warpAffine(img, M, (self.W, self.H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return img


def _fbm_periodic(rng: np.random.Generator, n: int, octaves) -> np.ndarray:
    """Fractal noise on an n x n torus (periodic in both axes), zero mean and unit std.

    Each octave is a random ``cells`` x ``cells`` grid, wrapped by two cells on every side and
    enlarged bicubically by n / cells (a power of two), then cut to one period: the result
    repeats with period n, so a texture built of it tiles without seams.
    """
    field = np.zeros((n, n), np.float32)
    for cells, amp in octaves:
        cells = int(2 ** np.clip(round(np.log2(max(cells, 2))), 1, np.log2(n)))
        s = n // cells
        g = np.pad(rng.standard_normal((cells, cells)).astype(np.float32), 2, mode="wrap")
        big = cv2.resize(g, ((cells + 4) * s, (cells + 4) * s), interpolation=cv2.INTER_CUBIC)
        field += np.float32(amp) * big[2 * s:2 * s + n, 2 * s:2 * s + n]
    return (field - field.mean()) / (field.std() + 1e-6)


def _periodic_lines(mask: np.ndarray, pts, thickness: int) -> None:
    """Draw a polyline (antialiased) on a periodic mask: once per neighbouring period."""
    T = mask.shape[0]
    base = np.asarray(pts, float)
    for ox in (-T, 0, T):
        for oy in (-T, 0, T):
            cv2.polylines(mask, [np.round((base + [ox, oy]) * 16).astype(np.int32)], False, 255, thickness,
                          cv2.LINE_AA, shift=4)


def _terrain_texture(rng, bg: dict, T: int, texel_m: float) -> list[np.ndarray]:
    """Ground albedo on a T x T torus (T a power of two) and two halvings: a patchwork of fields (a
    grid of random widths, with furrows and hedges), woods, water, roads, and fine texture."""
    from synth.appearance import TERRAIN_PALETTES
    palette = np.asarray(TERRAIN_PALETTES[bg["palette"]], np.float32)
    fs = max(float(bg["field_size_m"]) / texel_m, 6.0)

    def bounds():
        """Field boundaries from 0 to T exactly (so no field straddles the period's seam)."""
        n = max(2, int(round(T / fs)))
        w = rng.uniform(0.4, 1.6, n)
        return (np.cumsum(w) / w.sum() * T).astype(np.float32)

    bp, bq = bounds(), bounds()
    ax = np.arange(T, dtype=np.float32) + 0.5
    ip, iq = np.searchsorted(bp, ax), np.searchsorted(bq, ax)      # column and row of each texel's field
    ncell = len(bp) * len(bq)
    cell = iq[:, None] * len(bp) + ip[None, :]
    colour = palette[rng.integers(0, len(palette), ncell)] * rng.uniform(0.8, 1.2, (ncell, 1)).astype(np.float32)
    alb = colour[cell]
    if bg["furrows"] > 0:                            # ploughed or drilled fields: stripes along one side
        amp = ((rng.random(ncell) < 0.5) * rng.uniform(0, float(bg["furrows"]), ncell)).astype(np.float32)
        period = rng.uniform(2.5, 7.0, ncell).astype(np.float32)
        along = rng.random(ncell) < 0.5
        coord = np.where(along[cell], ax[None, :], ax[:, None])
        alb *= (1.0 + amp[cell] * np.sin(np.float32(2 * np.pi) * coord / period[cell]))[..., None]
    if bg["hedges"]:
        edges = np.concatenate([[0.0], bp])
        dp = np.min(np.abs(ax[:, None] - edges[None, :]), axis=1)
        edges = np.concatenate([[0.0], bq])
        dq = np.min(np.abs(ax[:, None] - edges[None, :]), axis=1)
        hedge = (np.clip(1.8 - np.minimum(dq[:, None], dp[None, :]), 0.0, 1.0) * 0.8)[..., None]
        alb = alb * (1.0 - hedge) + hedge * np.array([0.03, 0.05, 0.02], np.float32)
    if bg["woods"] > 0:
        wf = _fbm_periodic(rng, T, ((4, 1.0), (8, 0.5), (16, 0.25), (64, 0.08)))
        th = float(np.quantile(wf[::4, ::4], 1.0 - float(bg["woods"])))
        wm = np.clip((wf - th) / 0.15, 0.0, 1.0)[..., None]
        canopy = np.array([0.03, 0.06, 0.025], np.float32) * (1.0 + 0.35 * _fbm_periodic(rng, T, ((T // 8, 1.0), (T // 4, 0.6))))[..., None]
        alb = alb * (1.0 - wm) + canopy * wm
    water = np.zeros((T, T), np.uint8)
    if bg["water"] == "lake":
        lf = _fbm_periodic(rng, T, ((2, 1.0), (4, 0.5), (8, 0.25), (32, 0.06)))
        water = (np.clip((lf - float(np.quantile(lf[::4, ::4], 0.9))) / 0.05, 0.0, 1.0) * 255).astype(np.uint8)
    elif bg["water"] == "river":
        pts, x, y, h = [], rng.uniform(0, T), 0.0, rng.uniform(0, np.pi)
        while y < T:
            pts.append((x, y))
            h += rng.normal(0, 0.35)
            x += 40 * np.cos(h)
            y += 40 * abs(np.sin(h)) + 15
        pts.append((x, y))
        # sheared and stretched to end where it began, one period on: the river then continues across the seam
        pts = np.array(pts)
        frac = pts[:, 1] / pts[-1, 1]
        pts = np.stack([pts[:, 0] - (pts[-1, 0] - pts[0, 0]) * frac, frac * T], -1)
        _periodic_lines(water, pts, max(2, int(rng.uniform(6, 25))))
    if water.any():
        wm = (water.astype(np.float32) / 255.0)[..., None]
        alb = alb * (1.0 - wm) + np.asarray(bg["water_rgb"], np.float32) * wm
    if bg["roads"]:
        roads = np.zeros((T, T), np.uint8)
        tones = []
        for _ in range(int(bg["roads"])):
            x, y, h = rng.uniform(0, T), rng.uniform(0, T), rng.uniform(0, 2 * np.pi)
            pts = []
            for _ in range(7):
                pts.append((x, y))
                h += rng.normal(0, 0.12)
                x, y = x + T / 6 * np.cos(h), y + T / 6 * np.sin(h)
            _periodic_lines(roads, pts, max(1, int(rng.uniform(2, 5))))
            tones.append(rng.uniform(0.06, 0.4))
        rm = (roads.astype(np.float32) / 255.0)[..., None]
        alb = alb * (1.0 - rm) + np.float32(np.mean(tones)) * np.array([1.0, 1.0, 0.97], np.float32) * rm
    alb *= (1.0 + float(bg["texture_contrast"]) * _fbm_periodic(rng, T, ((T // 32, 1.0), (T // 8, 0.6), (T // 2, 0.4))))[..., None]
    alb = np.clip(alb, 0.0, 1.0).astype(np.float32)
    levels = [alb]
    for _ in range(2):
        # halvings of the torus: wrapped by 8 texels so the smoothing crosses the seam, then cut
        big = cv2.copyMakeBorder(levels[-1], 8, 8, 8, 8, cv2.BORDER_WRAP)
        levels.append(np.ascontiguousarray(cv2.pyrDown(big)[4:-4, 4:-4]))
    levels[0] = cv2.GaussianBlur(cv2.copyMakeBorder(alb, 4, 4, 4, 4, cv2.BORDER_WRAP), (0, 0), sigmaX=0.6)[4:-4, 4:-4].copy()
    return levels


# ---------------------------------------------------------------- aircraft (random look)
def render_aircraft_look(cam: Camera, look: dict, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The aircraft of a look in its release pose on the padded canvas (as :func:`render_aircraft`).

    Draw order, back to front: fuselage (paint, camouflage, lighting gradient), panel lines,
    cheat line, stencils, canopy, roundel (shaded as the fuselage: the same surface), stores on
    neighbouring pylons (farther from the camera than the dropped store, which is drawn over
    them) with their pylons, the wing edge-on and the dropped store's pylon.
    """
    ac, rd = look["aircraft"], look["roundel"]
    R_store = 0.5 * float(look["store"]["shape"]["diameter_m"])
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

    def rect(x0, x1, z0, z1):
        return [[x0, z0], [x1, z1], [x0, z1], [x1, z0]]

    top, bot = float(ac["top_m"]), float(ac["bottom_m"])
    nose_x0, nose_len = float(ac["nose_x_m"]), float(ac["nose_length_m"])
    zc, hz = 0.5 * (top + bot), 0.5 * (bot - top)
    base = np.asarray(ac["fuselage_rgb"], np.float32)
    g = float(ac["shade_gradient"])

    def shade(z):
        """The fuselage's lighting: brighter on top for g > 0 (light from above), over its height."""
        return (1.0 + g * (1.0 - 2.0 * np.clip((z - top) / (bot - top), 0.0, 1.0))).astype(np.float32)

    camo = None
    if ac.get("camouflage"):
        # blobs of a second paint: a smooth field in body coordinates, cut with a soft edge
        res, x_lo, z_lo = 20.0, -16.0, -1.8
        cw, ch = int(26.0 * res), int(3.2 * res)
        sc = float(ac["camouflage"]["scale_m"])
        field = _fbm(rng, ch, cw, ((26.0 / sc, 1.0), (52.0 / sc, 0.4)), aspect=1.0)
        camo = (res, x_lo, z_lo, field, np.asarray(ac["camouflage"]["rgb"], np.float32))

    def albedo(x, z):
        if camo is None:
            return np.broadcast_to(base, x.shape + (3,))
        res, x_lo, z_lo, field, c2 = camo
        f = cv2.remap(field, ((x - x_lo) * res).astype(np.float32), ((z - z_lo) * res).astype(np.float32),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        m = np.clip((f - 0.25) / 0.12, 0.0, 1.0)[..., None]
        return base * (1.0 - m) + c2 * m

    def fus_sd(x, z):
        return np.minimum(sd_box(x, z, -big, nose_x0, top, bot), sd_ellipse(x - nose_x0, z - zc, nose_len, hz))

    def inside_fus(x, z):
        return coverage_from_sd(fus_sd(x, z) * k)

    draw(rect(-big, nose_x0 + nose_len + 0.1, top, bot), fus_sd, lambda x, z: (albedo(x, z) * shade(z)[..., None]))
    # panel lines (thin bands, darker or lighter than the paint)
    pl = ac["panel_lines"]
    line = np.asarray(base * float(pl["tone"]), np.float32)
    hw = 0.5 * float(pl["width_m"])
    for px in pl["x_m"]:
        draw(rect(px - 0.05, px + 0.05, top, bot), lambda x, z, px=px: np.abs(x - px) - hw, line, inside_fus)
    for pz in pl["z_m"]:
        draw(rect(-big, nose_x0 + 0.5, pz - 0.05, pz + 0.05), lambda x, z, pz=pz: np.abs(z - pz) - hw, line, inside_fus)
    if ac.get("cheat_line"):
        z0, z1 = ac["cheat_line"]["z_m"]
        draw(rect(-big, nose_x0 + 1.0, z0 - 0.05, z1 + 0.05), lambda x, z: sd_box(x, z, -big, nose_x0 + 0.9, z0, z1),
             np.asarray(ac["cheat_line"]["rgb"], np.float32), inside_fus)
    # stencils: text laid on the fuselage in body coordinates (mirrored on a left-flying aircraft)
    kp = k
    for st in ac["stencils"]:
        patch = _text_mask(st["text"], float(st["height_m"]) * kp, mirror=cam.sgn < 0)
        ph_m, pw_m = patch.shape[0] / kp, patch.shape[1] / kp
        x0, z0 = float(st["x_m"]) - 0.5 * pw_m, float(st["z_m"]) - 0.5 * ph_m
        u0, v0, w, h = _canvas_box(cam, rect(x0, x0 + pw_m, z0, z0 + ph_m), pad, shape)
        if not (w and h):
            continue
        x, z = X[v0:v0 + h, u0:u0 + w], Z[v0:v0 + h, u0:u0 + w]
        a = cv2.remap(patch, ((x - x0) * kp).astype(np.float32), ((z - z0) * kp).astype(np.float32),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        colour = base * 0.22 if st["tone"] == "dark" else np.array([0.86, 0.86, 0.84], np.float32)
        _over(rgb[v0:v0 + h, u0:u0 + w], alpha[v0:v0 + h, u0:u0 + w], (a * inside_fus(x, z)).astype(np.float32),
              (colour * shade(z)[..., None]).astype(np.float32))
    if ac.get("canopy"):
        draw(rect(nose_x0 - 2.9, nose_x0 + 0.3, top - 0.5, top),
             lambda x, z: np.maximum(sd_ellipse(x - (nose_x0 - 1.3), z - top, 1.5, 0.45), z - top),
             (0.20, 0.26, 0.30))
    # roundel: concentric discs, outer first, painted on the fuselage (its lighting)
    for ring in rd["rings"]:
        rr = 0.5 * float(ring["diameter_m"])
        c = np.asarray(ring["rgb"], np.float32)
        draw(rect(-rr, rr, -rr, rr), lambda x, z, rr=rr: np.hypot(x, z) - rr,
             lambda x, z, c=c: c * shade(z)[..., None])
    # the wing edge-on: the union of its sections along the span (synth.appearance.draw_aircraft)
    from synth.appearance import wing_section
    wg = ac["wing"]
    t = float(wg["thickness"])
    sections = [wing_section(wg, s) for s in np.linspace(-0.4, 1.0, 8)]
    z_ch = float(wg["z_chord_m"])

    def wing_surfaces(x, sec):
        x_te, chord, zc_ = sec["x_te_m"], sec["chord_m"], sec["z_chord_m"]
        xc = np.clip((x_te + chord - x) / chord, 0.0, 1.0)
        yt = 5 * t * chord * (0.2969 * np.sqrt(xc) - 0.1260 * xc - 0.3516 * xc**2 + 0.2843 * xc**3 - 0.1036 * xc**4)
        camber = 0.02 * chord * np.sin(np.pi * xc)
        return zc_ - camber - yt, zc_ - camber + yt

    # stores on neighbouring pylons (behind the wing): bodies of revolution hung from their sections
    for o in ac["other_stores"]:
        _other_store(draw, rect, o, wing_section(wg, float(o["station"]))["z_chord_m"])
    wing_col = base * float(wg["tone"])

    def wing_inside(xx, zz):
        inside = np.zeros(xx.shape, bool)
        for sec in sections:
            zu, zl = wing_surfaces(xx, sec)
            inside |= (xx >= sec["x_te_m"]) & (xx <= sec["x_te_m"] + sec["chord_m"]) & (zz >= zu) & (zz <= zl)
        return inside
    xs = [sec["x_te_m"] for sec in sections] + [sec["x_te_m"] + sec["chord_m"] for sec in sections]
    zs = [sec["z_chord_m"] for sec in sections]
    half = 0.5 * t * max(sec["chord_m"] for sec in sections) + 0.05
    box = _canvas_box(cam, rect(min(xs), max(xs), min(zs) - half, max(zs) + half), pad, shape)
    _paste(rgb, alpha, box, _supersampled(wing_inside, cam, box, pad), wing_col)
    # the dropped store's pylon: from inside the wing down to the store's top at release (1 cm overlap)
    py = ac["pylon"]
    xf, xb = float(py["x_front_m"]), float(py["x_back_m"])
    zt, zb = z_ch, STORE_RELEASE_Z_M - R_store + 0.01
    span = xf - xb
    if py["shape"] == "swept":
        verts = _ccw([[xb, zt], [xf, zt], [xf - 0.55 * span, zb], [xb - 0.1 * span, zb]])
    else:
        verts = _ccw([[xb, zt], [xf, zt], [xf - 0.25 * span, zb], [xb + 0.15 * span, zb]])
    if py["shape"] == "rounded":
        # a fairing: the trapezoid's front replaced by a quarter ellipse
        def pylon_inside(xx, zz):
            body = sd_convex(xx, zz, verts) <= 0
            nose = ((xx - (xf - 0.25 * span)) / (0.25 * span + 1e-9)) ** 2 + ((zz - zt) / (zb - zt)) ** 2 <= 1.0
            return (body & (xx <= xf - 0.25 * span)) | (nose & (zz >= zt) & (zz <= zb))
    else:
        def pylon_inside(xx, zz):
            return sd_convex(xx, zz, verts) <= 0
    box = _canvas_box(cam, verts, pad, shape)
    _paste(rgb, alpha, box, _supersampled(pylon_inside, cam, box, pad), base * float(py["tone"]))
    return rgb, alpha


def _signed_area(v) -> float:
    v = np.asarray(v, float)
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def _ccw(verts) -> np.ndarray:
    """Vertices in the order :func:`sd_convex` expects (counter-clockwise in its (a, b) plane)."""
    v = np.asarray(verts, float)
    return v if _signed_area(v) > 0 else v[::-1].copy()


def _other_store(draw, rect, o: dict, z_wing: float) -> None:
    """A store on a neighbouring pylon (body frame, drawn into the aircraft canvas), with its pylon."""
    s = float(o["scale"])
    L, R = float(o["length_m"]) * s, 0.5 * float(o["diameter_m"]) * s
    xc, zc = float(o["x_m"]), float(o["z_m"])
    col = np.asarray(o["rgb"], np.float32)
    kind = o["kind"]
    nose = {"tank": 0.3, "bomb": 0.28, "missile": 0.12, "pod": 0.08}[kind] * L
    tail = {"tank": 0.22, "bomb": 0.2, "missile": 0.03, "pod": 0.06}[kind] * L
    a0, a1 = xc - 0.5 * L, xc + 0.5 * L
    ztop = zc - R
    pv = _ccw([[xc - 0.18 * L, z_wing], [xc + 0.12 * L, z_wing], [xc + 0.08 * L, ztop + 0.01],
               [xc - 0.14 * L, ztop + 0.01]])
    draw(pv, lambda x, z: sd_convex(x, z, pv), col * 0.7)

    def sd(x, z):
        body = sd_box(x, z, a0 + tail, a1 - nose, zc - R, zc + R)
        # each end reaches 5 cm into the cylinder (no seam at the join)
        n = np.maximum(sd_ellipse(x - (a1 - nose), z - zc, nose, R), (a1 - nose) - x - 0.05)
        t = np.maximum(sd_ellipse(x - (a0 + tail), z - zc, max(tail, 1e-3), R), x - (a0 + tail) - 0.05)
        return np.minimum(np.minimum(body, n), t)

    def colour(x, z):
        nb = np.clip((z - zc) / R, -1.0, 1.0)
        return (col * (0.7 + 0.45 * np.sqrt(1.0 - 0.8 * nb * nb) - 0.15 * nb)[..., None]).astype(np.float32)

    if kind in ("bomb", "missile"):
        f0 = a0 + (0.0 if kind == "bomb" else 0.02 * L)
        cr, sp = (0.18 if kind == "bomb" else 0.1) * L, (1.2 if kind == "bomb" else 1.6) * R
        for sgn in (-1.0, 1.0):
            fv = _ccw([[f0, zc], [f0 + cr, zc], [f0 + 0.7 * cr, zc + sgn * (R + sp)], [f0 + 0.1 * cr, zc + sgn * (R + sp)]])
            draw(fv, lambda x, z, fv=fv: sd_convex(x, z, fv), col * 0.8)
        if kind == "missile":
            m0 = xc + 0.05 * L
            for sgn in (-1.0, 1.0):
                fv = _ccw([[m0, zc], [m0 + 0.12 * L, zc], [m0 + 0.1 * L, zc + sgn * (R + 0.8 * R)],
                           [m0 + 0.02 * L, zc + sgn * (R + 0.8 * R)]])
                draw(fv, lambda x, z, fv=fv: sd_convex(x, z, fv), col * 0.8)
    draw(rect(a0, a1, zc - R, zc + R), sd, colour)


# ---------------------------------------------------------------- store (random look)
def store_light_vectors(light: dict) -> tuple[np.ndarray, np.ndarray]:
    """Light direction l and Blinn half vector h in the store's (b, c, a) frame: b across (down in
    the picture), c toward the camera, a along the axis (toward the nose).

    ``azimuth_deg``: the light's direction about the axis, 0 from the camera, +90 from above,
    -90 from below, 180 from behind the store; ``axial``: its component along the axis.
    """
    az = np.radians(float(light["azimuth_deg"]))
    ax = float(np.clip(light["axial"], -0.95, 0.95))
    r = np.sqrt(1.0 - ax * ax)
    lv = np.array([-np.sin(az) * r, np.cos(az) * r, ax])
    hv = lv + np.array([0.0, 1.0, 0.0])
    n = np.linalg.norm(hv)
    hv = hv / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])
    return lv, hv


def store_lighting(nb, cos_t, sin_t, light: dict):
    """Diffuse factor, specular term and the reflected ray's b component on the body.

    ``nb``: the position across the body at a station, b / r (-1 upper limb, +1 lower limb);
    ``cos_t``, ``sin_t``: the surface's tilt toward the tip (0 on the cylinder). The surface
    normal is (nb cos_t, sqrt(1 - nb^2) cos_t, sin_t). Lambert plus ambient, Blinn specular.
    """
    lv, hv = store_light_vectors(light)
    nb = np.clip(nb, -1.0, 1.0)
    nc = np.sqrt(np.maximum(1.0 - nb * nb, 0.0))
    n_b, n_c = nb * cos_t, nc * cos_t
    ndl = n_b * lv[0] + n_c * lv[1] + sin_t * lv[2]
    amb = float(light["ambient"])
    diffuse = amb + (1.0 - amb) * np.maximum(ndl, 0.0)
    ndh = np.maximum(n_b * hv[0] + n_c * hv[1] + sin_t * hv[2], 0.0)
    spec = float(light["specular"]) * ndh ** float(light["shininess"]) * (ndl > 0)
    refl_b = 2.0 * n_c * n_b                           # the mirror ray's b (view along -c): < 0 sees the sky
    return diffuse, spec, refl_b


def store_light_levels(light: dict) -> tuple[float, float, float]:
    """Min, mean and max across the cylinder of the shading (diffuse + specular) for albedo 1."""
    nb = np.linspace(-0.98, 0.98, 99)
    d, s, _ = store_lighting(nb, 1.0, 0.0, light)
    tot = d + s
    return float(tot.min()), float(tot.mean()), float(tot.max())


def sd_ogive(s, b, L, R):
    """Signed distance to a tangent ogive of length L and base radius R (s from its base toward its
    tip, b across). Exact: two circular arcs, and the tip point for the points beyond it (those
    whose nearest point on the outline is the tip). Behind its base (s < 0) the lens continues,
    narrowing, inside the cylinder the ogive sits on."""
    rho = (R * R + L * L) / (2.0 * R)
    c = rho - R
    q = np.abs(b)
    beyond = (q + c) * L - s * c < 0.0
    return np.where(beyond, np.hypot(s - L, q), np.hypot(s, q + c) - rho)


def _tip_radius(s, L, R, kind):
    """Radius and slope dr/ds (s from the base toward the tip) of an ellipsoidal or ogive end."""
    s = np.clip(s, 0.0, L)
    if kind == "ogive":
        rho = (R * R + L * L) / (2.0 * R)
        root = np.sqrt(np.maximum(rho * rho - s * s, 1e-12))
        return np.maximum(root - (rho - R), 0.0), -s / root
    x = s / L
    root = np.sqrt(np.maximum(1.0 - x * x, 1e-6))
    return R * np.sqrt(np.maximum(1.0 - x * x, 0.0)), -R * x / (L * root)


class StoreLook:
    """A look's store for one film: its shape, its lighting and its paint as an albedo map.

    The albedo map is laid out in (station from the tail tip, m; nb = b / r across the
    body), so bands run round the body, stripes along it (following the nose and tail's
    taper) and stencils sit on the cylinder; it is sampled per frame by cv2.remap.
    """

    def __init__(self, store: dict, length_m: float, k0: float, sgn: float, env_up, env_down,
                 rng: np.random.Generator):
        shp, paint = store["shape"], store["paint"]
        self.shape, self.light = shp, paint["light"]
        self.R = 0.5 * float(shp["diameter_m"])
        # the ends fit the scenario's length with at least 0.1 m of cylinder
        Ln, Lt = float(shp["nose_length_m"]), float(shp["tail_length_m"])
        room = max(length_m - 0.1, 0.2)
        if Ln + Lt > room:
            Ln, Lt = Ln * room / (Ln + Lt), Lt * room / (Ln + Lt)
        self.Ln, self.Lt = Ln, Lt
        self.env_up = np.asarray(env_up, np.float32)
        self.env_down = np.asarray(env_down, np.float32)
        base = np.asarray(paint["base_rgb"], np.float32)
        self.base = base
        res = max(2.0 * k0, 40.0)                       # map pixels per metre
        self.res = res
        cols = int(np.ceil((length_m + 0.2) * res)) + 2
        rows = max(16, int(np.ceil(2.0 * self.R * res)) + 1)
        alb = np.ones((rows, cols, 3), np.float32) * base
        if paint["weathering"] > 0:
            tex = _fbm(rng, rows, cols, ((cols / res * 3, 1.0), (cols / res * 9, 0.5), (cols / res * 30, 0.3)),
                       aspect=1.0)
            alb *= (1.0 + float(paint["weathering"]) * tex)[..., None]
        col_of = lambda m: int(round(m * res))                          # noqa: E731 - a station's map column
        row_of = lambda nb: (nb + 1.0) * 0.5 * (rows - 1)               # noqa: E731
        for band in paint["bands"]:
            c0, c1 = max(col_of(band["from_m"]), 0), min(col_of(band["to_m"]), cols)
            if c1 > c0:
                alb[:, c0:c1] = np.asarray(band["rgb"], np.float32)
        for st in paint["stripes"]:
            c0, c1 = max(col_of(st["from_m"]), 0), min(col_of(st["to_m"]), cols)
            r0 = int(round(row_of(st["nb"] - st["half_width_nb"])))
            r1 = int(round(row_of(st["nb"] + st["half_width_nb"]))) + 1
            if c1 > c0 and r1 > r0:
                alb[max(r0, 0):min(r1, rows), c0:c1] = np.asarray(st["rgb"], np.float32)
        rows_per_m = (rows - 1) / (2.0 * self.R)
        for st in paint["stencils"]:
            patch = _text_mask(st["text"], float(st["height_m"]) * rows_per_m, mirror=sgn < 0)
            ph, pw = patch.shape
            r0 = int(round(row_of(st["nb"]) - ph / 2))
            c0 = int(round(col_of(st["at_m"]) - pw / 2))
            rr0, cc0 = max(r0, 0), max(c0, 0)
            rr1, cc1 = min(r0 + ph, rows), min(c0 + pw, cols)
            if rr1 <= rr0 or cc1 <= cc0:
                continue
            a = patch[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0, None]
            colour = base * 0.2 if st["tone"] == "dark" else np.clip(base * 2.2 + 0.3, 0, 0.9).astype(np.float32)
            alb[rr0:rr1, cc0:cc1] = alb[rr0:rr1, cc0:cc1] * (1.0 - a) + colour * a
        self.albedo = np.ascontiguousarray(np.clip(alb, 0.003, 1.0))
        self.rows = rows

    def radius(self, a, a_tail, a_tc, a_nc, a_nose, Lt, Ln):
        """Local radius r(a), and the surface tilt (cos, sin; sin > 0 toward the nose) at stations a."""
        R = self.R
        r = np.full(np.shape(a), R)
        slope = np.zeros(np.shape(a))
        nose = a > a_nc
        tail = a < a_tc
        if nose.any():
            rn, dn = _tip_radius(a[nose] - a_nc, Ln, R, self.shape["nose"])
            r[nose], slope[nose] = rn, dn
        if tail.any():
            rt, dt = _tip_radius(a_tc - a[tail], Lt, R, self.shape["tail"])
            r[tail], slope[tail] = rt, -dt
        # normal tilt toward the axis direction: n_a = -dr/da / sqrt(1 + (dr/da)^2)
        inv = 1.0 / np.sqrt(1.0 + slope * slope)
        return r, inv, -slope * inv


def _end_sd(s, b, L, R, kind, overlap):
    """Signed distance to an ellipsoidal or ogive end (s from its base toward its tip), cut at
    s = -overlap: the end reaches that far into the cylinder (inside which it lies), so that the
    union with the cylinder has no seam of zero distance at the join."""
    sd = sd_ogive(s, b, L, R) if kind == "ogive" else sd_ellipse(s, b, L, R)
    return np.maximum(sd, -(s + overlap))


def draw_store_look(frame: np.ndarray, cam: Camera, i: int, cg_XZ, theta: float, yaw_deg: float,
                    look: StoreLook, store_len: float, d: float, masks: dict | None = None) -> tuple[int, int, int, int]:
    """Draw a look's store into ``frame`` (in place); returns the pixel box drawn (u0, v0, w, h).

    The body of revolution's outline is the truth's: tail tip at -d, nose tip at store_len - d
    from the c.g. along the axis (foreshortened by the yaw), whatever its ends' shapes; the fins
    are drawn over its outline (those on the camera's side) or behind it. A sharp (ogive) tip's
    pixels are supersampled (8 x 8): there the signed-distance ramp would overstate the
    coverage. ``masks`` (a dict) receives the frame's coverage of the body alone ("body") and
    of the fins ("fins"), full-frame float32 arrays.
    """
    H, W = frame.shape[:2]
    k = float(cam.k[i])
    cy = float(np.cos(np.radians(yaw_deg)))
    R = look.R
    Ln, Lt = look.Ln * cy, look.Lt * cy
    a_tail, a_nose = -d * cy, (store_len - d) * cy
    a_tc, a_nc = a_tail + Lt, a_nose - Ln
    shp = look.shape
    e = np.array([np.cos(theta), np.sin(theta)])
    n = np.array([-np.sin(theta), np.cos(theta)])
    # fins: (vertices in (a, b), in front of the body?, shade)
    fins = []
    amb = float(look.light["ambient"])
    lv, _ = store_light_vectors(look.light)
    if shp["fins"] != "none":
        fp = shp["fin"]
        le = a_tail + float(fp["root_le_m"]) * cy
        te = le - float(fp["root_chord_m"]) * cy
        tle = le - float(fp["sweep_m"]) * cy
        tte = tle - float(fp["tip_chord_m"]) * cy
        r_le = float(look.radius(np.array([le]), a_tail, a_tc, a_nc, a_nose, Lt, Ln)[0][0])
        r_te = float(look.radius(np.array([max(te, a_tail)]), a_tail, a_tc, a_nc, a_nose, Lt, Ln)[0][0])
        span = float(fp["span_m"])
        angles = {"dorsal": [0.0], "ventral": [180.0],
                  "cruciform": [float(fp["roll_deg"]) + 90.0 * j for j in range(4)]}[shp["fins"]]
        for phi in np.radians(angles):
            cb, sphi = -np.cos(phi), np.sin(phi)
            if abs(cb) < 0.05:
                continue                                  # edge-on, pointing at or away from the camera
            near = sphi > 1e-6
            root_f = 1.0 if near else 0.2                 # a near fin starts on the surface, others inside the body
            verts = _ccw([[te, cb * r_te * root_f], [le, cb * r_le * root_f],
                          [tle, cb * (r_le + span)], [tte, cb * (r_le + span)]])
            n_fin = np.array([np.sin(phi), np.cos(phi)])  # the fin's face normal in (b, c), toward the camera
            fshade = amb + (1.0 - amb) * max(0.0, float(n_fin[0] * lv[0] + n_fin[1] * lv[1]))
            fins.append((verts, near, fshade))
    pts = [(a_tail, -R), (a_nose, R), (a_tail, R), (a_nose, -R)] + [tuple(v) for f in fins for v in f[0]]
    corners = [np.asarray(cg_XZ) + pa * e + pb * n for pa, pb in pts]
    uv = cam.to_image(i, np.array(corners))
    u0 = int(np.clip(np.floor(uv[:, 0].min()) - 3, 0, W))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + 4, 0, W))
    v0 = int(np.clip(np.floor(uv[:, 1].min()) - 3, 0, H))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + 4, 0, H))
    if masks is not None:
        masks["body"] = np.zeros((H, W), np.float32)
        masks["fins"] = np.zeros((H, W), np.float32)
    if u1 <= u0 or v1 <= v0:
        return u0, v0, 0, 0
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    XZ = cam.to_formation(i, np.stack([uu, vv], -1)) - np.asarray(cg_XZ)
    a = XZ[..., 0] * e[0] + XZ[..., 1] * e[1]
    b = XZ[..., 0] * n[0] + XZ[..., 1] * n[1]

    overlap = min(0.1, 0.45 * (a_nc - a_tc))          # the ends reach this far into the cylinder (m)

    def body_sd(a, b):
        return np.minimum(np.minimum(_end_sd(a_tc - a, b, Lt, R, shp["tail"], overlap),
                                     _end_sd(a - a_nc, b, Ln, R, shp["nose"], overlap)),
                          sd_box(a, b, a_tc, a_nc, -R, R))

    body = coverage_from_sd(body_sd(a, b) * k)
    # the pixel -> (a, b) Jacobian, for supersampling the sharp tips
    Ai = np.linalg.inv(cam.A[i])
    J = np.array([[Ai[:, 0] @ e, Ai[:, 1] @ e], [Ai[:, 0] @ n, Ai[:, 1] @ n]])
    for kind, tip in ((shp["nose"], a_nose), (shp["tail"], a_tail)):
        if kind == "ogive":
            _supersample_near(body, a, b, body_sd, (tip, 0.0), k, J)
    r, cos_t, sin_t = look.radius(a, a_tail, a_tc, a_nc, a_nose, Lt, Ln)
    nb = np.clip(b / np.maximum(r, 1e-4), -1.0, 1.0)
    diffuse, spec, refl_b = store_lighting(nb, cos_t, sin_t, look.light)
    map_x = ((a - a_tail) / cy * look.res).astype(np.float32)
    map_y = ((nb + 1.0) * 0.5 * (look.rows - 1)).astype(np.float32)
    alb = cv2.remap(look.albedo, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    colour = alb * diffuse[..., None].astype(np.float32) + spec[..., None].astype(np.float32)
    kr = float(look.light["reflection"])
    if kr > 0:
        w = (0.5 + 0.5 * np.tanh(3.0 * refl_b))[..., None].astype(np.float32)
        colour += kr * alb * (look.env_up * (1.0 - w) + look.env_down * w) * 2.0
    roi = frame[v0:v1, u0:u1]
    zero = np.zeros(body.shape, np.float32)
    fin_total = np.zeros(body.shape, np.float32)
    for verts, near, fshade in fins:
        if near:
            continue
        cov = coverage_from_sd(sd_convex(a, b, verts) * k).astype(np.float32)
        _over(roi, zero.copy(), cov, look.base * np.float32(fshade))
        fin_total = np.maximum(fin_total, cov)
    _over(roi, zero.copy(), body.astype(np.float32), colour.astype(np.float32))
    for verts, near, fshade in fins:
        if not near:
            continue
        cov = coverage_from_sd(sd_convex(a, b, verts) * k).astype(np.float32)
        _over(roi, zero.copy(), cov, look.base * np.float32(fshade))
        fin_total = np.maximum(fin_total, cov)
    if masks is not None:
        masks["body"][v0:v1, u0:u1] = body
        masks["fins"][v0:v1, u0:u1] = fin_total
    return u0, v0, u1 - u0, v1 - v0


def _supersample_near(cov, a, b, sd_fn, tip, k, J, radius_px: float = 1.6, ss: int = 8) -> None:
    """Replace the coverage of the pixels within ``radius_px`` of ``tip`` by its 8 x 8 supersampled value."""
    sel = np.hypot(a - tip[0], b - tip[1]) * k < radius_px
    if not sel.any():
        return
    off = (np.arange(ss) + 0.5) / ss - 0.5
    du, dv = (m.ravel() for m in np.meshgrid(off, off))
    da = J[0, 0] * du + J[0, 1] * dv
    db = J[1, 0] * du + J[1, 1] * dv
    A = a[sel][:, None] + da[None, :]
    B = b[sel][:, None] + db[None, :]
    cov[sel] = (sd_fn(A, B) < 0).mean(axis=1)
