"""The dense stage's cameras and what each depth map covers: its settings
(`DenseConfig`, config section `dense`), the registered frames undistorted at the
working size, the head's region of interest, each reference frame's sources, and
back-projection of a depth map (SfM space; pixels with centres at +0.5)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.cameras import Camera, in_frame, pinhole_intrinsics, project
from headfit.core.errors import HeadfitError, InputError
from headfit.core.geometry import axes_convergence
from headfit.recon.hull import HullConfig


@dataclass(frozen=True)
class DenseConfig:
    """Options of the dense stage (config section `dense`)."""

    backend: str = "auto"  # auto: cuda (COLMAP's PatchMatch) when pycolmap has CUDA, else cpu
    work_max_side: int = 640  # depth maps at this long side (px)
    n_refs: int = 60  # reference frames (evenly spaced over the registered ones)
    n_src: int = 4  # neighbour frames per reference
    min_angle_deg: float = 4.0  # neighbour baseline, as seen from the ROI centre
    max_angle_deg: float = 25.0
    # A frame with fewer than two neighbours within max_angle_deg (photos far apart)
    # takes its n_src out to this angle: the sweep's mean of the better half of one
    # source has no second view to outvote an occlusion or a false match. Every
    # other photo of Livia's pass 1, 18 degrees apart: 16 of 19 maps had one source
    # or none, G came out in fragments and QC failed the set (docs/limits.md).
    wide_max_angle_deg: float = 40.0
    preferred_angle_deg: float = 10.0
    max_planes: int = 96
    plane_step_px: float = 1.0  # disparity step between planes for the widest neighbour
    window: int = 7  # NCC window (px, odd)
    min_ncc: float = 0.5
    min_texture: float = 1.5  # grey-level standard deviation in the window
    # coarser sweeps (each at half the previous size, the same window so twice its
    # footprint) fill the pixels the full-size sweep left empty: smooth, low-texture
    # skin has contrast at scales a 7-pixel window at 640 px does not span
    coarse_levels: int = 0
    roi_radius: float = 0.6  # ROI radius as a fraction of the median camera distance
    # sweep only the box of the frame holding the head: the middle 96% of the ROI's
    # sparse points as they project, grown by this fraction of its longer side (the
    # ROI sphere itself spans the whole frame; its background walls cost half the
    # sweep). At 0.3 no consistent sample within 3 voxels of G was lost on the
    # benchmark video (0.2 lost 0.003%); crop_margin < 0 sweeps the whole frame.
    crop_margin: float = 0.3
    consistency_rel: float = 0.004
    min_consistent: int = 2
    voxel_rel: float = 1.0 / 300.0  # fusion voxel as a fraction of the camera distance
    # poisson: a watertight surface through the consistent samples (screened Poisson,
    # trimmed where no sample is near); tsdf: Open3D's TSDF, which leaves a hole
    # wherever fewer than `min_weight` maps agreed (Livia: G's silhouettes 0.67 IoU
    # with the photographer's masks against 0.96 with poisson)
    fusion: str = "poisson"
    poisson_depth: int = 8  # octree depth over the samples' bounding box
    # the finest Poisson cell in fusion voxels (0: the bounding box over 2^depth):
    # over the bounding box alone, a few stray samples set G's resolution (the
    # sweep's box moved it from 1.02-1.12 to 0.90 voxels on the benchmark videos)
    poisson_leaf_voxels: float = 1.1
    trim_voxels: float = 4.0  # drop Poisson surface further than this from any sample
    # poisson: fill the holes of the head's top from a visual hull of the frames'
    # outlines (`headfit.recon.hull`): image, or none (the samples alone)
    hull_fill: str = "image"
    hull_views: int = 24
    hull_max_side: int = 640
    hull_outliers: int = 1
    hull_step_voxels: float = 1.5
    hull_under_voxels: float = 20.0
    hull_min_points: int = 100
    trunc_voxels: float = 4.0  # tsdf
    min_weight: float = 3.0  # tsdf: the weight a surface needs to be extracted
    threads: int = 1

    def __post_init__(self) -> None:
        if self.backend not in ("auto", "cpu", "cuda"):
            raise HeadfitError(f"dense: backend must be auto, cpu or cuda, not {self.backend!r}")
        if self.window % 2 == 0 or self.window < 3:
            raise HeadfitError("dense: window must be odd and >= 3")
        if self.n_src < 1 or self.n_refs < 2 or self.work_max_side < 64:
            raise HeadfitError("dense: n_src >= 1, n_refs >= 2, work_max_side >= 64")
        if not 0 <= self.coarse_levels <= 3:
            raise HeadfitError("dense: coarse_levels must be in 0..3")
        if self.fusion not in ("poisson", "tsdf"):
            raise HeadfitError(f"dense: fusion must be poisson or tsdf, not {self.fusion!r}")
        if not 5 <= self.poisson_depth <= 12 or self.trim_voxels <= 0:
            raise HeadfitError("dense: poisson_depth in 5..12, trim_voxels > 0")
        if self.poisson_leaf_voxels < 0:
            raise HeadfitError("dense: poisson_leaf_voxels must be >= 0")
        if self.wide_max_angle_deg < self.max_angle_deg:
            raise HeadfitError("dense: wide_max_angle_deg must be >= max_angle_deg")
        self.hull  # noqa: B018 (checks the hull's options)

    @property
    def hull(self) -> HullConfig:
        return HullConfig(
            fill=self.hull_fill,
            views=self.hull_views,
            max_side=self.hull_max_side,
            outliers=self.hull_outliers,
            step_voxels=self.hull_step_voxels,
            under_voxels=self.hull_under_voxels,
            min_points=self.hull_min_points,
        )


@dataclass(frozen=True, eq=False)
class View(Camera):
    """One registered frame at working resolution, undistorted: a pinhole `Camera`
    (SfM space) and the sparse points the frame observes."""

    point_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    camera_id: int = 0  # the SfM camera (frames of several sizes have several)

    @classmethod
    def of(
        cls,
        name: str,
        K: np.ndarray,
        R: np.ndarray,
        t: np.ndarray,
        width: int,
        height: int,
        point_ids: np.ndarray | None = None,
        camera_id: int = 0,
    ) -> View:
        """A working view of calibration `K` (pixels at working size, centres at +0.5)."""
        pids = np.zeros(0, np.int64) if point_ids is None else np.asarray(point_ids)
        intr = pinhole_intrinsics(K, width, height)
        return cls(name, intr, np.asarray(R), np.asarray(t), pids, camera_id)


def views_from_model(rec, work_max_side: int) -> tuple[list[View], dict[int, Any]]:
    """Working-resolution pinhole views of every registered image, sorted by name, and
    the SfM cameras by id. Each camera is shrunk so its long side is at most
    `work_max_side`: a portrait and a landscape frame of one lens get the same scale."""
    views = []
    for im in sorted(rec.images.values(), key=lambda i: i.name):
        if not im.has_pose:
            continue
        c = rec.cameras[im.camera_id]
        scale = min(1.0, work_max_side / max(c.width, c.height))
        w, h = round(c.width * scale), round(c.height * scale)
        f = c.mean_focal_length() * scale
        K = np.array(
            [[f, 0, c.principal_point_x * scale], [0, f, c.principal_point_y * scale], [0, 0, 1.0]]
        )
        m = im.cam_from_world().matrix()
        pids = np.array([p.point3D_id for p in im.points2D if p.has_point3D()], dtype=np.int64)
        views.append(View.of(im.name, K, m[:, :3].copy(), m[:, 3].copy(), w, h, pids, im.camera_id))
    return views, dict(rec.cameras)


def undistort_maps(cam, view: View) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps from the working pinhole image into the area-downscaled frame.

    Both images index pixels by centre; the camera model works in continuous
    coordinates (centre +0.5), scaled by the same factor as the frame."""
    scale = view.width / cam.width
    u, v = np.meshgrid(np.arange(view.width) + 0.5, np.arange(view.height) + 0.5)
    x = (u - view.K[0, 2]) / view.K[0, 0]
    y = (v - view.K[1, 2]) / view.K[1, 1]
    img = cam.img_from_cam(np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1))
    img = img.reshape(view.height, view.width, 2) * scale - 0.5
    return img[..., 0].astype(np.float32), img[..., 1].astype(np.float32)


def load_view_image(frames_dir: Path, cam, view: View, maps) -> np.ndarray:
    """The undistorted grey frame at working resolution, float32 in [0, 255]."""
    img = cv2.imread(str(frames_dir / view.name), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(frames_dir / view.name, "cannot read the frame")
    if img.shape != (cam.height, cam.width):
        raise InputError(frames_dir / view.name, f"size {img.shape[::-1]} is not the SfM camera's")
    small = cv2.resize(img, (view.width, view.height), interpolation=cv2.INTER_AREA)
    return cv2.remap(small, maps[0], maps[1], cv2.INTER_LINEAR).astype(np.float32)


@dataclass(frozen=True)
class Roi:
    centre: np.ndarray  # (3,) SfM space
    radius: float  # SfM units
    camera_distance: float  # median camera distance to the centre


def region_of_interest(views: list[View], radius_fraction: float) -> Roi:
    centres = np.array([v.centre for v in views])
    axes = np.array([v.axis for v in views])
    centre = axes_convergence(centres, axes)
    dist = float(np.median(np.linalg.norm(centres - centre, axis=1)))
    return Roi(centre, radius_fraction * dist, dist)


def pick_references(n_views: int, n_refs: int) -> list[int]:
    if n_views <= n_refs:
        return list(range(n_views))
    return sorted({int(round(x)) for x in np.linspace(0, n_views - 1, n_refs)})


def pick_sources(views: list[View], ref: int, roi: Roi, cfg: DenseConfig) -> list[int]:
    """Neighbours whose viewing angle to the ROI centre differs by min..max degrees
    (out to `wide_max_angle_deg` where fewer than two lie within the max), nearest
    the preferred angle first, spread over both sides of the reference."""
    d = np.array([v.centre - roi.centre for v in views])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(d @ d[ref], -1, 1)))

    def within(max_deg: float) -> np.ndarray:
        ok = np.flatnonzero((ang >= cfg.min_angle_deg) & (ang <= max_deg))
        return ok[ok != ref]

    ok = within(cfg.max_angle_deg)
    if len(ok) < min(2, cfg.n_src):
        ok = within(cfg.wide_max_angle_deg)
    # Side of the reference each candidate lies on (sign along the baseline direction).
    order = ok[np.argsort(np.abs(ang[ok] - cfg.preferred_angle_deg), kind="stable")]
    if len(order) == 0:
        return []
    side_axis = d[order[0]] - d[ref]
    sides = np.sign((d[order] - d[ref]) @ side_axis)
    chosen: list[int] = []
    for want in (1, -1):  # alternate sides so that occlusions differ between neighbours
        chosen += [int(i) for i, s in zip(order, sides, strict=False) if s == want][
            : (cfg.n_src + 1) // 2
        ]
    if len(chosen) < cfg.n_src:
        chosen += [int(i) for i in order if int(i) not in chosen][: cfg.n_src - len(chosen)]
    return chosen[: cfg.n_src]


def depth_range(
    view: View,
    points3d: dict[int, np.ndarray],
    roi: Roi,
    roi_points: np.ndarray | None = None,
) -> tuple[float, float]:
    """Near and far depth for the sweep: the frame's sparse points inside the ROI;
    without enough of them, every sparse point of the ROI (`roi_points`, (N, 3) SfM
    space) that falls inside the frame, occluded or not; without those either, the
    ROI sphere along the optical axis (a wide range: coarser planes)."""
    pts = np.array([points3d[i] for i in view.point_ids if i in points3d]).reshape(-1, 3)
    if len(pts):
        pts = pts[np.linalg.norm(pts - roi.centre, axis=1) < roi.radius]
    if len(pts) < 20 and roi_points is not None and len(roi_points):
        pts = roi_points[in_frame(project(roi_points, view)[0], view)]
    if len(pts) >= 20:
        z = (pts @ view.R.T + view.t)[:, 2]
        near, far = np.percentile(z, [1, 99])
        margin = 0.1 * (far - near) + 0.02 * roi.radius
        near, far = near - margin, far + margin
    else:
        zc = (view.R @ roi.centre + view.t)[2]
        near, far = zc - roi.radius, zc + roi.radius
    near = max(near, 0.05 * roi.camera_distance)
    return float(near), float(far)


def scaled_view(view: View, factor: int) -> View:
    """`view` at 1/factor of its size (the area-downscaled image's pinhole)."""
    w, h = max(1, view.width // factor), max(1, view.height // factor)
    S = np.diag([w / view.width, h / view.height, 1.0])  # continuous coordinates scale
    return view.with_pinhole(S @ view.K, w, h)


def cropped_view(view: View, box: tuple[int, int, int, int]) -> View:
    """`view` restricted to the pixel box (x0, y0, x1, y1): the principal point moves."""
    x0, y0, x1, y1 = box
    K = view.K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return view.with_pinhole(K, x1 - x0, y1 - y0)


def mask_roi(depth: np.ndarray, view: View, roi: Roi) -> np.ndarray:
    """Zero the depths whose 3D point falls outside the ROI sphere."""
    pts = backproject(depth, view)
    out = depth.copy()
    far = np.linalg.norm(pts - roi.centre, axis=-1) > roi.radius
    out[far] = 0
    return out


def backproject(depth: np.ndarray, view: View) -> np.ndarray:
    """(H, W, 3) SfM-space points of a depth map (zeros where depth is 0)."""
    u, v = np.meshgrid(np.arange(view.width) + 0.5, np.arange(view.height) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(view.K).T
    pc = rays * depth[..., None]
    return (pc - view.t) @ view.R  # R^T (x - t), applied to row vectors
