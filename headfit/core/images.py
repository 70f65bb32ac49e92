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
