"""Dense reconstruction: depth maps, their consistency filter, TSDF fusion into a mesh.

Depth maps come from COLMAP's PatchMatch stereo when pycolmap has CUDA
(pycolmap-cuda12; `dense_cuda.py`), otherwise from our own CPU multi-view plane
sweep (PyPI's pycolmap has no CUDA).

CPU plane sweep, per reference frame:
1. undistort the frame to a pinhole image of `work_max_side` px (area-downscaled);
2. fronto-parallel planes uniform in inverse depth between the depths of the sparse
   points seen by the frame inside the region of interest (ROI: a sphere around the
   point where the camera axes converge, i.e. the head the camera orbits);
3. for each plane, warp `n_src` neighbour frames by the plane's homography and score
   them with windowed NCC; the per-pixel cost is the mean of the best half of the
   neighbours' costs (a neighbour that sees an occluder does not count);
4. winner-take-all, then a parabola through the three costs around the minimum for
   sub-plane depth; drop pixels with low NCC, no texture or outside the ROI.
Then every depth map is checked against the others (a depth must agree with at
least `min_consistent` other maps within `consistency_rel`), and the survivors are
fused with Open3D's tensor VoxelBlockGrid TSDF into `mesh_raw.ply`.

Depth maps are written one file per reference frame as they finish
(`depth/NNNN.npz`): a rerun skips those, so a killed run resumes.

Frames and units: depths and meshes are in SfM space (COLMAP's world frame and
unit); image coordinates put pixel centres at +0.5 (COLMAP's SfM convention); OpenCV
warps index pixels by their centres, hence the 0.5 shifts below.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.atomic import atomic_file
from headfit.core.errors import HeadfitError, InputError
from headfit.core.geometry import axes_convergence
from headfit.core.log import Progress, get_logger
from headfit.recon.hull import HullConfig

log = get_logger()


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


# -- cameras ----------------------------------------------------------------------------
@dataclass
class View:
    """One registered frame at working resolution, undistorted (pinhole)."""

    name: str
    K: np.ndarray  # (3, 3) pixels at working resolution, centres at +0.5
    R: np.ndarray  # (3, 3) cam_from_world rotation, SfM space
    t: np.ndarray  # (3,) SfM units
    width: int
    height: int
    point_ids: np.ndarray  # 3D point ids this frame observes
    camera_id: int = 0  # the SfM camera (frames of several sizes have several)

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def axis(self) -> np.ndarray:
        return self.R[2]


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
        views.append(View(im.name, K, m[:, :3].copy(), m[:, 3].copy(), w, h, pids, im.camera_id))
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


# -- region of interest and neighbours ----------------------------------------------------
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
        pts = roi_points[project(roi_points, view)[2]]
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


# -- plane sweep ------------------------------------------------------------------------
def _box(img: np.ndarray, w: int) -> np.ndarray:
    return cv2.boxFilter(img, cv2.CV_32F, (w, w), borderType=cv2.BORDER_REFLECT)


def _window_stats(img: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and grey-level variance of `img` in each w x w window."""
    mu = _box(img, w)
    return mu, np.maximum(_box(img * img, w) - mu * mu, 0)


def _shift(H: np.ndarray) -> np.ndarray:
    """A homography between +0.5-centred coordinates, re-expressed on pixel indices."""
    T = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    Ti = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
    return Ti @ H @ T


def mean_of_smallest(costs: list[np.ndarray], k: int) -> np.ndarray:
    """Per pixel, the mean of the `k` smallest of `costs` (arrays of one shape).

    An odd-even transposition network of elementwise min/max: np.partition along a
    short first axis walks the arrays pixel by pixel and costs ten times more."""
    vals = list(costs)
    n = len(vals)
    if k >= n:
        return np.mean(vals, axis=0, dtype=np.float32)
    for rnd in range(n):
        for i in range(rnd % 2, n - 1, 2):
            lo = np.minimum(vals[i], vals[i + 1])
            vals[i + 1] = np.maximum(vals[i], vals[i + 1])
            vals[i] = lo
    out = vals[0].copy()
    for v in vals[1:k]:
        out += v
    return out / np.float32(k) if k > 1 else out


def plane_sweep(
    ref: View,
    ref_img: np.ndarray,
    srcs: list[tuple[View, np.ndarray]],
    near: float,
    far: float,
    cfg: DenseConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (SfM units, 0 = none) and best NCC per pixel of the reference frame."""
    w = cfg.window
    h_, w_ = ref_img.shape
    mu_r, var_r = _window_stats(ref_img, w)
    sd_r = np.sqrt(var_r)
    Kr_inv = np.linalg.inv(ref.K)
    rel = []
    max_base = 0.0
    for src, img in srcs:
        R = src.R @ ref.R.T
        t = src.t - R @ ref.t
        rel.append((src, img, R, t))
        max_base = max(max_base, float(np.linalg.norm(t)))
    f = ref.K[0, 0]
    span_px = f * max_base * (1 / near - 1 / far)
    n_planes = int(np.clip(math.ceil(span_px / cfg.plane_step_px), 16, cfg.max_planes))
    inv_d = np.linspace(1 / near, 1 / far, n_planes)
    n_keep = max(1, (len(srcs) + 1) // 2)
    cost = np.empty((n_planes, h_, w_), np.float32)
    e3 = np.array([0.0, 0.0, 1.0])
    for k, inv in enumerate(inv_d):
        per_src = []
        for src, img, R, t in rel:
            H = src.K @ (R + np.outer(t, e3) * inv) @ Kr_inv  # ref pixel -> src pixel
            warped = cv2.warpPerspective(
                img,
                _shift(H),
                (w_, h_),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=-1000.0,
            )
            # in place where it can be: the allocations cost as much as the arithmetic
            mu_s = _box(warped, w)
            var_s = _box(warped * warped, w)
            var_s -= mu_s * mu_s
            np.maximum(var_s, 0, out=var_s)
            cov = _box(np.multiply(warped, ref_img, out=warped), w)
            cov -= np.multiply(mu_s, mu_r, out=mu_s)
            var_s *= var_r
            var_s += 1e-6
            cov /= np.sqrt(var_s, out=var_s)  # the NCC
            # Out-of-image samples (-1000) make var_s huge: NCC ~ 0, cost ~ 1.
            np.clip(cov, -1, 1, out=cov)
            per_src.append(np.subtract(1.0, cov, out=cov))
        cost[k] = mean_of_smallest(per_src, n_keep)
    best = np.argmin(cost, axis=0)
    rows, cols = np.indices(best.shape)
    c0 = cost[best, rows, cols]
    inner = (best > 0) & (best < n_planes - 1)
    bm, bp = np.clip(best - 1, 0, n_planes - 1), np.clip(best + 1, 0, n_planes - 1)
    cm, cp = cost[bm, rows, cols], cost[bp, rows, cols]
    denom = cm - 2 * c0 + cp
    offset = np.where(inner & (denom > 1e-6), 0.5 * (cm - cp) / np.maximum(denom, 1e-6), 0.0)
    step = inv_d[1] - inv_d[0]
    inv_best = inv_d[best] + np.clip(offset, -0.5, 0.5) * step
    depth = (1.0 / inv_best).astype(np.float32)
    ncc = 1.0 - c0
    valid = inner & (ncc >= cfg.min_ncc) & (sd_r >= cfg.min_texture)
    depth[~valid] = 0
    return depth, ncc.astype(np.float32)


def scaled_view(view: View, factor: int) -> View:
    """`view` at 1/factor of its size (the area-downscaled image's pinhole)."""
    w, h = max(1, view.width // factor), max(1, view.height // factor)
    S = np.diag([w / view.width, h / view.height, 1.0])  # continuous coordinates scale
    return replace(view, K=S @ view.K, width=w, height=h)


def multiscale_sweep(
    ref: View,
    ref_img: np.ndarray,
    srcs: list[tuple[View, np.ndarray]],
    near: float,
    far: float,
    cfg: DenseConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """`plane_sweep` at full size, then at each coarse level (1/2, 1/4, ...) for the
    pixels it dropped for want of texture and that still have no depth: each coarse
    depth fills the full-size pixels it covers (nearest neighbour), so smooth
    surfaces the fine window saw no texture on get the coarser estimate (checked for
    consistency with the other maps as every depth is)."""
    depth, ncc = plane_sweep(ref, ref_img, srcs, near, far, cfg)
    if cfg.coarse_levels == 0:
        return depth, ncc
    # only pixels the full-size sweep dropped for want of texture: one dropped for a
    # poor match (an occlusion, a grazing view) has no better coarse depth
    bare = np.sqrt(_window_stats(ref_img, cfg.window)[1]) < cfg.min_texture
    for level in range(1, cfg.coarse_levels + 1):
        if not (depth == 0).any():
            break
        f = 2**level
        rv = scaled_view(ref, f)

        def down(v: View, img: np.ndarray, f: int = f) -> tuple[View, np.ndarray]:
            sv = scaled_view(v, f)
            return sv, cv2.resize(img, (sv.width, sv.height), interpolation=cv2.INTER_AREA)

        dc, nc = plane_sweep(
            rv, down(ref, ref_img)[1], [down(v, img) for v, img in srcs], near, far, cfg
        )
        size = (ref.width, ref.height)
        up_d = cv2.resize(dc, size, interpolation=cv2.INTER_NEAREST)
        up_n = cv2.resize(nc, size, interpolation=cv2.INTER_NEAREST)
        fill = (depth == 0) & (up_d > 0) & bare
        depth[fill] = up_d[fill]
        ncc[fill] = up_n[fill]
    return depth, ncc


def sweep_window(
    view: View, roi_points: np.ndarray, margin: float, window: int
) -> tuple[int, int, int, int] | None:
    """The box (x0, y0, x1, y1; work pixels, end exclusive) of `view` the sweep needs:
    the middle 96% of the ROI's sparse points (`roi_points`, (N, 3) SfM space,
    occluded or not) as they project, grown by `margin` of its longer side and by the
    NCC window. None (the whole frame) for a negative margin, fewer than 20 points in
    the frame, or a box that is most of the frame anyway."""
    if margin < 0 or len(roi_points) == 0:
        return None
    uv, _, inside = project(roi_points, view)
    if inside.sum() < 20:
        return None
    lo, hi = np.percentile(uv[inside], [2, 98], axis=0)
    grow = margin * float((hi - lo).max()) + window
    x0, y0 = (max(0, int(math.floor(c - grow))) for c in lo)
    x1 = min(view.width, int(math.ceil(hi[0] + grow)))
    y1 = min(view.height, int(math.ceil(hi[1] + grow)))
    if (x1 - x0) * (y1 - y0) > 0.9 * view.width * view.height:
        return None
    return x0, y0, x1, y1


def cropped_view(view: View, box: tuple[int, int, int, int]) -> View:
    """`view` restricted to the pixel box (x0, y0, x1, y1): the principal point moves."""
    x0, y0, x1, y1 = box
    K = view.K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return replace(view, K=K, width=x1 - x0, height=y1 - y0)


def mask_roi(depth: np.ndarray, view: View, roi: Roi) -> np.ndarray:
    """Zero the depths whose 3D point falls outside the ROI sphere."""
    pts = backproject(depth, view)
    out = depth.copy()
    far = np.linalg.norm(pts - roi.centre, axis=-1) > roi.radius
    out[far] = 0
    return out


def project(points: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SfM-space points (N, 3) in `view`: pixel coordinates (N, 2, centres at +0.5),
    depth (N,) and whether they land inside the frame in front of the camera."""
    pc = points @ view.R.T + view.t
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[:, :2] / z[:, None] * [view.K[0, 0], view.K[1, 1]] + [view.K[0, 2], view.K[1, 2]]
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < view.width)
    inside &= (uv[:, 1] >= 0) & (uv[:, 1] < view.height)
    return uv, z, inside


def backproject(depth: np.ndarray, view: View) -> np.ndarray:
    """(H, W, 3) SfM-space points of a depth map (zeros where depth is 0)."""
    u, v = np.meshgrid(np.arange(view.width) + 0.5, np.arange(view.height) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(view.K).T
    pc = rays * depth[..., None]
    return (pc - view.t) @ view.R  # R^T (x - t), applied to row vectors


# -- consistency filter and fusion --------------------------------------------------------
def consistency_filter(
    depths: dict[int, np.ndarray], views: list[View], roi: Roi, cfg: DenseConfig
) -> dict[int, np.ndarray]:
    """Keep a depth only where `min_consistent` other maps see the same surface.
    Each map is checked on its own (on `cfg.threads` threads): the result does not
    depend on the thread count."""
    refs = sorted(depths)
    d_dirs = {
        r: (views[r].centre - roi.centre) / np.linalg.norm(views[r].centre - roi.centre)
        for r in refs
    }

    def check(r: int) -> np.ndarray:
        d = depths[r]
        has = d.ravel() > 0
        pts = backproject(d, views[r]).reshape(-1, 3)[has]
        count = np.zeros(len(pts), np.int32)
        others = [o for o in refs if o != r]
        ang = np.degrees(np.arccos(np.clip([d_dirs[r] @ d_dirs[o] for o in others], -1, 1)))
        # nearest views first, and a point leaves the check once enough maps agree
        # with it (its count is then past the bar; the kept set is the same)
        todo = np.arange(len(pts))
        for o in [
            others[i] for i in np.argsort(ang, kind="stable") if ang[i] <= 2 * cfg.max_angle_deg
        ]:
            if not len(todo):
                break
            # `project`, on the points that land in front of the camera only
            vo = views[o]
            pc = pts[todo] @ vo.R.T + vo.t
            front = np.flatnonzero(pc[:, 2] > 0)
            pc = pc[front]
            z = pc[:, 2]
            u = pc[:, 0] / z * vo.K[0, 0] + vo.K[0, 2]
            v = pc[:, 1] / z * vo.K[1, 1] + vo.K[1, 2]
            inside = (u >= 0) & (u < vo.width) & (v >= 0) & (v < vo.height)
            front, z = front[inside], z[inside]
            flat = v[inside].astype(np.int64) * vo.width + u[inside].astype(np.int64)
            zo = depths[o].ravel()[flat]
            ok = (zo > 0) & (np.abs(zo - z) <= cfg.consistency_rel * z)
            count[todo[front[ok]]] += 1
            todo = todo[count[todo] < cfg.min_consistent]
        keep = np.zeros(has.shape, bool)
        keep[np.flatnonzero(has)] = count >= cfg.min_consistent
        return np.where(keep.reshape(d.shape), d, 0).astype(np.float32)

    with ThreadPoolExecutor(max_workers=max(1, cfg.threads)) as pool:
        return dict(zip(refs, pool.map(check, refs), strict=True))


def fuse_tsdf(
    depths: dict[int, np.ndarray],
    images: dict[int, np.ndarray],
    views: list[View],
    roi: Roi,
    cfg: DenseConfig,
):
    """TSDF-fuse the filtered depth maps: (vertices, faces) in SfM space."""
    from headfit.recon.tsdf import fuse

    def frames():
        for r in sorted(depths):
            v = views[r]
            # Open3D's pinhole model puts pixel centres at integer coordinates.
            K = v.K.copy()
            K[0, 2] -= 0.5
            K[1, 2] -= 0.5
            extr = np.vstack([np.c_[v.R, v.t], [0, 0, 0, 1]])
            yield depths[r], images[r] / 255.0, K, extr

    return fuse(
        frames(),
        voxel=cfg.voxel_rel * roi.camera_distance,
        trunc_voxels=cfg.trunc_voxels,
        depth_max=roi.camera_distance + 1.2 * roi.radius,
        min_weight=cfg.min_weight,
    )


def oriented_samples(
    depths: dict[int, np.ndarray], views: list[View]
) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """SfM-space points (N, 3) of the depth maps' samples with unit normals (N, 3)
    from each map's own gradients (central differences), turned towards the frame's
    camera, and per map the mask of the samples used (those with four neighbours)."""
    pts, nrm, used = [], [], {}
    for r in sorted(depths):
        d, v = depths[r], views[r]
        P = backproject(d, v)
        ok = d > 0
        inner = np.zeros_like(ok)
        inner[1:-1, 1:-1] = ok[1:-1, 1:-1] & ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1]
        inner[1:-1, 1:-1] &= ok[:-2, 1:-1]
        dx = P[1:-1, 2:] - P[1:-1, :-2]
        dy = P[2:, 1:-1] - P[:-2, 1:-1]
        n = np.zeros_like(P)
        n[1:-1, 1:-1] = np.cross(dx, dy)
        n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-30
        flip = ((v.centre - P) * n).sum(-1) < 0
        n[flip] *= -1
        pts.append(P[inner])
        nrm.append(n[inner])
        used[r] = inner
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), used
    return np.concatenate(pts), np.concatenate(nrm), used


def voxel_average(
    points: np.ndarray, normals: np.ndarray, values: np.ndarray, voxel: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sample per occupied voxel: the mean point, the normalised mean normal and
    the mean value (N,), in voxel order (deterministic, unlike a hash map's)."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inv, count = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    p = np.zeros((len(count), 3))
    n = np.zeros((len(count), 3))
    np.add.at(p, inv, points)
    np.add.at(n, inv, normals)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
    return p / count[:, None], n, np.bincount(inv, weights=values) / count


MAX_POISSON_DEPTH = 12  # the schema's bound on poisson_depth: 4096 cells a side


def poisson_grid(points: np.ndarray, voxel: float, cfg: DenseConfig) -> tuple[int, float]:
    """Octree depth and box scale (Open3D's `depth` and `scale`: the cube is `scale`
    times the samples' box) whose finest cells are `poisson_leaf_voxels` fusion voxels
    (`points` (N, 3) and `voxel` in SfM units). Samples spread so far that this takes
    a depth over 12 (strays far from the head) get depth 12 over their box, coarser
    cells than asked; so do `poisson_leaf_voxels: 0` (at `poisson_depth`) and samples
    that span nothing."""
    extent = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    if cfg.poisson_leaf_voxels <= 0 or extent <= 0 or voxel <= 0:
        return cfg.poisson_depth, 1.1  # Open3D's default box: 1.1 x the samples'
    leaf = cfg.poisson_leaf_voxels * voxel
    # the cube of side 2^depth leaves: at least the samples' box, grown by 10%
    depth = max(cfg.poisson_depth, math.ceil(math.log2(1.1 * extent / leaf)))
    if depth > MAX_POISSON_DEPTH:
        log.warning(
            "dense: the depth samples span %.3g SfM units, %.0f cells of %.2f voxels: "
            "Poisson at depth %d over their box, coarser cells",
            extent,
            extent / leaf,
            cfg.poisson_leaf_voxels,
            MAX_POISSON_DEPTH,
        )
        return MAX_POISSON_DEPTH, 1.1
    return depth, 2.0**depth * leaf / extent


def fuse_poisson(
    points: np.ndarray, normals: np.ndarray, voxel: float, cfg: DenseConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Screened Poisson surface (Open3D, one thread: several change the result from
    run to run) through oriented samples (SfM space), with the faces further than
    `trim_voxels` voxels from every sample removed: holes narrower than about twice
    that are closed, open regions (the room, the cut below the torso) stay open.
    (vertices, faces) in SfM space, in canonical order."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    from headfit.recon.tsdf import canonical_order

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    depth, scale = poisson_grid(points, voxel, cfg)
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pc, depth=depth, scale=scale, n_threads=1
    )
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if not len(F):
        return V, F
    dist, _ = cKDTree(points).query(V, distance_upper_bound=cfg.trim_voxels * voxel)
    F = F[np.isfinite(dist)[F].all(axis=1)]
    used, inv = np.unique(F, return_inverse=True)
    return canonical_order(V[used], inv.reshape(-1, 3))


def _depth_file(out_dir: Path, name: str) -> Path:
    return out_dir / "depth" / (Path(name).stem + ".npz")


def save_depth(path: Path, depth: np.ndarray, ncc: np.ndarray, view: View) -> None:
    with atomic_file(path, ".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, depth=depth, ncc=ncc.astype(np.float16), K=view.K, R=view.R, t=view.t
            )


# The options a depth map depends on: maps computed under others are not resumed.
DEPTH_OPTIONS = (
    "work_max_side",
    "n_refs",
    "n_src",
    "min_angle_deg",
    "max_angle_deg",
    "wide_max_angle_deg",
    "preferred_angle_deg",
    "max_planes",
    "plane_step_px",
    "window",
    "min_ncc",
    "min_texture",
    "coarse_levels",
    "roi_radius",
    "crop_margin",
)


def _forget_stale_maps(depth_dir: Path, cfg: DenseConfig) -> None:
    """Delete the depth maps of `depth_dir` unless `options.json` there says they were
    computed with this config's DEPTH_OPTIONS, then record those: a rerun after a
    change of options computes the maps anew instead of resuming stale ones."""
    import json

    want = {k: getattr(cfg, k) for k in DEPTH_OPTIONS}
    record = depth_dir / "options.json"
    if depth_dir.is_dir():
        try:
            have = json.loads(record.read_text()) if record.is_file() else None
        except json.JSONDecodeError:
            have = None
        if have != want:
            stale = sorted(depth_dir.glob("*.npz"))
            if stale:
                log.info("dense: %d depth maps of other options discarded", len(stale))
            for f in stale:
                f.unlink()
    depth_dir.mkdir(parents=True, exist_ok=True)
    with atomic_file(record, ".json") as tmp:
        Path(tmp).write_text(json.dumps(want, sort_keys=True))


def _load_fresh(path: Path, view: View) -> np.ndarray | None:
    """The saved depth map of `view`, or None when there is none or it was computed
    for another camera (a rerun of SfM moves the frames: the map is stale)."""
    if not path.is_file():
        return None
    with np.load(path) as z:
        if z["depth"].shape != (view.height, view.width):
            return None
        if all(np.allclose(z[k], getattr(view, k)) for k in ("K", "R", "t")):
            return z["depth"]
    return None


def compute_depth_maps(
    frames_dir: Path, out_dir: Path, rec, cfg: DenseConfig
) -> tuple[list[View], Roi, dict[int, np.ndarray], dict[int, np.ndarray], int]:
    """Plane-sweep depth maps for the reference frames (resuming finished ones)."""
    views, cams = views_from_model(rec, cfg.work_max_side)
    if len(views) < 3:
        raise HeadfitError(f"{frames_dir}: {len(views)} registered frames, dense needs 3")
    roi = region_of_interest(views, cfg.roi_radius)
    points3d = {int(i): np.asarray(p.xyz) for i, p in rec.points3D.items()}
    xyz = np.array(list(points3d.values())).reshape(-1, 3)
    roi_points = xyz[np.linalg.norm(xyz - roi.centre, axis=1) < roi.radius]
    refs = pick_references(len(views), cfg.n_refs)
    maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per camera
    cache: dict[int, np.ndarray] = {}

    def image(i: int) -> np.ndarray:
        if i not in cache:
            cam = cams[views[i].camera_id]
            if views[i].camera_id not in maps:
                maps[views[i].camera_id] = undistort_maps(cam, views[i])
            cache[i] = load_view_image(frames_dir, cam, views[i], maps[views[i].camera_id])
        return cache[i]

    plan = {r: pick_sources(views, r, roi, cfg) for r in refs}
    for r in plan:  # load images up front: the threads below only read the cache
        image(r)
        for s in plan[r]:
            image(s)

    def one(r: int) -> np.ndarray:
        path = _depth_file(out_dir, views[r].name)
        if r in done:
            return done[r]
        try:
            return _compute(r, path)
        finally:
            progress.step()

    def _compute(r: int, path: Path) -> np.ndarray:
        srcs = plan[r]
        if not srcs:
            log.warning("dense: %s has no neighbour in range; skipped", views[r].name)
            return np.zeros((views[r].height, views[r].width), np.float32)
        near, far = depth_range(views[r], points3d, roi, roi_points)
        srcs_img = [(views[s], image(s)) for s in srcs]
        box = sweep_window(views[r], roi_points, cfg.crop_margin, cfg.window)
        if box is None:
            depth, ncc = multiscale_sweep(views[r], image(r), srcs_img, near, far, cfg)
        else:
            x0, y0, x1, y1 = box
            depth = np.zeros((views[r].height, views[r].width), np.float32)
            ncc = np.zeros_like(depth)
            depth[y0:y1, x0:x1], ncc[y0:y1, x0:x1] = multiscale_sweep(
                cropped_view(views[r], box),
                np.ascontiguousarray(image(r)[y0:y1, x0:x1]),
                srcs_img,
                near,
                far,
                cfg,
            )
        depth = mask_roi(depth, views[r], roi)
        save_depth(path, depth, ncc, views[r])
        return depth

    _forget_stale_maps(out_dir / "depth", cfg)
    done = {
        r: d
        for r in refs
        if (d := _load_fresh(_depth_file(out_dir, views[r].name), views[r])) is not None
    }
    computed = len(refs) - len(done)
    log.info(
        "dense: %d reference frames (%d to compute), ROI radius %.3g",
        len(refs),
        computed,
        roi.radius,
    )
    (out_dir / "depth").mkdir(parents=True, exist_ok=True)
    progress = Progress("dense: depth maps", computed)
    cv2.setNumThreads(1)  # parallel over frames instead
    with ThreadPoolExecutor(max_workers=max(1, cfg.threads)) as pool:
        depths = dict(zip(refs, pool.map(one, refs), strict=False))
    images = {r: image(r) for r in refs}
    return views, roi, depths, images, computed
