"""The registered SfM cameras as plain arrays, for the fitting and rendering stages.

A `View` is one registered frame: its COLMAP camera (intrinsics and lens distortion)
and `cam_from_world` (SfM space to camera frame, SfM units). Pixels follow COLMAP:
the centre of the top-left pixel is (0.5, 0.5), the same convention as
`landmarks.json`.

Fitting works in normalised, undistorted image coordinates (x/z, y/z): observed
pixels are undistorted once with `cam_from_img`, so every camera is a pinhole there
and the reprojection error is differentiable in closed form. Multiplying by the
focal length turns those errors back into pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit.core.errors import InputError


@dataclass
class View:
    name: str
    camera: object  # pycolmap.Camera
    R: np.ndarray  # (3, 3) cam_from_world rotation
    t: np.ndarray  # (3,) cam_from_world translation, SfM units

    @property
    def focal(self) -> float:
        return float(self.camera.mean_focal_length())

    @property
    def size(self) -> tuple[int, int]:
        return int(self.camera.width), int(self.camera.height)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in SfM space."""
        return -self.R.T @ self.t

    @property
    def cam_from_world(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.R, self.t
        return m

    def normalized(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) undistorted normalised coordinates."""
        return np.asarray(self.camera.cam_from_img(np.asarray(pixels, np.float64)))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) SfM-space points -> camera frame."""
        return points @ self.R.T + self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) SfM-space points -> (N, 2) pixels, with lens distortion.

        Points behind the camera give NaN (a projection there means nothing).
        """
        pc = self.to_camera(points)
        out = np.full((len(pc), 2), np.nan)
        front = pc[:, 2] > 1e-9
        if front.any():
            out[front] = np.asarray(self.camera.img_from_cam(pc[front]))
        return out

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 6) float32 rays (origin, unit direction) in SfM space through pixels."""
        xy = self.normalized(pixels)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ self.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(self.centre, d.shape)
        return np.concatenate([o, d], axis=1).astype(np.float32)


def load_views(sfm_dir: Path | str) -> dict[str, View]:
    """Every registered frame of an SfM model folder (`sfm/` or `sfm/model`), by name."""

    rec = load_model(sfm_dir)
    views = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        m = im.cam_from_world().matrix()
        views[im.name] = View(im.name, rec.cameras[im.camera_id], m[:, :3].copy(), m[:, 3].copy())
    if not views:
        raise InputError(sfm_dir, "the SfM model has no registered frame")
    return dict(sorted(views.items()))


def load_model(sfm_dir: Path | str):
    """The pycolmap Reconstruction in `sfm/model`, with an error naming the folder."""
    import pycolmap

    model_dir = Path(sfm_dir) / "model"
    if not (model_dir / "images.bin").is_file():
        raise InputError(model_dir, "no COLMAP model (images.bin) here; run the sfm stage")
    return pycolmap.Reconstruction(str(model_dir))
