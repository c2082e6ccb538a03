"""A small drawn scene for the frame-reader tests (and the drawer's own checks).

The scene: a sky with a vertical gradient and soft structure, the fuselage's
straight lower edge (the aircraft reference edge) at the camera roll, a roundel
of concentric rings on it, and a store (cylinder with elliptic nose and tail,
shaded across) below. Shapes are antialiased by supersampling (8x8 inside the
shapes' bounding boxes, a coverage ramp for the straight fuselage edge), then
blurred (Gaussian, px) and given white grain (fraction of full scale).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Scene:
    width: int = 640
    height: int = 480
    roll_deg: float = 0.0            # fuselage edge image angle (flying right)
    flying_left: bool = False
    fuselage_v: float = 150.3        # fuselage lower edge row at the image centre column
    roundel_uv: tuple[float, float] = (420.37, 95.61)
    roundel_r: float = 30.0
    tail_uv: tuple[float, float] = (210.42, 260.17)
    store_deg: float = 3.0           # store nose image angle from +u toward +v
    length: float = 240.0
    radius: float = 12.0
    tail_a: float = 26.0             # semi-axis of the elliptic tail along the axis
    nose_a: float = 45.0
    blur: float = 1.0
    grain: float = 0.02
    shading: float = 1.0             # 0: a flat silhouette, 1: limb-darkened metal
    seed: int = 0

    @property
    def aircraft_axis_deg(self) -> float:
        return (180.0 if self.flying_left else 0.0) + self.roll_deg

    @property
    def axis_deg(self) -> float:
        """Seed theta (nose-down positive) relative to the aircraft axis."""
        d = self.store_deg - self.aircraft_axis_deg
        d = (d + 180.0) % 360.0 - 180.0
        return -d if self.flying_left else d


def _supersample(mask_fn, u0, v0, u1, v1, ss=8):
    """Coverage of a shape (mask_fn(u, v) -> bool) on the pixels of [u0, u1) x [v0, v1)."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    uu = (np.arange(u0, u1)[:, None] + off[None, :]).ravel()
    vv = (np.arange(v0, v1)[:, None] + off[None, :]).ravel()
    U, V = np.meshgrid(uu, vv)
    m = mask_fn(U, V).astype(np.float32)
    return m.reshape(v1 - v0, ss, u1 - u0, ss).mean(axis=(1, 3))


def draw(sc: Scene) -> np.ndarray:
    """The scene as float grey in [0, 1] (before quantisation), shape (height, width)."""
    H, W = sc.height, sc.width
    rng = np.random.default_rng(sc.seed)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    sky = 0.78 - 0.18 * v / H + 0.04 * np.sin(u / 97.0 + 1.3) * np.cos(v / 71.0)
    img = sky.copy()
    # fuselage: everything above its straight lower edge
    t = np.radians(sc.roll_deg)
    dist = (v - sc.fuselage_v) * np.cos(t) - (u - W / 2.0) * np.sin(t)   # signed distance, + below
    cover = np.clip(0.5 - dist, 0.0, 1.0)
    fus = 0.42 + 0.03 * np.cos(u / 150.0)
    img = img * (1 - cover) + fus * cover
    # roundel rings (outer dark, white, inner mid)
    cu, cv_ = sc.roundel_uv
    R = sc.roundel_r
    box = (int(cu - R - 3), int(cv_ - R - 3), int(cu + R + 4), int(cv_ + R + 4))
    for frac, level in ((1.0, 0.12), (2 / 3, 0.92), (1 / 3, 0.38)):
        c = _supersample(lambda U, V, r=frac * R: (U - cu) ** 2 + (V - cv_) ** 2 <= r * r, *box)
        sl = (slice(box[1], box[3]), slice(box[0], box[2]))
        img[sl] = img[sl] * (1 - c) + level * c
    # store
    tu, tv = sc.tail_uv
    ph = np.radians(sc.store_deg)
    e = np.array([np.cos(ph), np.sin(ph)])
    nrm = np.array([-np.sin(ph), np.cos(ph)])
    L, b, at, an = sc.length, sc.radius, sc.tail_a, sc.nose_a

    def half_width(s):
        hw = np.where((s >= at) & (s <= L - an), b, 0.0)
        st = np.clip((at - s) / at, -1, 1)
        hw = np.where((s >= 0) & (s < at), b * np.sqrt(np.clip(1 - st**2, 0, 1)), hw)
        sn = np.clip((s - (L - an)) / an, -1, 1)
        return np.where((s > L - an) & (s <= L), b * np.sqrt(np.clip(1 - sn**2, 0, 1)), hw)

    def inside(U, V):
        s = (U - tu) * e[0] + (V - tv) * e[1]
        n = (U - tu) * nrm[0] + (V - tv) * nrm[1]
        return np.abs(n) <= half_width(s)

    corners = np.array([[tu, tv], [tu + L * e[0], tv + L * e[1]]])
    u0 = int(max(corners[:, 0].min() - b - 3, 0))
    u1 = int(min(corners[:, 0].max() + b + 4, W))
    v0 = int(max(corners[:, 1].min() - b - 3, 0))
    v1 = int(min(corners[:, 1].max() + b + 4, H))
    if u1 <= u0 or v1 <= v0:     # the store is outside the picture
        u0 = u1 = v0 = v1 = 0
    c = _supersample(inside, u0, v0, u1, v1) if u1 > u0 else np.zeros((0, 0))
    Vb, Ub = np.mgrid[v0:v1, u0:u1].astype(np.float64)
    n = ((Ub - tu) * nrm[0] + (Vb - tv) * nrm[1]) / b
    limb = sc.shading * np.sqrt(np.clip(1 - n**2, 0, 1)) + (1 - sc.shading)
    shade = 0.22 + 0.30 * limb * (0.7 - 0.3 * n)
    sl = (slice(v0, v1), slice(u0, u1))
    img[sl] = img[sl] * (1 - c) + shade * c
    if sc.flying_left:
        img = img  # geometry is given in image coordinates; only the labels change
    if sc.blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), sc.blur)
    img = img + rng.normal(0.0, sc.grain, img.shape) if sc.grain > 0 else img
    return np.clip(img, 0.0, 1.0)


def to_uint(img: np.ndarray, bits: int = 8) -> np.ndarray:
    m = (1 << bits) - 1
    return np.rint(img * m).astype(np.uint8 if bits == 8 else np.uint16)
