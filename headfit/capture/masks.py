"""Reference masks of the head (a photographer's or a clinician's segmentation), and the
fitted head's silhouette measured against them.

A sample's `masks` folder holds one PNG per photo: `NAME_mask.png` or `NAME.png` for
the photo `NAME.JPG` (non-zero inside the head). A mask is in the photo's stored
orientation (the pixel grid as the camera wrote it, before the EXIF rotation), unless
its size is already the upright photo's; any resolution of the same aspect ratio.

The measure is the intersection over union of two silhouettes in one frame, both cut
below the fitted head's chin: the line through the projected menton (landmark 8),
across the projected up axis of the head. Masks usually hold the neck and whatever
the head stands on, which no head model covers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from headfit.core.cameras import View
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


def find_mask(folder: Path, source_file: str) -> Path | None:
    stem = Path(source_file).stem
    for name in (f"{stem}_mask.png", f"{stem}.png", f"{source_file}.png"):
        if (folder / name).is_file():
            return folder / name
    return None


def load_mask(path: Path, frame: dict[str, Any]) -> np.ndarray:
    """The mask of one frame of `frames.json`, upright and at the frame's size (bool)."""
    try:
        with Image.open(path) as im:
            im.load()
            mask = im.convert("L")
    except OSError as exc:
        raise InputError(path, f"not a readable mask ({exc})") from exc
    w, h = int(frame["width"]), int(frame["height"])
    stored = f"{mask.width}x{mask.height}"
    upright = tuple(frame.get("source_size") or (w, h))
    orientation = int(frame.get("exif_orientation") or 1)
    same_aspect = abs(mask.width * upright[1] - mask.height * upright[0]) <= 0.01 * mask.width * h
    if orientation in _EXIF_TRANSPOSE and not (orientation in (5, 6, 7, 8) and same_aspect):
        mask = mask.transpose(_EXIF_TRANSPOSE[orientation])
    if abs(mask.width * h - mask.height * w) > 0.01 * mask.width * h:
        raise InputError(path, f"a {stored} mask for a {w}x{h} frame (another photo's?)")
    m = np.asarray(mask) > 127
    return cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0


def below_chin(shape: tuple[int, int], view: View, chin: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels below the chin line of a head (SfM space: the chin
    point and a point above it along the head's up axis)."""
    c, a = view.project(np.array([chin, up]))
    d = a - c
    if not np.isfinite(d).all() or np.linalg.norm(d) < 1e-9:
        return np.zeros(shape, bool)
    d /= np.linalg.norm(d)
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (uu + 0.5 - c[0]) * d[0] + (vv + 0.5 - c[1]) * d[1] < 0


def silhouette_iou(scene, view: View, mask: np.ndarray, chin: np.ndarray, up: np.ndarray) -> float:
    """IoU of a mesh's silhouette (its ray-casting `scene`, SfM space) and a reference
    mask (H, W) in one frame, both cut below the chin line; at most
    `RASTER_MAX_SIDE` px."""
    from headfit.core.render import silhouette

    W, H = view.size
    s = min(1.0, RASTER_MAX_SIDE / max(W, H))
    cam = view.camera
    if s < 1.0:
        cam = _scaled_camera(cam, s)
    sil = silhouette(scene, cam, view.R, view.t) > 0
    ref = cv2.resize(mask.astype(np.uint8), sil.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    small = View(view.name, cam, view.R, view.t)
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
