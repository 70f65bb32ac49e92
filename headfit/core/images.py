"""Image files: float RGB in [0, 1] to 8 bits, PNG writing with a clear error."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from headfit.core.errors import HeadfitError


def to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def write_png(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), rgb[..., ::-1] if rgb.ndim == 3 else rgb):
        raise HeadfitError(f"could not write {path}")


def local_contrast(gray: np.ndarray, mask: np.ndarray, sigma_px: float) -> float:
    """Fine-scale relative contrast of an image region: the RMS over `mask` of
    (I - I_s) / I_s, I_s = I blurred by a Gaussian of `sigma_px`. Shading that varies
    slower than sigma and the exposure cancel; the mask is eroded by 3 sigma so that
    nothing outside it (a brow, the background) leaks in. NaN when nothing is left."""
    img = gray.astype(np.float32)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    smooth = cv2.GaussianBlur(img, (0, 0), sigma_px)
    r = max(1, int(round(3 * sigma_px)))
    keep = cv2.erode(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    keep &= smooth > 8.0  # too dark to carry texture (8-bit levels)
    if keep.sum() < 100:
        return float("nan")
    rel = img[keep] / smooth[keep] - 1.0
    return float(np.sqrt(np.mean(rel**2)))
