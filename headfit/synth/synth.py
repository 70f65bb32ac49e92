"""`headfit synth`: a ground-truth video of a still head filmed by a moving camera.

A subject is a head drawn from a morphable model (default: the open model) by seed,
optionally pushed out of the model's span by a smooth random displacement and a mild
asymmetry; a neck, shoulders and upper torso are attached; the scene is a textured
room with a few objects. A handheld-looking orbit (full or partial azimuth,
elevation varying, distance 0.4-0.7 m, small roll and jitter) films it with
phone-like intrinsics. Frames are ray cast with Open3D (edge pixels supersampled),
shaded Lambert plus ambient under a key light, and encoded to H.264 MP4.

World frame = model space of the subject (mm, y up, +z out of the face), so the
true mesh, cameras and landmarks are all in mm. Cameras follow COLMAP's convention
(`cam_from_world`, x right, y down, z forward; pixel centres at +0.5).

Output folder:

- `video.mp4`
- `truth/mesh.ply`: the true head surface (world, mm), the model's topology
- `truth/truth.json`: subject (alpha, deformation), intrinsics, every frame's
  `cam_from_world`, 68 landmarks in 2D with visibility, head measures and ratios
- `truth/annotations.json`: the anthropometric annotation a clinician would make
  (see `headfit.annotations`), filled in from the truth
- `truth/lidar.db3` (with `lidar=True`): a RealSense depth + colour recording
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.errors import ConfigError
from headfit.core.log import get_logger
from headfit.core.render import Camera, Scene, look_at
from headfit.models.model import MorphableModel, load_model

log = get_logger()
SCHEMA_VERSION = 1
FILL = 0.35  # share of the directional light that comes from the camera side
SCALPS = ("textured", "bald_skin")
# Bald skin above the ears: low contrast at a fine scale (follicles, faint mottling)
# and a sheen (sebum): a Blinn-Phong highlight of this strength and exponent.
BALD_CONTRAST = 0.035
SHEEN = (0.12, 24.0)


@dataclass(frozen=True)
class SynthConfig:
    seed: int = 1  # the subject (shape, deformation, appearance)
    session: int = 1  # the capture (trajectory, lighting, exposure)
    model: str = "open"
    n_frames: int = 250
    width: int = 1920
    height: int = 1080
    fps: float = 30.0
    hfov_deg: float = 65.0  # phone main camera in landscape
    azimuth_span_deg: float = 360.0
    elevation_mean_deg: float = 4.0
    elevation_amp_deg: float = 12.0  # elevation varies within mean +- amp (25 degrees)
    distance_mm: tuple[float, float] = (400.0, 700.0)
    out_of_span_mm: float = 3.0  # RMS of the smooth displacement (0: in the model span)
    hair: str = "bald"  # or "short"
    # "textured": the face's fine skin texture all over; "bald_skin": the scalp above
    # the ears has low contrast (a sixth of the face's) and a sheen (docs/limits.md)
    scalp: str = "textured"
    shape_sd: float = 1.0
    motion_blur: bool = False
    noise_sd: float = 0.0  # sensor noise, in 8-bit levels
    exposure_drift: float = 0.0  # peak relative change of exposure over the video
    crf: int = 18
    workers: int = 2  # rendering processes
    lidar: bool = False  # also write truth/lidar.db3, a RealSense-style recording
    lidar_frames: int = 30
    lesion_mm: float = 0.0  # radius of a painted lesion at the back of the crown (0: none)
    # the share of the frames spent on a pass over the top of the head after the
    # orbit (docs/capturing.md): the camera rises to `top_elevation_deg` and circles
    # the head looking down at it (0: the eye-level orbit alone)
    top_pass: float = 0.0
    top_elevation_deg: float = 60.0

    def __post_init__(self) -> None:
        if self.n_frames < 2 or self.width < 64 or self.height < 64:
            raise ConfigError("synth: need at least 2 frames of at least 64x64 pixels")
        if self.hair not in ("bald", "short"):
            raise ConfigError(f"synth: hair must be 'bald' or 'short', got {self.hair!r}")
        if self.scalp not in SCALPS:
            raise ConfigError(f"synth: scalp must be one of {SCALPS}, got {self.scalp!r}")
        if self.scalp == "bald_skin" and self.hair != "bald":
            raise ConfigError("synth: scalp 'bald_skin' needs hair 'bald'")
        if not 0 < self.azimuth_span_deg <= 360:
            raise ConfigError("synth: azimuth_span_deg must be in (0, 360]")
        if not 0 <= self.lesion_mm <= 40:
            raise ConfigError(f"synth: lesion_mm must be in [0, 40], got {self.lesion_mm}")
        if not 0 <= self.top_pass <= 0.5:
            raise ConfigError(f"synth: top_pass must be in [0, 0.5], got {self.top_pass}")
        if not 30 <= self.top_elevation_deg <= 80:
            raise ConfigError(
                f"synth: top_elevation_deg must be in [30, 80], got {self.top_elevation_deg}"
            )


# -- textures ---------------------------------------------------------------------------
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


# -- subject ----------------------------------------------------------------------------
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


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)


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


def _feature_mask(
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
    hair_w = np.zeros(model.n_vertices)
    hair = None
    if cfg.hair == "short":
        hair_w = scalp_weight(model, vertices)
        hair = Material(
            np.array([0.18, 0.13, 0.10]) * rng.uniform(0.7, 1.3),
            noise_texture(rng, 1024, (64, 256, 512)),
            mm_per_texel=0.25,  # period 256 mm: no repeat on the head
            contrast=0.6,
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
    mask, origin = _feature_mask(model, lm, mm_per_px)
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
    if subject.hair is not None:
        sel = hair_w > 0
        hc = subject.hair.colour(p_model[sel], n[sel])
        col[sel] = col[sel] * (1 - hair_w[sel, None]) + hc * hair_w[sel, None]
    return col


# -- torso and room ---------------------------------------------------------------------
def loft(rings: list[np.ndarray], cap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A tube through rings of n points each (same angular order), capped below."""
    n = len(rings[0])
    v = np.vstack(rings)
    faces = []
    for r in range(len(rings) - 1):
        i0, i1 = r * n, (r + 1) * n
        for k in range(n):
            a, b = i0 + k, i0 + (k + 1) % n
            c, d = i1 + k, i1 + (k + 1) % n
            faces += [[a, c, b], [b, c, d]]
    if cap:
        centre = len(v)
        v = np.vstack([v, rings[-1].mean(axis=0, keepdims=True)])
        i0 = (len(rings) - 1) * n
        faces += [[i0 + k, centre, i0 + (k + 1) % n] for k in range(n)]
    return v, np.array(faces)


def _ellipse(y: float, a: float, b: float, cx: float, cz: float, th: np.ndarray) -> np.ndarray:
    return np.c_[cx + a * np.sin(th), np.full(len(th), y), cz + b * np.cos(th)]


def torso_mesh(subject: Subject) -> tuple[np.ndarray, np.ndarray, float]:
    """Neck, shoulders and upper torso below the head's neck cut (world mm). The tube
    starts on the cut itself, shrunk a little and just below it, so it never pokes
    through the head's own surface."""
    from headfit.models.build_open import boundary_loops

    v = subject.vertices
    loop = v[max(boundary_loops(subject.model.faces), key=len)]  # the neck cut
    cx, cz = loop[:, 0].mean(), loop[:, 2].mean()
    n = 64
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ang = np.arctan2(loop[:, 0] - cx, loop[:, 2] - cz) % (2 * np.pi)
    order = np.argsort(ang)
    ang, pts = ang[order], loop[order]
    ring = np.stack([np.interp(th, ang, pts[:, k], period=2 * np.pi) for k in range(3)], axis=1)
    centre = np.array([cx, 0.0, cz])

    def shrink(r: np.ndarray, s: float) -> np.ndarray:
        return centre + (r - centre) * [s, 1, s]

    y_cut = float(ring[:, 1].min())
    a = 0.5 * np.ptp(ring[:, 0])
    b = 0.5 * np.ptp(ring[:, 2])
    rings = [shrink(ring - [0, 2, 0], 0.9), shrink(ring - [0, 8, 0], 0.97)]
    for dy, sa, sb, dz in ((40, 1.02, 1.0, 0), (75, 1.6, 1.2, -5)):
        rings.append(_ellipse(y_cut - dy, a * sa, b * sb, cx, cz + dz, th))
    for dy, ea, eb, dz in (
        (95, 150, 100, -10),
        (125, 190, 110, -12),
        (190, 195, 115, -12),
        (440, 180, 110, -10),
    ):
        rings.append(_ellipse(y_cut - dy, ea, eb, cx, cz + dz, th))
    tv, tf = loft(rings)
    return tv, tf, y_cut - 70.0  # collar line


def box_mesh(centre, size) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    b = trimesh.creation.box(extents=size)
    return np.asarray(b.vertices) + np.asarray(centre), np.asarray(b.faces)


@dataclass
class World:
    scene: Scene
    materials: dict[int, Material]
    head_id: int
    torso_id: int
    shoulder_y: float


def build_world(subject: Subject, rng: np.random.Generator) -> World:
    scene = Scene()
    materials: dict[int, Material] = {}
    head_id = scene.add(subject.vertices, subject.model.faces)
    tv, tf, shoulder_y = torso_mesh(subject)
    torso_id = scene.add(tv, tf)
    materials[torso_id] = Material(
        rng.uniform(0.15, 0.7, 3),
        noise_texture(rng, 512, (8, 64, 256)),
        mm_per_texel=2.5,  # period 1.28 m, more than the torso's girth
        contrast=0.35,
        stripes=0.25,
        stripe_period_mm=float(rng.uniform(20, 60)),
    )
    # Room: floor, ceiling and four walls (inward normals do not matter for ray casting).
    floor_y, ceil_y, half = -1250.0, 1350.0, 2200.0
    room = [
        ((0, floor_y - 5, 0), (2 * half, 10, 2 * half)),
        ((0, ceil_y + 5, 0), (2 * half, 10, 2 * half)),
    ]
    for sx, sz in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        room.append(
            (
                (sx * (half + 5), (floor_y + ceil_y) / 2, sz * (half + 5)),
                (10 if sx else 2 * half, ceil_y - floor_y, 10 if sz else 2 * half),
            )
        )
    for centre, size in room:
        gid = scene.add(*box_mesh(centre, size))
        materials[gid] = Material(
            rng.uniform(0.35, 0.85, 3),
            room_texture(rng, 1024),
            # Period 4.6 m, more than a wall: a texture that repeats within a wall
            # makes SfM place cameras one period off (duplicate structure).
            mm_per_texel=4.5,
            contrast=0.45,
            stripes=float(rng.uniform(0, 0.2)),
            stripe_period_mm=float(rng.uniform(100, 400)),
        )
    # Furniture-like boxes around the subject, out of the orbit (radius >= 0.9 m).
    for _ in range(7):
        ang = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(1000, 1900)
        size = rng.uniform([250, 300, 250], [700, 1600, 700])
        centre = (r * np.sin(ang), floor_y + size[1] / 2, r * np.cos(ang))
        gid = scene.add(*box_mesh(centre, size))
        materials[gid] = Material(
            rng.uniform(0.1, 0.9, 3),
            room_texture(rng, 512),
            mm_per_texel=3.6,  # period 1.84 m, more than the tallest box
            contrast=0.5,
        )
    return World(scene, materials, head_id, torso_id, shoulder_y)


# -- camera path ------------------------------------------------------------------------
def smooth_noise(rng: np.random.Generator, n: int, knots: int) -> np.ndarray:
    """Smooth zero-mean unit-ish noise over n samples (cubic through random knots)."""
    from scipy.interpolate import CubicSpline

    x = np.linspace(0, 1, knots)
    return CubicSpline(x, rng.standard_normal(knots))(np.linspace(0, 1, n))


def trajectory(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray) -> list[Camera]:
    """A handheld-looking orbit around `centre` (world mm), then (`top_pass`) a pass
    over the top of the head."""
    n_top = int(round(cfg.top_pass * cfg.n_frames))
    cams = _orbit(cfg, centre, K, cfg.n_frames - n_top)
    if n_top:
        cams += _top_pass(cfg, centre, K, n_top, cams[-1])
    return cams


def _top_pass(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray, n: int, last: Camera):
    """The camera rises from where the orbit ended to `top_elevation_deg` over the
    first 40% of the pass, circling on, and goes once round the head in all, looking
    down at the top of the head; hand-held jitter as in the orbit."""
    rng = np.random.default_rng([cfg.seed, cfg.session, 7919])
    eye0 = -last.R.T @ last.t - centre
    az0 = np.arctan2(eye0[0], eye0[2])
    el0 = np.arcsin(eye0[1] / np.linalg.norm(eye0))
    t = np.linspace(0, 1, n + 1)[1:]
    rise = np.clip(t / 0.4, 0, 1)
    rise = rise * rise * (3 - 2 * rise)  # smoothstep
    el = el0 + (np.radians(cfg.top_elevation_deg) - el0) * rise
    az = az0 + 2 * np.pi * t + 0.02 * smooth_noise(rng, n, 7)
    dist = np.linalg.norm(eye0) + 20.0 * smooth_noise(rng, n, 5)
    # aim between the centre and the crown, wandering by about 8 mm
    aim = (
        centre
        + np.array([0.0, 60.0, 0.0])
        + 8.0 * np.c_[smooth_noise(rng, n, 9), np.zeros(n), smooth_noise(rng, n, 9)]
    )
    cams = []
    for i in range(n):
        eye = centre + dist[i] * np.array(
            [np.sin(az[i]) * np.cos(el[i]), np.sin(el[i]), np.cos(az[i]) * np.cos(el[i])]
        )
        R, _ = look_at(eye, aim[i])
        cams.append(Camera(K, R, -R @ eye, cfg.width, cfg.height))
    return cams


def _orbit(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray, n: int) -> list[Camera]:
    rng = np.random.default_rng([cfg.seed, cfg.session, 104729])
    t = np.linspace(0, 1, n)
    start = rng.uniform(-20, 20)
    # a partial orbit is centred on the face; a full one starts near it
    centre_t = 0.5 if cfg.azimuth_span_deg < 360 else 0.0
    az = np.radians(start + cfg.azimuth_span_deg * (t - centre_t + 0.015 * smooth_noise(rng, n, 9)))
    el = np.radians(
        cfg.elevation_mean_deg
        + cfg.elevation_amp_deg
        * np.clip(
            0.8 * np.sin(2 * np.pi * (1.5 * t + rng.uniform())) + 0.2 * smooth_noise(rng, n, 7),
            -1,
            1,
        )
    )
    lo, hi = cfg.distance_mm
    dist = (lo + hi) / 2 + (hi - lo) / 2 * np.clip(
        0.7 * np.sin(2 * np.pi * (t + rng.uniform())) + 0.3 * smooth_noise(rng, n, 6), -1, 1
    )
    roll = np.radians(3.0 * smooth_noise(rng, n, 11))
    aim = (
        centre
        + np.c_[smooth_noise(rng, n, 13), smooth_noise(rng, n, 13), smooth_noise(rng, n, 13)] * 12.0
    )
    cams = []
    for i in range(n):
        eye = centre + dist[i] * np.array(
            [np.sin(az[i]) * np.cos(el[i]), np.sin(el[i]), np.cos(az[i]) * np.cos(el[i])]
        )
        R, _ = look_at(eye, aim[i])
        c, s = np.cos(roll[i]), np.sin(roll[i])
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
        cams.append(Camera(K, R, -R @ eye, cfg.width, cfg.height))
    return cams


# -- rendering --------------------------------------------------------------------------
class Renderer:
    def __init__(
        self,
        world: World,
        subject: Subject,
        width: int,
        height: int,
        K: np.ndarray,
        light_dir: np.ndarray,
        ambient: float,
    ):
        self.world, self.subject = world, subject
        self.w, self.h, self.K = width, height, K
        u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
        d = pix @ np.linalg.inv(K).T
        self.d_cam = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        self.light = light_dir / np.linalg.norm(light_dir)
        self.ambient = ambient
        faces = subject.model.faces
        self.head_faces = faces
        self.hair_w = subject.hair_mask
        self.scalp_w = subject.scalp_mask
        # smooth shading on the head: interpolated vertex normals
        self.head_vn = vertex_normals(subject.vertices, faces).astype(np.float32)
        # the torso is skin above the shoulders, clothing below
        self.shoulder_y = float(world.shoulder_y)
        self.table = MaterialTable(world.materials)

    def shade(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, dict]:
        """Colour (N, 3) float in [0, 1] of rays from `origin` (world mm) along `dirs`."""
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        hit = self.world.scene.cast(rays)
        ok = hit["hit"]
        t = np.where(ok, hit["t_hit"], np.float32(0))
        p = dirs * t[:, None]
        p += origin.astype(np.float32)
        n = hit["primitive_normals"]
        n[np.einsum("ij,ij->i", n, dirs) > 0] *= -1  # face the viewer
        gid = np.where(ok, hit["geometry_ids"].astype(np.int64), -1)
        col = np.zeros((len(dirs), 3), np.float32)
        head = np.nonzero(gid == self.world.head_id)[0]
        if len(head):
            f = self.head_faces[hit["primitive_ids"][head].astype(np.int64)]
            uv = hit["primitive_uvs"][head]
            bary = np.c_[1 - uv.sum(1), uv].astype(np.float32)
            vn = np.einsum("ik,ikc->ic", bary, self.head_vn[f])
            vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-9
            vn[np.einsum("ij,ij->i", vn, dirs[head]) > 0] *= -1
            n[head] = vn
            # world = model space for the subject, so p is already model space
            hw = np.einsum("ik,ik->i", bary, self.hair_w[f])
            sw = None
            if self.scalp_w is not None:
                sw = np.einsum("ik,ik->i", bary, self.scalp_w[f])
                sheen = self._sheen(vn, dirs[head]) * sw
            col[head] = skin_colour(self.subject, p[head], vn, hw, sw)
        other = np.nonzero(ok & (gid != self.world.head_id))[0]
        if len(other):
            col[other] = self.table.colour(gid[other], p[other], n[other])
        neck = np.nonzero((gid == self.world.torso_id) & (p[:, 1] > self.shoulder_y))[0]
        if len(neck):
            col[neck] = self.subject.skin.colour(p[neck], n[neck])
        light = n @ (-self.light).astype(np.float32)
        np.clip(light, 0, None, out=light)
        light *= (1 - self.ambient) * (1 - FILL)
        # a fill light at the camera (phones are used indoors, lit from everywhere)
        fill = -np.einsum("ij,ij->i", n, dirs)
        np.clip(fill, 0, None, out=fill)
        light += (1 - self.ambient) * FILL * fill + self.ambient
        light[~ok] = 0
        col *= light[:, None]
        if len(head) and self.scalp_w is not None:
            col[head] += sheen[:, None]  # the highlight is the light's colour, not the skin's
        return col, {"gid": gid, "t": t}

    def _sheen(self, n: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Blinn-Phong highlight (N,) of the key light on unit normals `n` seen along
        unit `dirs`: a view-dependent shine, as on oily bald skin."""
        k, exponent = SHEEN
        half = -self.light.astype(np.float32)[None, :] - dirs
        half /= np.linalg.norm(half, axis=1, keepdims=True) + 1e-9
        c = np.clip(np.einsum("ij,ij->i", n, half), 0, None)
        lit = (n @ (-self.light).astype(np.float32)) > 0
        return np.where(lit, k * (1 - self.ambient) * c**exponent, 0).astype(np.float32)

    def _shade_chunked(self, origin: np.ndarray, d: np.ndarray, chunk: int = 1 << 17):
        """`shade` over blocks of rays: smaller temporaries stay in cache (faster when
        several render processes share the memory bus)."""
        cols, gids, ts = [], [], []
        for a in range(0, len(d), chunk):
            c, inf = self.shade(origin, d[a : a + chunk])
            cols.append(c)
            gids.append(inf["gid"])
            ts.append(inf["t"])
        return np.concatenate(cols), {"gid": np.concatenate(gids), "t": np.concatenate(ts)}

    def render(self, cam: Camera, exposure: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) and the head mask (H, W) bool of one frame."""
        d = self.d_cam @ cam.R.astype(np.float32)  # unit vectors stay unit
        origin = cam.centre
        col, info = self._shade_chunked(origin, d)
        gid = info["gid"].reshape(self.h, self.w)
        depth = info["t"].reshape(self.h, self.w)
        # Anti-aliasing where the first hit changes object or depth jumps: average
        # four more rays inside those pixels.
        edge = np.zeros_like(gid, dtype=bool)
        edge[:, :-1] |= gid[:, :-1] != gid[:, 1:]
        edge[:-1, :] |= gid[:-1, :] != gid[1:, :]
        rel = np.abs(np.diff(depth, axis=1)) > 0.03 * depth[:, 1:]
        edge[:, 1:] |= rel
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
        idx = np.nonzero(edge.ravel())[0]
        head = (gid == self.world.head_id).astype(np.float32).ravel()
        col_flat = col
        if len(idx):
            acc = col_flat[idx].copy()
            hacc = head[idx].copy()
            Kinv = np.linalg.inv(self.K)
            py, px = np.divmod(idx, self.w)
            for du, dv in ((0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)):
                pix = np.c_[px + du, py + dv, np.ones(len(idx))]
                ds = ((pix @ Kinv.T) @ cam.R).astype(np.float32)
                ds /= np.linalg.norm(ds, axis=1, keepdims=True)
                c, inf = self.shade(origin, ds)
                acc += c
                hacc += inf["gid"] == self.world.head_id
            col_flat[idx] = acc / 5
            head[idx] = hacc / 5
        img = np.clip(col_flat.reshape(self.h, self.w, 3) * exposure * 255.0 + 0.5, 0, 255)
        return img.astype(np.uint8), head.reshape(self.h, self.w) >= 0.5


# -- ground truth -----------------------------------------------------------------------
def landmark_truth(subject: Subject, cams: list[Camera], scene: Scene) -> list[dict[str, Any]]:
    lm = subject.model.landmarks(subject.vertices)
    out = []
    for cam in cams:
        uv, z = cam.project(lm)
        inside = (
            (z > 0)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < cam.width)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < cam.height)
        )
        vis = inside & scene.visible(lm, cam, tol=1.5)
        out.append({"points": np.round(uv, 3).tolist(), "visible": vis.tolist()})
    return out


def head_angles(cams: list[Camera], subject: Subject) -> tuple[np.ndarray, np.ndarray]:
    """Yaw (azimuth) and elevation in degrees of each camera around the head, in
    model space (yaw 0: in front of the face, positive towards the subject's left)."""
    c = np.array([cam.centre for cam in cams])
    centre = subject.vertices[~subject.model.regions["neck"]].mean(0)
    d = c - centre
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 2]))
    el = np.degrees(np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])))
    return yaw, el


def _encode(frames_iter, path: Path, cfg: SynthConfig) -> None:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path),
        (cfg.width, cfg.height),
        fps=cfg.fps,
        codec="libx264",
        quality=None,
        macro_block_size=1,
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        output_params=["-crf", str(cfg.crf), "-preset", "ultrafast", "-threads", "2"],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames_iter:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def _stage(cfg: SynthConfig):
    """The subject, its room, the renderer and the camera path of a capture (world =
    model space, mm), and the session's generator where the exposure is drawn next."""
    model = load_model(cfg.model)
    subject = make_subject(cfg, model)
    world = build_world(subject, np.random.default_rng([cfg.seed, 31337]))
    srng = np.random.default_rng([cfg.seed, cfg.session, 15485863])
    f = 0.5 * cfg.width / np.tan(np.radians(cfg.hfov_deg) / 2)
    K = np.array([[f, 0, cfg.width / 2], [0, f, cfg.height / 2], [0, 0, 1.0]])
    centre = subject.vertices[~model.regions["neck"]].mean(0)
    cams = trajectory(cfg, centre, K)
    # Key light from above-front-left or -right, per session.
    az = srng.uniform(-70, 70)
    el = srng.uniform(25, 55)
    light_from = np.array(
        [
            np.sin(np.radians(az)) * np.cos(np.radians(el)),
            np.sin(np.radians(el)),
            np.cos(np.radians(az)) * np.cos(np.radians(el)),
        ]
    )
    renderer = Renderer(
        world,
        subject,
        cfg.width,
        cfg.height,
        K,
        -light_from,
        ambient=float(srng.uniform(0.35, 0.5)),
    )
    return model, subject, world, renderer, cams, centre, srng


def region_contrast(cfg: SynthConfig, sigma_mm: float = 2.0) -> dict[str, float]:
    """Fine-scale contrast (`local_contrast`, blur of `sigma_mm` on the surface) of the
    face's skin and of the scalp above the ears, each seen square-on from 550 mm in
    the capture's light: a front view for the face (its painted features left out),
    a view from 60 degrees above the back for the scalp."""
    from headfit.core.images import local_contrast

    model, subject, world, renderer, cams, centre, _ = _stage(cfg)
    K = renderer.K
    region = scalp_weight(model, subject.vertices)
    out: dict[str, float] = {}
    for name, (az, el) in {"face": (0.0, 5.0), "scalp": (180.0, 60.0)}.items():
        a, e = np.radians(az), np.radians(el)
        eye = centre + 550.0 * np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
        R, t = look_at(eye, centre)
        cam = Camera(K, R, t, cfg.width, cfg.height)
        img, head = renderer.render(cam)
        d = renderer.d_cam @ R.astype(np.float32)
        rays = np.concatenate([np.broadcast_to(eye.astype(np.float32), d.shape), d], 1)
        hit = world.scene.cast(rays)
        on = hit["hit"] & (hit["geometry_ids"] == world.head_id) & head.ravel()
        f = model.faces[hit["primitive_ids"][on].astype(np.int64)]
        uv = hit["primitive_uvs"][on]
        w = np.einsum("ik,ik->i", np.c_[1 - uv.sum(1), uv], region[f])
        p = eye + d[on] * hit["t_hit"][on, None]
        square = np.abs(np.einsum("ij,ij->i", hit["primitive_normals"][on], d[on])) > 0.7
        if name == "face":
            ij = ((p[:, :2] - subject.mask_origin) / subject.mask_mm_per_px).astype(np.int64)
            hgt, wid = subject.feature_mask.shape
            ij[:, 0] = np.clip(ij[:, 0], 0, wid - 1)
            ij[:, 1] = np.clip(ij[:, 1], 0, hgt - 1)
            plain = subject.feature_mask[ij[:, 1], ij[:, 0]] == 0
            sel = (w == 0) & model.regions["face"][f].all(1) & plain & square
        else:
            sel = (w > 0.99) & square
        mask = np.zeros(cfg.height * cfg.width, bool)
        mask[np.flatnonzero(on)[sel]] = True
        depth = float(np.median(hit["t_hit"][on][sel])) if sel.any() else 550.0
        sigma_px = sigma_mm * float(K[0, 0]) / depth
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        out[name] = round(local_contrast(gray, mask.reshape(cfg.height, cfg.width), sigma_px), 4)
    return out


def run(cfg: SynthConfig, out_dir: Path | str) -> Path:
    """Render the video and write the ground truth into `out_dir` (all or nothing)."""
    from headfit.core.meshio import write_ply
    from headfit.models.annotations import annotation_from_truth
    from headfit.models.measures import head_measures

    global _FRAME_JOB
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model, subject, world, renderer, cams, centre, srng = _stage(cfg)
    K = renderer.K
    exposure = 1.0 + cfg.exposure_drift * np.sin(
        np.linspace(0, np.pi, cfg.n_frames) + srng.uniform(0, np.pi)
    )
    gain = float(srng.uniform(0.95, 1.1))

    with atomic.atomic_dir(out_dir) as tmp:
        (tmp / "truth").mkdir()
        _FRAME_JOB = _FrameJob(renderer, cams, gain * exposure, cfg, centre)
        import multiprocessing as mp

        # Frames are independent: render them in worker processes (forked, so the
        # scene is shared) and encode in order.
        workers = max(1, min(cfg.workers, cfg.n_frames))
        if workers > 1:
            world.scene.nthreads = 1  # one core per worker process
            pool = mp.get_context("fork").Pool(workers)
            frames = pool.imap(_render_frame, range(cfg.n_frames), chunksize=2)
        else:
            pool = None
            frames = map(_render_frame, range(cfg.n_frames))
        try:
            _encode(frames, tmp / "video.mp4", cfg)
        finally:
            if pool is not None:
                pool.terminate()
            _FRAME_JOB = None
            world.scene.nthreads = 0
        write_ply(tmp / "truth" / "mesh.ply", subject.vertices, model.faces)
        yaw, elev = head_angles(cams, subject)
        measures = head_measures(model, subject.vertices)
        truth = {
            "schema_version": SCHEMA_VERSION,
            "config": dataclasses.asdict(cfg),
            "model": model.name,
            "alpha": subject.alpha.tolist(),
            "deformation_rms_mm": float(
                np.sqrt((np.linalg.norm(subject.deformation, axis=1) ** 2).mean())
            ),
            "units": "mm",
            "world_frame": "model space of the subject: mm, y up, +z out of the face",
            "intrinsics": {
                "K": K.tolist(),
                "width": cfg.width,
                "height": cfg.height,
                "model": "PINHOLE",
            },
            "frames": [
                {
                    "index": i,
                    "cam_from_world": cam.cam_from_world.tolist(),
                    "yaw_deg": float(yaw[i]),
                    "elevation_deg": float(elev[i]),
                }
                for i, cam in enumerate(cams)
            ],
            "landmarks": landmark_truth(subject, cams, world.scene),
            "measures": {k: v for k, v in measures.items()},
        }
        if subject.lesion_centre is not None:
            truth["lesion"] = {
                "centre_mm": subject.lesion_centre.tolist(),
                "radius_mm": cfg.lesion_mm,
                "albedo_factor": LESION_RGB.tolist(),
            }
        if cfg.lidar:
            truth["lidar"] = {
                "file": "lidar.db3",
                "depth_units_m": 0.001,
                "width": LIDAR_SIZE[0],
                "height": LIDAR_SIZE[1],
                "frames": lidar_capture(
                    cfg,
                    world,
                    subject,
                    renderer.light,
                    renderer.ambient,
                    centre,
                    tmp / "truth" / "lidar.db3",
                ),
            }
        annotation = annotation_from_truth(model, subject.vertices, cams, yaw, elev)
        truth["ratios"] = annotation["truth_ratios"]
        atomic.write_json(tmp / "truth" / "annotations.json", annotation["annotation"])
        atomic.write_json(tmp / "truth" / "truth.json", truth)
    log.info(
        "synth seed %d session %d: %d frames %dx%d in %.1f s -> %s",
        cfg.seed,
        cfg.session,
        cfg.n_frames,
        cfg.width,
        cfg.height,
        time.perf_counter() - t0,
        out_dir,
    )
    return out_dir


@dataclass
class _FrameJob:
    renderer: Renderer
    cams: list[Camera]
    exposure: np.ndarray
    cfg: SynthConfig
    centre: np.ndarray


_FRAME_JOB: _FrameJob | None = None  # set for the forked workers of one run()


def _render_frame(i: int) -> np.ndarray:
    job = _FRAME_JOB
    assert job is not None
    img, _ = job.renderer.render(job.cams[i], exposure=float(job.exposure[i]))
    if job.cfg.motion_blur and i > 0:
        img = _motion_blur(img, job.cams[i - 1], job.cams[i], job.centre)
    if job.cfg.noise_sd > 0:
        rng = np.random.default_rng([job.cfg.seed, job.cfg.session, 2, i])
        img = np.clip(img + rng.normal(0, job.cfg.noise_sd, img.shape), 0, 255).astype(np.uint8)
    return img


LIDAR_SIZE = (640, 480)  # L515 depth resolution
LIDAR_HFOV_DEG = 70.0


def lidar_capture(
    cfg: SynthConfig,
    world: World,
    subject: Subject,
    light: np.ndarray,
    ambient: float,
    centre: np.ndarray,
    path: Path,
) -> list[dict[str, Any]]:
    """Write a RealSense-style depth + colour recording of the subject: a full circle
    at 0.5 m, 15 degrees above the head's centre, depth with L515-like noise (Gaussian, 0.5 mm plus
    0.1% of the range; dropouts at grazing angles and at random). Returns the
    recording's camera poses (world mm)."""
    from headfit.capture.realsense import write_recording

    rng = np.random.default_rng([cfg.seed, cfg.session, 5381])
    w, h = LIDAR_SIZE
    f = 0.5 * w / np.tan(np.radians(LIDAR_HFOV_DEG) / 2)
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    renderer = Renderer(world, subject, w, h, K, light, ambient)
    depths, colours, poses = [], [], []
    # A full circle 15 degrees above the head's centre, as a ground-truth scan would
    # be: it sees the back and the top of the scalp too.
    for i, yaw in enumerate(np.linspace(-180, 180, cfg.lidar_frames, endpoint=False)):
        a, e = np.radians(yaw), np.radians(15.0)
        eye = centre + 500.0 * np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
        R, t = look_at(eye, centre)
        cam = Camera(K, R, t, w, h)
        img, _ = renderer.render(cam)
        d_world = renderer.d_cam @ R.astype(np.float32)
        rays = np.concatenate(
            [np.broadcast_to(cam.centre.astype(np.float32), d_world.shape), d_world], 1
        )
        hit = world.scene.cast(rays)
        z = np.where(hit["hit"], hit["t_hit"] * renderer.d_cam[:, 2], 0.0)
        cos = np.abs(np.einsum("ij,ij->i", hit["primitive_normals"], d_world))
        z = z + rng.normal(0, 1, z.shape) * (0.5 + 0.001 * z)
        z[(cos < 0.2) | (rng.uniform(size=z.shape) < 0.01) | (z > 9000)] = 0
        depths.append(np.round(z).astype(np.uint16).reshape(h, w))
        colours.append(img)
        poses.append({"index": i, "cam_from_world": cam.cam_from_world.tolist()})
    write_recording(path, depths, colours, K, fps=30)
    return poses


def _motion_blur(img: np.ndarray, prev: Camera, cam: Camera, centre: np.ndarray) -> np.ndarray:
    """Blur along the image motion of the head centre over half a frame interval."""
    a, _ = prev.project(centre[None])
    b, _ = cam.project(centre[None])
    d = (b - a)[0] * 0.5
    length = int(np.ceil(np.linalg.norm(d)))
    if length < 2:
        return img
    k = np.zeros((2 * length + 1, 2 * length + 1), np.float32)
    c = np.array([length, length], float)
    cv2.line(k, tuple((c - d).astype(int)), tuple((c + d).astype(int)), 1.0, 1)
    return cv2.filter2D(img, -1, k / k.sum())


def load_truth(folder: Path | str) -> dict[str, Any]:
    return json.loads((Path(folder) / "truth" / "truth.json").read_text())
