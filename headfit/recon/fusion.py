"""The depth maps checked against each other and fused into one surface: the
consistency filter, then screened Poisson over the kept samples (or a TSDF). SfM
space; voxels in units of the head's region of interest."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from headfit.core.cameras import in_frame, project
from headfit.core.log import get_logger
from headfit.recon.views import (
    DenseConfig,
    Roi,
    View,
    backproject,
)

log = get_logger()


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
            vo = views[o]
            uv, z = project(pts[todo], vo)
            front = np.flatnonzero(in_frame(uv, vo))
            z, uv = z[front], uv[front]
            flat = uv[:, 1].astype(np.int64) * vo.width + uv[:, 0].astype(np.int64)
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
