"""Reference masks of the head (a photographer's or a clinician's segmentation), and the
fitted head's silhouette measured against them.

A sample's `masks` folder holds one image per photo: `NAME_mask.png` or `NAME.png`
for the photo `NAME.JPG` (PNG, TIFF or BMP; names match whatever their case). The
head is, in this order of precedence:

1. the alpha channel of a cut-out (RGBA, LA, or a palette with transparency): alpha
   of at least 128 (half opaque) is the head;
2. for a palette image, every index but 0 (the PASCAL VOC convention: 0 is the
   background);
3. otherwise every non-zero pixel (a 0/1 or 0/255 label map, greyscale, 16-bit or
   colour).

Orientation: a mask is in the photo's stored orientation (the pixel grid as the
camera wrote it, before the EXIF rotation) or already upright; its size against both
sizes of the photo tells which. Where the two have the same shape (EXIF orientations
2-4, or a square photo) the size cannot tell: the sample's `masks_orientation`
(`stored` or `upright`) decides, and without it the mask is refused with a message
that says so, never turned by a guess. Any resolution of the same aspect ratio.

The measure is the intersection over union of two silhouettes in one frame, both cut
below the fitted head's chin: the line through the projected menton (landmark 8),
across the projected up axis of the head. Masks usually hold the neck and whatever
the head stands on, which no head model covers.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from headfit.core.cameras import Camera
from headfit.core.errors import InputError

# PIL transposes that undo EXIF orientations (as ImageOps.exif_transpose applies them)
_EXIF_TRANSPOSE = {
    2: Image.Transpose.FLIP_LEFT_RIGHT,
    3: Image.Transpose.ROTATE_180,
    4: Image.Transpose.FLIP_TOP_BOTTOM,
    5: Image.Transpose.TRANSPOSE,
    6: Image.Transpose.ROTATE_270,
    7: Image.Transpose.TRANSVERSE,
    8: Image.Transpose.ROTATE_90,
}
RASTER_MAX_SIDE = 960  # silhouettes are compared at this long side (px)
MASK_SUFFIXES = (".png", ".tif", ".tiff", ".bmp")
ORIENTATIONS = ("auto", "stored", "upright")


def find_mask(folder: Path, source_file: str) -> Path | None:
    """The mask of the photo `source_file` in `folder` (names compared ignoring case)."""
    stem = Path(source_file).stem.lower()
    names = {p.name.lower(): p for p in folder.iterdir() if p.is_file()}
    for base in (f"{stem}_mask", stem, source_file.lower()):
        for suffix in MASK_SUFFIXES:
            if base + suffix in names:
                return names[base + suffix]
    return None


def head_pixels(im: Image.Image) -> np.ndarray:
    """(H, W) bool: the head in a mask image (see the module docstring's precedence)."""
    if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
        alpha = np.asarray(im.convert("RGBA"))[:, :, 3]
        if alpha.min() < 255:  # a cut-out; an opaque alpha carries nothing
            return alpha >= 128
    if im.mode == "P":
        return np.asarray(im) != 0
    a = np.asarray(im)
    return (a != 0).any(axis=2) if a.ndim == 3 else a != 0


def _aspect_is(size: tuple[int, int], other: tuple[int, int]) -> bool:
    return abs(size[0] * other[1] - size[1] * other[0]) <= 0.01 * size[0] * other[1]


def load_mask(path: Path, frame: dict[str, Any], orientation: str = "auto") -> np.ndarray:
    """The mask of one frame of `frames.json`, upright and at the frame's size (bool).

    `orientation`: `stored` or `upright` says how the mask was drawn; `auto` tells it
    from the mask's size and refuses where the size cannot tell."""
    from headfit.capture.photos import open_photo

    if orientation not in ORIENTATIONS:
        raise InputError(path, f"masks_orientation {orientation!r}: one of {ORIENTATIONS}")
    try:
        with open_photo(path) as im:
            im.load()
            head = head_pixels(im)
    except InputError as exc:
        raise InputError(path, f"not a readable mask ({exc.problem})") from exc
    w, h = int(frame["width"]), int(frame["height"])
    mh, mw = head.shape
    upright = tuple(frame.get("source_size") or (w, h))
    exif = int(frame.get("exif_orientation") or 1)
    turned = exif in (5, 6, 7, 8)
    stored = (upright[1], upright[0]) if turned else upright
    if exif in _EXIF_TRANSPOSE:
        is_stored = _aspect_is((mw, mh), stored)
        is_upright = _aspect_is((mw, mh), upright)
        if orientation == "auto" and is_stored and is_upright:
            raise InputError(
                path,
                f"its photo has EXIF orientation {exif} and the same shape stored as upright: "
                "the mask's size cannot tell whether it was drawn on the stored or the "
                "upright photo; set the sample's masks_orientation to 'stored' or 'upright'",
            )
        if orientation == "stored" or (orientation == "auto" and is_stored):
            pil = Image.fromarray(head.astype(np.uint8)).transpose(_EXIF_TRANSPOSE[exif])
            head = np.asarray(pil) > 0
    mh, mw = head.shape
    if not _aspect_is((mw, mh), (w, h)):
        raise InputError(path, f"a {mw}x{mh} mask for a {w}x{h} frame (another photo's?)")
    return cv2.resize(head.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0


def below_chin(
    shape: tuple[int, int], view: Camera, chin: np.ndarray, up: np.ndarray
) -> np.ndarray:
    """(H, W) bool: the pixels below the chin line of a head (SfM space: the chin
    point and a point above it along the head's up axis)."""
    c, a = view.project(np.array([chin, up]))[0]
    d = a - c
    if not np.isfinite(d).all() or np.linalg.norm(d) < 1e-9:
        return np.zeros(shape, bool)
    d /= np.linalg.norm(d)
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (uu + 0.5 - c[0]) * d[0] + (vv + 0.5 - c[1]) * d[1] < 0


def silhouette_iou(
    scene, view: Camera, mask: np.ndarray, chin: np.ndarray, up: np.ndarray
) -> float:
    """IoU of a mesh's silhouette (its ray-casting `scene`, SfM space) and a reference
    mask (H, W) in one frame, both cut below the chin line; at most
    `RASTER_MAX_SIDE` px."""
    from headfit.core.render import silhouette

    W, H = view.size
    s = min(1.0, RASTER_MAX_SIDE / max(W, H))
    small = replace(view, intrinsics=_scaled_camera(view.intrinsics, s)) if s < 1.0 else view
    sil = silhouette(scene, small) > 0
    ref = cv2.resize(mask.astype(np.uint8), sil.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    keep = ~below_chin(sil.shape, small, chin, up)
    a, b = sil & keep, ref & keep
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else float("nan")


def _scaled_camera(cam, s: float):
    """A copy of a pycolmap camera for the frame scaled by `s` (pixel centres at +0.5
    scale about the origin, so focal lengths and principal point scale alike)."""
    import copy

    out = copy.copy(cam)
    out.width, out.height = max(1, round(cam.width * s)), max(1, round(cam.height * s))
    params = np.asarray(cam.params, float).copy()
    for i in list(cam.focal_length_idxs()) + list(cam.principal_point_idxs()):
        params[i] *= s
    out.params = params
    return out
