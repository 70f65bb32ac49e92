"""LiDAR evaluation (Table 4): a depth recording fused into G_lidar, and a fitted
head registered to it.

- `lidar_surface`: the recording's depth frames (aligned to colour) are chained by
  frame-to-frame point-to-plane ICP (Open3D) and fused with a TSDF into G_lidar,
  in the first camera's frame, metres. The largest
  connected component is kept (the head, neck and shoulders).
- `register`: a fitted head (model space, mm) mapped onto G_lidar by a similarity:
  coarse from the 68 landmarks (dlib on the recording's most frontal colour frame,
  lifted to 3D by its depth), then ICP with scale on the head (face and scalp)
  against G_lidar's surface, trimmed at 3 times the median distance.
- `lidar_metrics`: the scalp's Chamfer distance to G_lidar (vertex to vertex, as in
  the paper, and point to surface) in mm with the head width normalised to 160 mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity, axes_convergence, camera_centres, umeyama
from headfit.core.log import get_logger

log = get_logger()

# Frame-to-frame ICP, coarse to fine: (voxel of the clouds, correspondence distance), m
ICP_LEVELS = ((0.009, 0.03), (0.005, 0.01), (0.003, 0.004))


@dataclass
class LidarSurface:
    vertices: np.ndarray  # (N, 3) metres, first camera's frame
    faces: np.ndarray
    cam_from_world: list[np.ndarray]  # per frame (4, 4), world = first camera
    color: list[np.ndarray]
    depth_m: list[np.ndarray]
    K: np.ndarray  # (3, 3) Open3D/RealSense convention (pixel centres at integers)


def lidar_surface(
    path: Path | str,
    voxel_m: float = 0.002,
    depth_max_m: float = 1.2,
    min_weight: float = 2.0,
    roi_m: float = 0.25,
) -> LidarSurface:
    import open3d as o3d

    from headfit.capture.realsense import read_recording
    from headfit.recon.tsdf import fuse

    rec = read_recording(path, align=True)
    intr = rec.depth_intrinsics
    K = intr.K
    if not rec.color:
        raise HeadfitError(f"{path}: the recording has no colour stream (landmarks need it)")

    def cloud(i: int):
        d = rec.depth_m[i]
        v, u = np.nonzero((d > 0) & (d < depth_max_m))
        z = d[v, u].astype(np.float64)
        p = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        # one cloud per ICP level, coarse first: the coarse levels only need to bring
        # the fine one within its reach, on a fraction of the points
        levels = []
        for voxel, _ in ICP_LEVELS:
            c = pc.voxel_down_sample(voxel)
            c.estimate_normals(
                o3d.geometry.KDTreeSearchParamHybrid(radius=max(0.01, 3 * voxel), max_nn=30)
            )
            levels.append(c)
        return levels

    # Frame-to-frame point-to-plane ICP, coarse to fine, started from the previous
    # step's motion (a capture moves smoothly): on the synthetic arc it drifts 4 mm
    # over 140 degrees, where RGB-D odometry lost the large steps.
    # Open3D's ICP sums its normal equations over threads in a run-dependent order
    # (and takes every core, whatever OMP_NUM_THREADS says): one thread makes the
    # poses, and so the evaluation, the same in every run. The frames are small.
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        poses = _track(rec, cloud, depth_max_m, path)
    finally:
        o3d.utility.set_max_threads(threads)
    frames = (
        (
            np.where(rec.depth_m[i] < depth_max_m, rec.depth_m[i], 0),
            np.asarray(rec.color[i], np.float32).mean(axis=2) / 255.0,
            K,
            poses[i],
        )
        for i in range(len(poses))
    )
    v, f = fuse(frames, voxel_m, 4.0, depth_max_m, min_weight)
    return _head_part(v, f, poses, rec, K, roi_m, path)


def _track(rec, cloud, depth_max_m: float, path) -> list[np.ndarray]:
    """cam_from_world of every frame (the first frame's camera is the world)."""
    import open3d as o3d

    poses = [np.eye(4)]
    delta = np.eye(4)
    prev = cloud(0)
    estimate = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    for i in range(1, len(rec.depth_m)):
        cur = cloud(i)
        if len(cur[-1].points) < 500 or len(prev[-1].points) < 500:
            raise HeadfitError(f"{path}: frame {i} has too few depth points within {depth_max_m} m")
        T = delta
        for (_, dist), a, b in zip(ICP_LEVELS, prev, cur, strict=True):
            res = o3d.pipelines.registration.registration_icp(a, b, dist, T, estimate)
            T = res.transformation
        if res.fitness < 0.3:
            raise HeadfitError(f"{path}: ICP lost track at frame {i} (overlap {res.fitness:.2f})")
        delta = T
        poses.append(T @ poses[-1])  # T maps frame i-1's points into frame i
        prev = cur
    return poses


def _head_part(v, f, poses, rec, K, roi_m: float, path) -> LidarSurface:
    from headfit.recon.mesh import MeshConfig, filter_mesh

    # The subject is where the cameras' axes converge (the recording orbits the
    # head): keep what lies within `roi_m` of it, then its largest component.
    R = np.array([p[:3, :3] for p in poses])
    centres = camera_centres(np.array(poses))
    centre = axes_convergence(centres, R[:, 2, :]) if len(poses) > 2 else centres[0] + R[0, 2] * 0.5
    near = np.linalg.norm(v - centre, axis=1) <= roi_m
    f = f[near[f].all(axis=1)]
    if len(f) < 1000:
        raise HeadfitError(
            f"{path}: the fused LiDAR surface near the head is empty ({len(f)} faces)"
        )
    v, f, _ = filter_mesh(v, f, MeshConfig(smooth_iterations=0))
    log.info("lidar: %d frames fused into %d faces", len(poses), len(f))
    return LidarSurface(v, f, poses, rec.color, rec.depth_m, K)


def lidar_landmarks(surface: LidarSurface) -> np.ndarray:
    """The 68 landmarks in G_lidar's frame (metres; NaN where the depth has none),
    from the colour frame where dlib's face scores highest."""
    from headfit.core.dlib_face import detect_faces

    best = None
    # At arm's length a face spans well over the HOG window's 80 px in a 640x480
    # frame, so the detector runs on the frames as they are (4x fewer pixels than
    # upsampled); a recording from further away gets the upsampled pass.
    for upsample in (0, 1):
        for i, img in enumerate(surface.color):
            for face in detect_faces(img, upsample=upsample):
                # The detector's score: highest on the most frontal view (HOG boxes
                # of neighbouring views have the same size).
                if best is None or face.score > best[0]:
                    best = (face.score, i, face)
        if best is not None:
            break
    if best is None:
        raise HeadfitError("lidar: no face found in any colour frame of the recording")
    _, i, face = best
    px = face.points - 0.5  # RealSense pixel centres are at integers
    d = surface.depth_m[i]
    h, w = d.shape
    out = np.full((68, 3), np.nan)
    for k, (u, v) in enumerate(px):
        iu, iv = int(round(u)), int(round(v))
        win = d[max(0, iv - 2) : iv + 3, max(0, iu - 2) : iu + 3]
        z = np.median(win[win > 0]) if (win > 0).any() else 0.0
        if z > 0 and 0 <= iu < w and 0 <= iv < h:
            x = (u - surface.K[0, 2]) / surface.K[0, 0] * z
            y = (v - surface.K[1, 2]) / surface.K[1, 1] * z
            cw = surface.cam_from_world[i]
            out[k] = cw[:3, :3].T @ (np.array([x, y, z]) - cw[:3, 3])
    # A landmark on the face's outline can take the background's depth: drop depths
    # far from the face's.
    z = np.linalg.norm(
        out - surface.cam_from_world[i][:3, :3].T @ -surface.cam_from_world[i][:3, 3], axis=1
    )
    out[np.abs(z - np.nanmedian(z)) > 0.08] = np.nan
    return out


def register(
    model,
    vertices_mm: np.ndarray,
    surface: LidarSurface,
    landmarks_lidar: np.ndarray,
    iterations: int = 30,
    max_mm: float = 10.0,
) -> Similarity:
    """Similarity model space (mm) -> G_lidar (m): landmarks, then trimmed ICP with scale."""

    from headfit.models.model import NON_JAWLINE

    lm = model.landmarks(vertices_mm)
    ok = np.zeros(68, bool)
    ok[NON_JAWLINE] = True
    ok &= np.isfinite(landmarks_lidar).all(axis=1)
    if ok.sum() < 6:
        raise HeadfitError(f"lidar: only {int(ok.sum())} landmarks have depth (need 6)")
    T = umeyama(lm[ok], landmarks_lidar[ok])
    err = np.linalg.norm(T.apply(lm) - landmarks_lidar, axis=1)
    ok &= err <= 3.0 * np.nanmedian(err[ok])
    T = umeyama(lm[ok], landmarks_lidar[ok])
    # ICP from G_lidar to the model: every surface point the LiDAR saw has a model
    # point, while parts it did not see (the back of the head, past the arc) pull
    # nothing. Points nearest the model's neck (the torso joins there) are left out.
    neck_face = model.regions["neck"][model.faces].any(axis=1)
    # The head's sphere, fixed by the landmark alignment (growing it with the scale
    # would let the shoulders in and the scale run away).
    centre = T.apply(vertices_mm).mean(axis=0)
    q = surface.vertices[
        np.linalg.norm(surface.vertices - centre, axis=1)
        <= 0.6 * np.ptp(vertices_mm, axis=0).max() * T.s
    ]
    for _ in range(iterations):
        moved = T.apply(vertices_mm)
        from headfit.core.render import make_scene

        scene = make_scene(moved, model.faces, threads=1)
        ans = scene.closest_points(q)
        p = ans["points"].astype(np.float64)
        tri = ans["primitive_ids"]
        d = np.linalg.norm(p - q, axis=1)
        keep = ~neck_face[tri]
        keep &= d <= min(3.0 * np.median(d[keep]), max_mm * T.s)
        if keep.sum() < 100:
            raise HeadfitError("lidar: the registration found too few head points")
        T_new = umeyama(T.inverse().apply(p[keep]), q[keep])
        step = np.abs(T_new.matrix - T.matrix).max()
        T = T_new
        if step < 1e-9:
            break
    return T


def lidar_metrics(
    model, vertices_mm: np.ndarray, T: Similarity, surface: LidarSurface
) -> dict[str, float]:
    from headfit.evaluate.distances import HEAD_WIDTH_MM, chamfer_to_vertices, point_to_surface
    from headfit.models.measures import head_measures

    v = T.apply(vertices_mm)
    scalp = model.regions["scalp_top"]
    norm = HEAD_WIDTH_MM / (T.s * head_measures(model, vertices_mm)["breadth_mm"])
    return {
        "chamfer_mm": chamfer_to_vertices(v[scalp], surface.vertices) * norm,
        "surface_mm": float(point_to_surface(v[scalp], surface.vertices, surface.faces).mean())
        * norm,
        "scale_m_per_mm": T.s,
    }
