"""The flat scalp map: the upper head seen from above as one image, on a grid that
is the same for every subject and visit.

An azimuthal equidistant projection centred on the vertex of the head: map pixel
(x, y) in [-1, 1]^2 is the direction at angle rho * max_deg from the model's +y
axis (up), at azimuth atan2(x, y), from the centre of the mean head; +x (model
right) is to the right and +z (the face) at the bottom. The direction is cast
once against the model's *mean* shape, which fixes a (face, barycentric) point of
the topology for every pixel. A fitted head is read at those same points, so a
pixel is the same anatomical point in every map: two maps compare pixel by pixel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.models.model import MorphableModel
from headfit.models.zones import COLOURS as ZONE_COLOURS
from headfit.models.zones import ZONES, ZoneFrame, borders, zone_of

OFF_HEAD = -2  # the zone map's value off the head (zones.NONE: on it, not scalp)
BORDER_RGB = np.array([0.1, 0.1, 0.1], np.float32)
HAIR_RGB = {  # the hair map's colours
    1: (0.93, 0.80, 0.68),  # skin
    2: (0.30, 0.20, 0.12),  # hair
    3: (0.55, 0.62, 0.72),  # undecided
}


def map_grid(model: MorphableModel, size: int, max_deg: float) -> dict[str, np.ndarray]:
    """(face (S, S) int32, -1 where no head; bary (S, S, 3); region (S, S) bool:
    the pixel lies on `scalp_top`; rho_deg (S, S) angle from the vertex)."""

    S = int(size)
    c = (np.arange(S) + 0.5) / S * 2 - 1
    x, z = np.meshgrid(c, c)  # image right = +x, image down = +z
    rho = np.hypot(x, z)
    theta = np.radians(max_deg) * rho
    phi = np.arctan2(x, z)
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], -1)
    mean = model.mean
    centre = mean[~model.regions["neck"]].mean(axis=0) if "neck" in model.regions else mean.mean(0)
    from headfit.core.render import make_scene

    scene = make_scene(mean, model.faces, threads=1)
    rays = np.concatenate([np.broadcast_to(centre, d.shape), d], -1).reshape(-1, 6)
    ans = scene.cast(rays)
    hit = ans["hit"] & (rho.ravel() <= 1)
    face = np.where(hit, ans["primitive_ids"].astype(np.int64), -1)
    uv = ans["primitive_uvs"].astype(np.float64)
    bary = np.c_[1 - uv.sum(1), uv]
    region = np.zeros(S * S, bool)
    if "scalp_top" in model.regions:
        region[hit] = model.regions["scalp_top"][model.faces[face[hit]]].all(axis=1)
    return {
        "face": face.reshape(S, S).astype(np.int32),
        "bary": bary.reshape(S, S, 3).astype(np.float32),
        "region": region.reshape(S, S),
        "rho_deg": (np.degrees(theta)).astype(np.float32),
    }


def lookup(grid: dict[str, np.ndarray], uv_corner: np.ndarray, tex_size: int) -> np.ndarray:
    """Texture pixel coordinates (S, S, 2) (column, row) of every map pixel."""
    f = grid["face"].ravel()
    ok = f >= 0
    uv = np.zeros((len(f), 2))
    uv[ok] = np.einsum("nk,nkc->nc", grid["bary"].reshape(-1, 3)[ok], uv_corner[f[ok]])
    col = uv[:, 0] * tex_size - 0.5
    row = (1 - uv[:, 1]) * tex_size - 0.5
    S = grid["face"].shape[0]
    return np.stack([col, row], -1).reshape(S, S, 2).astype(np.float32)


def points(grid: dict[str, np.ndarray], vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(S, S, 3) position of each map pixel on a mesh of the model's topology (the
    mesh's frame and unit); NaN off the head."""
    f = grid["face"].ravel()
    out = np.full((len(f), 3), np.nan)
    ok = f >= 0
    out[ok] = np.einsum("nk,nkc->nc", grid["bary"].reshape(-1, 3)[ok], vertices[faces[f[ok]]])
    S = grid["face"].shape[0]
    return out.reshape(S, S, 3)


def vertex_field(grid: dict[str, np.ndarray], values: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(S, S) a per-vertex value (V,) read at each map pixel (barycentric); NaN off
    the head."""
    f = grid["face"].ravel()
    out = np.full(len(f), np.nan)
    ok = f >= 0
    out[ok] = np.einsum("nk,nk->n", grid["bary"].reshape(-1, 3)[ok], values[faces[f[ok]]])
    S = grid["face"].shape[0]
    return out.reshape(S, S)


def scalp_map(
    model: MorphableModel,
    uv_corner: np.ndarray,
    texture: np.ndarray,
    covered: np.ndarray,
    size: int,
    max_deg: float,
    view_cos: np.ndarray | None = None,
    squarely: np.ndarray | None = None,
) -> dict[str, Any]:
    """The map of a texture (S_t, S_t, 3) float in [0, 1], its coverage mask and
    (if given) the texels' mean viewing cosine (S_t, S_t) and the texels seen
    squarely (S_t, S_t: by two frames within 45 degrees of the normal; the rest is
    drawn as unseen: a view from the side paints the crown with the room behind it)."""
    from headfit.evaluate.crown import in_crown

    grid = map_grid(model, size, max_deg)
    m = lookup(grid, uv_corner, texture.shape[0])
    img = cv2.remap(texture.astype(np.float32), m[..., 0], m[..., 1], cv2.INTER_LINEAR)
    on_head = grid["face"] >= 0
    img[~on_head] = 0
    seen = (
        cv2.remap(covered.astype(np.uint8), m[..., 0], m[..., 1], cv2.INTER_NEAREST).astype(bool)
        & on_head
    )
    region = grid["region"]
    frac = float(seen[region].mean()) if region.any() else 0.0
    if squarely is None:
        square = seen.copy()
    else:
        square = (
            cv2.remap(squarely.astype(np.uint8), m[..., 0], m[..., 1], cv2.INTER_NEAREST).astype(
                bool
            )
            & seen
        )
    on_mean = points(grid, model.mean, model.faces)
    crown = on_head & in_crown(model, on_mean)
    # each pixel's zone, read at its point of the mean shape: the same for every head
    zones = np.full(on_head.shape, OFF_HEAD, np.int8)
    zones[on_head] = zone_of(ZoneFrame.of(model), on_mean[on_head])
    if view_cos is None:
        cos = seen.astype(np.float32)
    else:
        cos = cv2.remap(view_cos.astype(np.float32), m[..., 0], m[..., 1], cv2.INTER_LINEAR)
        cos[~seen] = 0
    return {
        "image": img,
        "seen": seen,
        "region": region,
        "on_head": on_head,
        "view_cos": cos,
        "seen_squarely": square,
        "crown": crown,
        "zones": zones,
        "grid": grid,
        "max_deg": float(max_deg),
        "coverage_fraction": round(frac, 4),
        "crown_seen_fraction": round(float(square[crown].mean()), 4) if crown.any() else 0.0,
    }


def unseen_pattern(shape: tuple[int, int], period: int = 8) -> np.ndarray:
    """(H, W, 3) float: light grey diagonal hatching, which no skin or hair looks like."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    band = ((xx + yy) // (period // 2)) % 2 == 0
    out = np.where(band, 0.82, 0.62).astype(np.float32)
    return np.repeat(out[..., None], 3, axis=2)


def zone_overlay(img: np.ndarray, zones: np.ndarray, on_head: np.ndarray) -> np.ndarray:
    """A copy of a map image (S, S, 3) float with the zones' borders and the
    hairline drawn in, and each zone's name at its centre."""
    out = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)  # OpenCV draws on 8 bits
    b = borders(zones, on_head)
    if img.shape[0] >= 384:  # 2 px lines on a large map
        b[:, 1:] |= b[:, :-1]
        b[1:, :] |= b[:-1, :]
    out[b] = (BORDER_RGB * 255).astype(np.uint8)
    S = img.shape[0]
    scale = S / 900.0
    for i, name in enumerate(ZONES):
        ys, xs = np.nonzero(zones == i)
        if len(ys) < 50:
            continue
        text = {"mid_scalp": "mid", "temporal_left": "T left", "temporal_right": "T right"}.get(
            name, name
        )
        (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        org = (int(np.median(xs) - w / 2), int(np.median(ys) + h / 2))
        font = cv2.FONT_HERSHEY_SIMPLEX
        for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):  # a dark rim, then the light text
            cv2.putText(out, text, (org[0] + dx, org[1] + dy), font, scale, (20, 20, 20), 1)
        cv2.putText(out, text, org, font, scale, (245, 245, 245), 1)
    return out.astype(np.float32) / 255.0


def zones_picture(model: MorphableModel, size: int = 512, max_deg: float = 90.0) -> np.ndarray:
    """(S, S, 3) float: the zones on the scalp map of the mean head, one colour each
    (grey: not hair-bearing scalp), with their borders and names."""
    grid = map_grid(model, size, max_deg)
    on_head = grid["face"] >= 0
    zones = np.full(on_head.shape, OFF_HEAD, np.int8)
    zones[on_head] = zone_of(ZoneFrame.of(model), points(grid, model.mean, model.faces)[on_head])
    img = np.ones((size, size, 3), np.float32)
    img[on_head] = 0.75
    for i in range(len(ZONES)):
        img[zones == i] = ZONE_COLOURS[i]
    return zone_overlay(img, zones, on_head)


def hair_image(smap: dict[str, Any]) -> np.ndarray:
    """(S, S, 3) float: the hair map (hair, skin, undecided; unseen hatched), its
    confidence as the colour's strength, with the zones drawn in."""
    cls = smap["hair_class"]
    conf = smap["hair_confidence"]
    img = np.ones(cls.shape + (3,), np.float32)
    for c, rgb in HAIR_RGB.items():
        on = cls == c
        strength = 0.45 + 0.55 * conf[on][:, None] if c != 3 else 1.0
        img[on] = 1.0 - (1.0 - np.asarray(rgb, np.float32)) * strength
    unseen = smap["on_head"] & (cls == 0)
    img[unseen] = unseen_pattern(img.shape[:2])[unseen]
    return zone_overlay(img, smap["zones"], smap["on_head"])


def write(folder: Path, smap: dict[str, Any]) -> None:
    """scalp_map.png (the head not seen squarely hatched as unseen; the zones'
    borders and names drawn in), scalp_hair.png (the hair map, where it was made),
    scalp_coverage.png and scalp_map.npz (float image, masks, zones, hair map,
    projection)."""
    from headfit.core.images import to_u8, write_png

    img = smap["image"].copy()
    unseen = smap["on_head"] & ~smap.get("seen_squarely", smap["seen"])
    img[unseen] = unseen_pattern(img.shape[:2])[unseen]
    if "zones" in smap:
        img = zone_overlay(img, smap["zones"], smap["on_head"])
    write_png(folder / "scalp_map.png", to_u8(img))
    if "hair_class" in smap:
        write_png(folder / "scalp_hair.png", to_u8(hair_image(smap)))
    write_png(folder / "scalp_coverage.png", (smap["seen"] & smap["region"]).astype(np.uint8) * 255)
    extra = {}
    for k in ("zones", "hair_class"):
        if k in smap:
            extra[k] = smap[k].astype(np.int8)
    if "hair_confidence" in smap:
        extra["hair_confidence"] = smap["hair_confidence"].astype(np.float16)
    np.savez_compressed(
        folder / "scalp_map.npz",
        image=smap["image"].astype(np.float32),
        seen=smap["seen"],
        region=smap["region"],
        on_head=smap["on_head"],
        view_cos=smap["view_cos"].astype(np.float16),
        seen_squarely=smap.get("seen_squarely", smap["seen"]),
        crown=smap.get("crown", np.zeros_like(smap["seen"])),
        max_deg=np.float32(smap["max_deg"]),
        **extra,
    )


def load(folder: Path | str) -> dict[str, Any]:
    from headfit.core.errors import InputError

    path = Path(folder) / "scalp_map.npz"
    if not path.is_file():
        raise InputError(path, "scalp map not found (run `headfit texture` first)")
    d = np.load(path)
    return {k: d[k] for k in d.files}
