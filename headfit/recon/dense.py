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
from pathlib import Path

import cv2
import numpy as np

from headfit.core.atomic import atomic_file
from headfit.core.cameras import in_frame, project
from headfit.core.errors import HeadfitError
from headfit.core.log import Progress, get_logger
from headfit.recon.views import (
    DenseConfig,
    Roi,
    View,
    cropped_view,
    depth_range,
    load_view_image,
    mask_roi,
    pick_references,
    pick_sources,
    region_of_interest,
    scaled_view,
    undistort_maps,
    views_from_model,
)

log = get_logger()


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
    uv = project(roi_points, view)[0]
    inside = in_frame(uv, view)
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
