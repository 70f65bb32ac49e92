"""The one camera model of headfit: `Camera`, and `project`, the one projection.

A `Camera` is intrinsics and a rigid pose, with COLMAP's conventions, stated here
once for every stage:
- the camera looks down +z, x right and y down;
- `cam_from_world` maps world points to camera points, `x_cam = R @ x_world + t`
  (the world is SfM space for a registered frame, the truth frame for a synthetic
  one, model space in mm for the texture's frames);
- pixels put the top-left corner of the top-left pixel at (0, 0), so the centre of
  pixel (col u, row v) is (u + 0.5, v + 0.5), as in `landmarks.json`;
- intrinsics and lens distortion are a `pycolmap.Camera` (model, width, height,
  params): a synthetic or undistorted working camera is a `PINHOLE` one.

The fit works in normalised, undistorted image coordinates (x/z, y/z): observed
pixels are undistorted once with `normalized`, so every camera is a pinhole there
and the reprojection error is differentiable in closed form. Multiplying by the
focal length turns those errors back into pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.errors import InputError


@dataclass(frozen=True, eq=False)
class Camera:
    """One camera: `intrinsics` (a pycolmap.Camera) and the pose `R`, `t`
    (cam_from_world, world units); `name` is its frame's file name."""

    name: str
    intrinsics: Any  # pycolmap.Camera
    R: np.ndarray  # (3, 3) cam_from_world rotation
    t: np.ndarray  # (3,) cam_from_world translation, world units

    @classmethod
    def pinhole(
        cls, K: np.ndarray, width: int, height: int, R: np.ndarray, t: np.ndarray, name: str = ""
    ) -> Camera:
        """A distortion-free camera of calibration matrix `K` (pixels)."""
        return cls(name, pinhole_intrinsics(K, width, height), np.asarray(R), np.asarray(t))

    @property
    def width(self) -> int:
        return int(self.intrinsics.width)

    @property
    def height(self) -> int:
        return int(self.intrinsics.height)

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    @property
    def focal(self) -> float:
        return float(self.intrinsics.mean_focal_length())

    @property
    def K(self) -> np.ndarray:
        """(3, 3) calibration matrix (pixels), without the lens distortion."""
        return np.ascontiguousarray(self.intrinsics.calibration_matrix())  # Eigen's is column-major

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def axis(self) -> np.ndarray:
        """Viewing direction (world)."""
        return self.R[2]

    @property
    def cam_from_world(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.R, self.t
        return m

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> camera frame."""
        return points @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`project(points, self)`."""
        return project(points, self)

    def normalized(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) undistorted normalised coordinates (x/z, y/z)."""
        return np.asarray(self.intrinsics.cam_from_img(np.asarray(pixels, np.float64)))

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 6) float32 rays (origin, unit direction) in world coordinates through
        continuous pixel positions (N, 2)."""
        xy = self.normalized(pixels)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ self.R  # R^T on rows
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(self.centre, d.shape)
        return np.concatenate([o, d], axis=1).astype(np.float32)

    def pixel_rays(self, supersample: int = 1) -> np.ndarray:
        """(H*s, W*s, 6) float32 rays through the centres of every pixel (each split
        into s x s), for a camera without distortion (rendering)."""
        s = supersample
        u = (np.arange(self.width * s) + 0.5) / s
        v = (np.arange(self.height * s) + 0.5) / s
        uu, vv = np.meshgrid(u, v)
        pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        d_cam = pix @ np.linalg.inv(self.K).T
        d_world = d_cam @ self.R  # R^T applied to row vectors
        d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
        origin = np.broadcast_to(self.centre, d_world.shape)
        return np.concatenate([origin, d_world], axis=-1).astype(np.float32)

    def with_pinhole(self, K: np.ndarray, width: int, height: int) -> Camera:
        """The same pose (and kind, name and fields) with pinhole intrinsics `K`."""
        return replace(self, intrinsics=pinhole_intrinsics(K, width, height))


def pinhole_intrinsics(K: np.ndarray, width: int, height: int):
    """A pycolmap `PINHOLE` camera of calibration matrix `K` (pixels)."""
    import pycolmap

    K = np.asarray(K, np.float64)
    return pycolmap.Camera(
        model="PINHOLE",
        width=int(width),
        height=int(height),
        params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
    )


PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")


def project(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) seen by `camera`: pixels (N, 2), lens distortion
    included, and depths z (N,) in world units. Points at or behind the camera
    (z <= 1e-9) get NaN pixels: a projection there means nothing."""
    pc = camera.to_camera(np.asarray(points, np.float64).reshape(-1, 3))
    z = pc[:, 2]
    uv = np.full((len(pc), 2), np.nan)
    front = z > 1e-9
    if not front.any():
        return uv, z
    if camera.intrinsics.model.name in PINHOLE_MODELS:
        # in numpy: the dense stage projects millions of points per map
        K = camera.K
        uv[front] = pc[front, :2] / z[front, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    else:
        uv[front] = np.asarray(camera.intrinsics.img_from_cam(pc[front]))
    return uv, z


def in_frame(uv: np.ndarray, camera: Camera) -> np.ndarray:
    """Whether pixels (N, 2) from `project` land inside the camera's frame."""
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):  # NaN (behind the camera) is outside
        return (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)


def load_cameras(sfm_dir: Path | str) -> dict[str, Camera]:
    """Every registered frame of an SfM model folder (`sfm/` or `sfm/model`), by name."""

    rec = load_model(sfm_dir)
    cameras = {im.name: camera_of(rec, im) for im in rec.images.values() if im.has_pose}
    if not cameras:
        raise InputError(sfm_dir, "the SfM model has no registered frame")
    return dict(sorted(cameras.items()))


def camera_of(rec, image, intrinsics: Any = None) -> Camera:
    """The `Camera` of a registered pycolmap Image of Reconstruction `rec` (SfM
    space), with its SfM camera or the given `intrinsics` (a rescaled copy)."""
    m = image.cam_from_world().matrix()
    cam = rec.cameras[image.camera_id] if intrinsics is None else intrinsics
    return Camera(image.name, cam, m[:, :3].copy(), m[:, 3].copy())


def load_model(sfm_dir: Path | str):
    """The pycolmap Reconstruction in `sfm/model`, with an error naming the folder."""
    import pycolmap

    model_dir = Path(sfm_dir) / "model"
    if not (model_dir / "images.bin").is_file():
        raise InputError(model_dir, "no COLMAP model (images.bin) here; run the sfm stage")
    return pycolmap.Reconstruction(str(model_dir))
