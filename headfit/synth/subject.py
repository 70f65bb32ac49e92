"""A synthetic subject: a head drawn from the morphable model, pushed out of its span,
with its skin, brows, lips, eyes, optional hair colour and lesion (model space, mm)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from headfit.core.geometry import vertex_normals
from headfit.models.model import MorphableModel
from headfit.synth.config import BALD_CONTRAST, SynthConfig
from headfit.synth.hair import Hair, make_hair


def noise_texture(rng: np.random.Generator, size: int, octaves: tuple[int, ...]) -> np.ndarray:
    """Periodic (tileable) multi-scale noise in [-1, 1], (size, size) float32.

    White noise filtered in the Fourier domain to a sum of bands, one per entry of
    `octaves` (features per period), each weighted 1/sqrt(cells). Periodic, so a
    texture lookup that wraps shows no seam."""
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size) * size
    r = np.hypot(f[:, None], f[None, :])
    W = np.fft.fft2(white)
    out = np.zeros((size, size), np.float32)
    for cells in octaves:
        band = np.real(np.fft.ifft2(W * np.exp(-0.5 * ((r - cells) / (0.35 * cells)) ** 2)))
        out += (band / (band.std() + 1e-12) / np.sqrt(cells)).astype(np.float32)
    return np.clip(out / (3 * out.std() + 1e-9), -1, 1)


def room_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wall and furniture texture: soft multi-scale noise plus hard-edged blobs.

    Real rooms are full of edges and corners (posters, shelves, sockets); smooth
    noise alone gives SIFT too few stable features for a 360-degree orbit."""
    soft = noise_texture(rng, size, (4, 16, 64, 256))
    blobs = np.tanh(8.0 * noise_texture(rng, size, (24, 96)))
    return np.clip(0.5 * soft + 0.6 * blobs, -1, 1).astype(np.float32)


@dataclass
class Material:
    """Colour = base * (1 + contrast * texture), texture looked up triplanar in mm."""

    base: np.ndarray  # (3,) RGB in [0, 1]
    texture: np.ndarray  # (T, T) in [-1, 1]
    mm_per_texel: float
    contrast: float
    stripes: float = 0.0  # amplitude of a stripe pattern along y (clothing, wood)
    stripe_period_mm: float = 40.0

    def colour(self, p: np.ndarray, n: np.ndarray) -> np.ndarray:
        T = self.texture.shape[0]
        w = np.abs(n) ** 4
        w /= w.sum(axis=1, keepdims=True) + 1e-9
        val = np.zeros(len(p), np.float32)
        for axis, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
            u = (p[:, a] / self.mm_per_texel).astype(np.int64) % T
            v = (p[:, b] / self.mm_per_texel).astype(np.int64) % T
            val += w[:, axis] * self.texture[v, u]
        c = 1 + self.contrast * val
        if self.stripes:
            c *= 1 + self.stripes * np.sign(np.sin(2 * np.pi * p[:, 1] / self.stripe_period_mm))
        return self.base[None, :] * c[:, None]


class MaterialTable:
    """Every non-head material packed into arrays indexed by geometry id, so one
    vectorised pass colours all pixels. Texture lookup on the dominant axis plane
    (room and furniture are axis-aligned; the torso barely shows the seams)."""

    def __init__(self, materials: dict[int, Material], size: int = 512):
        G = max(materials) + 1
        self.base = np.zeros((G, 3), np.float32)
        self.contrast = np.zeros(G, np.float32)
        self.scale = np.ones(G, np.float32)
        self.stripes = np.zeros(G, np.float32)
        self.period = np.ones(G, np.float32)
        self.tex = np.zeros((G, size, size), np.float32)
        for g, m in materials.items():
            self.base[g] = m.base
            self.contrast[g] = m.contrast
            t = m.texture
            if t.shape[0] != size:
                t = cv2.resize(t, (size, size), interpolation=cv2.INTER_LINEAR)
                self.scale[g] = m.mm_per_texel * m.texture.shape[0] / size
            else:
                self.scale[g] = m.mm_per_texel
            self.tex[g] = t
            self.stripes[g] = m.stripes
            self.period[g] = m.stripe_period_mm
        self.size = size

    def colour(self, gid: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
        ax = np.abs(n).argmax(axis=1)
        a = np.where(ax == 0, p[:, 1], p[:, 0])
        b = np.where(ax == 2, p[:, 1], p[:, 2])
        inv = 1.0 / self.scale[gid]
        mask = self.size - 1  # size is a power of two
        u = np.floor(a * inv).astype(np.int32) & mask
        v = np.floor(b * inv).astype(np.int32) & mask
        c = 1 + self.contrast[gid] * self.tex[gid, v, u]
        st = self.stripes[gid]
        s = np.flatnonzero(st)  # the sine only where a material has stripes
        if len(s):
            gs = gid[s]
            c[s] *= 1 + st[s] * np.sign(np.sin((2 * np.pi) * p[s, 1] / self.period[gs]))
        return self.base[gid] * c[:, None]


@dataclass
class Subject:
    model: MorphableModel
    alpha: np.ndarray  # (K,) mm
    vertices: np.ndarray  # (V, 3) world = model space, mm (deformation included)
    deformation: np.ndarray  # (V, 3) mm, out-of-span part
    skin: Material
    hair: Material | None
    feature_mask: (
        np.ndarray
    )  # (H, W) uint8 frontal-plane paint: 1 brow, 2 lip, 3 eye white, 4 iris, 5 lip line,
    # 6 nostril
    mask_origin: np.ndarray  # (2,) model x, y of mask pixel (0, 0), mm
    mask_mm_per_px: float
    face_front_z: float  # features are painted only where z exceeds this (mm)
    hair_mask: np.ndarray  # (V,) float weight of hair per vertex
    lesion_centre: np.ndarray | None = None  # (3,) model mm, on the head surface
    lesion_mm: float = 0.0  # radius
    scalp_skin: Material | None = None  # bald skin over the scalp (scalp "bald_skin")
    scalp_mask: np.ndarray | None = None  # (V,) float weight of that skin per vertex
    hair_layer: Hair | None = None  # hair with volume over the scalp


# A lesion darkens and reddens the skin (albedo factor per channel).
LESION_RGB = np.array([0.62, 0.42, 0.40], np.float32)


def lesion_site(model: MorphableModel, vertices: np.ndarray) -> np.ndarray:
    """The back of the crown: the scalp_top vertex nearest the direction 35 degrees
    above the horizontal, straight back from the head's centre, model mm. (Higher
    up, a phone orbit at head height sees the skin only at grazing angles.)"""
    top = np.nonzero(model.regions["scalp_top"])[0]
    centre = vertices[~model.regions["neck"]].mean(0)
    d = vertices[top] - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    e = np.radians(35.0)
    return vertices[top[np.argmax(d @ np.array([0.0, np.sin(e), -np.cos(e)]))]].copy()


def out_of_span(
    model: MorphableModel, vertices: np.ndarray, rng: np.random.Generator, rms_mm: float
) -> np.ndarray:
    """A smooth displacement along the normals (Gaussian bumps, sigma 35 mm) plus a
    mild left/right asymmetry, scaled to `rms_mm` over the head (neck excluded)."""
    if rms_mm <= 0:
        return np.zeros_like(vertices)
    n = vertex_normals(vertices, model.faces)
    head = ~model.regions["neck"]
    centres = vertices[rng.choice(np.nonzero(head)[0], size=14, replace=False)]
    d2 = ((vertices[:, None, :] - centres[None]) ** 2).sum(-1)
    bumps = (np.exp(-d2 / (2 * 35.0**2)) * rng.standard_normal(len(centres))).sum(1)
    asym = np.tanh(vertices[:, 0] / 25.0) * rng.choice([-1, 1]) * 0.6
    disp = (bumps + asym)[:, None] * n
    disp[model.regions["neck"]] *= 0.3  # the neck joins the torso; keep it calm
    scale = rms_mm / np.sqrt((np.linalg.norm(disp[head], axis=1) ** 2).mean())
    return disp * scale


def feature_mask(
    model: MorphableModel, lm: np.ndarray, mm_per_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Paint brows, lips, eyes and nostrils in the frontal (x, y) plane of model space."""
    lo = lm[:, :2].min(0) - 30
    hi = lm[:, :2].max(0) + 30
    size = np.ceil((hi - lo) / mm_per_px).astype(int)
    mask = np.zeros((size[1], size[0]), np.uint8)

    def px(points: np.ndarray) -> np.ndarray:
        q = (points[:, :2] - lo) / mm_per_px
        return np.round(q * 16).astype(np.int32)  # cv2 shift=4 sub-pixel

    for brow in (lm[17:22], lm[22:27]):
        # a brow is a band hanging from dlib's brow points: iBUG marks its upper edge
        top = brow + [0, 1.25, 0]
        bottom = brow - [0, 3.25, 0]
        poly = np.vstack([top, bottom[::-1]])
        cv2.fillPoly(mask, [px(poly)], 1, lineType=cv2.LINE_AA, shift=4)
    cv2.fillPoly(mask, [px(lm[48:60])], 2, lineType=cv2.LINE_8, shift=4)
    # The nostrils: dark, just above the nose's base (points 31-35). Without them the
    # HOG detector lost the face in views from more than about 12 degrees above it.
    for a in (31, 35):
        c = 0.6 * lm[a] + 0.4 * lm[33] + [0, 1.2, 0]
        axes = (
            int(0.35 * np.linalg.norm(lm[a, :2] - lm[33, :2]) / mm_per_px * 16),
            int(1.3 / mm_per_px * 16),
        )
        centre = tuple(int(x) for x in px(c[None])[0])
        cv2.ellipse(mask, centre, axes, 0, 0, 360, 6, -1, lineType=cv2.LINE_8, shift=4)
    # the dark line where the lips meet (the inner contour of a closed mouth)
    line_px = max(1, int(round(1.2 / mm_per_px)))
    cv2.polylines(mask, [px(lm[60:68])], True, 5, line_px, lineType=cv2.LINE_8, shift=4)
    for eye in (lm[36:42], lm[42:48]):
        white = np.zeros_like(mask)
        cv2.fillPoly(white, [px(eye)], 1, lineType=cv2.LINE_8, shift=4)
        mask[white > 0] = 3
        # The iris spans the opening and the lids cover its top and bottom, as in a
        # real eye; a small iris inside a wide white reads as a narrower eye.
        c = eye.mean(0)
        opening = 0.5 * (np.linalg.norm(eye[1] - eye[5]) + np.linalg.norm(eye[2] - eye[4]))
        r = max(np.linalg.norm(eye[0] - eye[3]) * 0.18, 0.6 * opening)
        iris = np.zeros_like(mask)
        cv2.circle(
            iris,
            tuple(int(x) for x in px(c[None])[0]),
            int(r / mm_per_px * 16),
            1,
            -1,
            lineType=cv2.LINE_8,
            shift=4,
        )
        mask[(iris > 0) & (white > 0)] = 4
        # the lash line along the upper lid
        cv2.polylines(mask, [px(eye[:4])], False, 4, line_px, lineType=cv2.LINE_8, shift=4)
    return mask, lo


def scalp_weight(model: MorphableModel, vertices: np.ndarray) -> np.ndarray:
    """(V,) weight of the scalp above the ears, where hair grows: 0 below 10 mm
    above the top of the ears (landmarks 0 and 16), 1 from 15 mm higher, 0 on the
    face."""
    ear_top = model.landmarks(vertices)[[0, 16], 1].max() + 10
    return np.clip((vertices[:, 1] - ear_top) / 15.0, 0, 1) * (~model.regions["face"])


def make_subject(cfg: SynthConfig, model: MorphableModel) -> Subject:
    rng = np.random.default_rng([cfg.seed, 7919])
    alpha = model.sample_alpha(int(rng.integers(2**31)), sd=cfg.shape_sd)
    base = model.shape(alpha)
    deformation = out_of_span(model, base, rng, cfg.out_of_span_mm)
    vertices = base + deformation
    lm = model.landmarks(vertices)
    tones = np.array(
        [
            [0.93, 0.76, 0.65],
            [0.82, 0.62, 0.48],
            [0.62, 0.44, 0.33],
            [0.45, 0.31, 0.23],
            [0.96, 0.82, 0.72],
        ]
    )
    tone = tones[rng.integers(len(tones))] * rng.uniform(0.95, 1.05, 3)
    # fine, even texture (pores, freckles): features for SfM on the head itself,
    # without the large blotches that would hide the face from a detector
    skin = Material(
        np.clip(tone, 0, 1),
        noise_texture(rng, 1024, (48, 160, 400)),
        mm_per_texel=0.35,
        contrast=0.12,
    )
    hair_w = np.zeros(model.n_vertices)  # no hair painted on the skin: it has volume
    hair = None
    layer = None
    if cfg.hair != "bald":
        # its own generator: the skin of a subject of the same seed stays bit-identical
        layer = make_hair(
            model,
            vertices,
            cfg.hair,
            cfg.hair_colour,
            np.random.default_rng([cfg.seed, 7933]),
            recede_mm=cfg.hair_recede_mm,
        )
    scalp_skin, scalp_w = None, None
    if cfg.scalp == "bald_skin":
        # its own generator: a textured subject of the same seed stays bit-identical
        srng = np.random.default_rng([cfg.seed, 7927])
        scalp_w = scalp_weight(model, vertices)
        scalp_skin = Material(
            np.clip(tone * srng.uniform(1.0, 1.06, 3), 0, 1),  # less sun than the face
            noise_texture(srng, 1024, (24, 400)),  # 15 mm mottling, 0.9 mm follicles
            mm_per_texel=0.35,
            contrast=BALD_CONTRAST,
        )
    mm_per_px = 0.25
    mask, origin = feature_mask(model, lm, mm_per_px)
    face_front_z = float(lm[[0, 16], 2].mean())
    return Subject(
        model,
        alpha,
        vertices,
        deformation,
        skin,
        hair,
        mask,
        origin,
        mm_per_px,
        face_front_z,
        hair_w,
        lesion_site(model, vertices) if cfg.lesion_mm > 0 else None,
        cfg.lesion_mm,
        scalp_skin,
        scalp_w,
        layer,
    )


def skin_colour(
    subject: Subject,
    p_model: np.ndarray,
    n: np.ndarray,
    hair_w: np.ndarray,
    scalp_w: np.ndarray | None = None,
) -> np.ndarray:
    """Albedo (N, 3) of head points (model space, mm); `scalp_w` (N,): the weight
    of the bald scalp skin, where the subject has one."""
    col = subject.skin.colour(p_model, n)
    if subject.scalp_skin is not None and scalp_w is not None:
        sel = scalp_w > 0
        sc = subject.scalp_skin.colour(p_model[sel], n[sel])
        col[sel] = col[sel] * (1 - scalp_w[sel, None]) + sc * scalp_w[sel, None]
    ij = ((p_model[:, :2] - subject.mask_origin) / subject.mask_mm_per_px).astype(np.int64)
    h, w = subject.feature_mask.shape
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    inside &= p_model[:, 2] > subject.face_front_z
    feat = np.zeros(len(p_model), np.uint8)
    feat[inside] = subject.feature_mask[ij[inside, 1], ij[inside, 0]]
    # (colour, opacity over the skin): soft, like real brows and lips
    paint = {
        1: ([0.20, 0.14, 0.10], 0.55),
        2: ([0.62, 0.30, 0.30], 0.45),
        3: ([0.80, 0.76, 0.72], 0.7),  # the white of the eye
        4: ([0.15, 0.11, 0.09], 0.6),
        5: ([0.25, 0.10, 0.10], 0.6),
        6: ([0.12, 0.07, 0.06], 0.7),  # nostrils
    }
    for k, (rgb, a) in paint.items():
        sel = feat == k
        col[sel] = (1 - a) * col[sel] + a * np.array(rgb, np.float32)
    if subject.lesion_centre is not None:
        d = np.linalg.norm(p_model - subject.lesion_centre, axis=1)
        w = np.clip((subject.lesion_mm - d) / 1.5 + 0.5, 0, 1)  # 1.5 mm soft edge
        sel = w > 0
        col[sel] *= 1 - w[sel, None] * (1 - LESION_RGB)
    return col
