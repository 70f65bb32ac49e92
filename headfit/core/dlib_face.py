"""dlib face detection and the 68-point iBUG shape predictor.

Model files come from the `face-recognition-models` package (nothing is downloaded).
Points are returned in headfit's image convention: the centre of pixel (u, v) is
(u + 0.5, v + 0.5), so dlib's integer pixel coordinates get +0.5.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit.core.errors import InputError


@dataclass(frozen=True)
class Face:
    box: tuple[float, float, float, float]  # left, top, right, bottom (px, full frame)
    score: float  # detector confidence
    points: np.ndarray  # (68, 2) px, headfit image convention


def model_file(name: str) -> Path:
    """A model file shipped by `face-recognition-models`. Found without importing the
    package, whose `__init__` imports setuptools' deprecated `pkg_resources`."""
    import importlib.util

    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise InputError(Path(name), "face-recognition-models is not installed")
    path = Path(list(spec.submodule_search_locations)[0]) / "models" / name
    if not path.is_file():
        raise InputError(path, "dlib model file missing from face-recognition-models")
    return path


@functools.lru_cache(maxsize=2)
def _hog_detector():
    import dlib

    return dlib.get_frontal_face_detector()


@functools.lru_cache(maxsize=2)
def shape_predictor():
    import dlib

    return dlib.shape_predictor(str(model_file("shape_predictor_68_face_landmarks.dat")))


def detect_faces(image: np.ndarray, upsample: int = 0, downscale: float = 1.0) -> list[Face]:
    """All faces found by the HOG detector, with 68 points on the full-resolution image.

    `image` is uint8 grey (H, W) or RGB (H, W, 3). Detection runs on the image
    shrunk by `downscale` (>= 1); the predictor runs at full resolution.
    """
    import cv2
    import dlib

    img = np.ascontiguousarray(image)
    small = img
    if downscale > 1.0:
        size = (max(1, round(img.shape[1] / downscale)), max(1, round(img.shape[0] / downscale)))
        small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    boxes, scores, _ = _hog_detector().run(small, upsample, 0.0)
    faces = []
    for rect, score in zip(boxes, scores, strict=True):
        s = downscale
        full = dlib.rectangle(
            int(round(rect.left() * s)),
            int(round(rect.top() * s)),
            int(round(rect.right() * s)),
            int(round(rect.bottom() * s)),
        )
        shape = shape_predictor()(img, full)
        pts = np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64) + 0.5
        faces.append(
            Face((full.left(), full.top(), full.right(), full.bottom()), float(score), pts)
        )
    return faces
