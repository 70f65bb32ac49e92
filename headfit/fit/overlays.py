"""`headfit overlays`: the fitted mesh drawn over the sampled frames, as in the
paper's figures: the frame, the shaded mesh blended over it, and its wireframe.

The mesh (S_final in SfM space) is ray cast through the frame's own camera,
lens distortion included, at `max_side` resolution; the wireframe draws the edges
whose midpoints the cast sees (hidden edges are left out).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, load_cameras
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh
from headfit.core.render import make_scene

log = get_logger()


def render(
    scene, view: Camera, vertices: np.ndarray, faces: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shade (h, w) float in [0, 1], hit mask (h, w) and depth (h, w) of the mesh in a
    frame downscaled by `scale` (<= 1). Vertices in SfM space."""
    W, H = view.size
    w, h = max(1, round(W * scale)), max(1, round(H * scale))
    uu, vv = np.meshgrid((np.arange(w) + 0.5) / scale, (np.arange(h) + 0.5) / scale)
    rays = view.rays(np.stack([uu.ravel(), vv.ravel()], axis=1))
    ans = scene.cast(rays)
    t = ans["t_hit"].reshape(h, w)
    hit = np.isfinite(t)
    n = ans["primitive_normals"].reshape(h, w, 3)
    d = rays[:, 3:].reshape(h, w, 3)
    # Headlight shading: brightest where the surface faces the camera.
    shade = np.abs((n * d).sum(-1))
    shade = 0.25 + 0.75 * shade
    shade[~hit] = 0.0
    return shade, hit, t


def overlay(
    frame_bgr: np.ndarray,
    scene,
    view: Camera,
    vertices: np.ndarray,
    faces: np.ndarray,
    max_side: int,
) -> np.ndarray:
    """A strip [frame | shaded mesh blended | wireframe] at `max_side` long side."""
    W, H = view.size
    if frame_bgr.shape[1] != W or frame_bgr.shape[0] != H:
        raise HeadfitError(
            f"{view.name}: frame is {frame_bgr.shape[1]}x{frame_bgr.shape[0]}, camera {W}x{H}"
        )
    scale = min(1.0, max_side / max(W, H))
    shade, hit, depth = render(scene, view, vertices, faces, scale)
    h, w = shade.shape
    small = cv2.resize(frame_bgr, (w, h), interpolation=cv2.INTER_AREA)
    colour = np.array([150, 190, 235], np.float32)  # light skin tone, BGR
    solid = small.astype(np.float32)
    a = 0.65 * hit[..., None]
    solid = (1 - a) * solid + a * (shade[..., None] * colour)
    wire = small.copy()
    px = view.project(vertices)[0] * scale
    cam = view.to_camera(vertices)
    edges = np.unique(
        np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1),
        axis=0,
    )
    mid_px = 0.5 * (px[edges[:, 0]] + px[edges[:, 1]])
    mid_z = 0.5 * (
        np.linalg.norm(cam[edges[:, 0]], axis=1) + np.linalg.norm(cam[edges[:, 1]], axis=1)
    )
    ok = np.isfinite(mid_px).all(axis=1)
    iu = np.clip(mid_px[:, 0].astype(int), 0, w - 1)
    iv = np.clip(mid_px[:, 1].astype(int), 0, h - 1)
    inside = (
        ok & (mid_px[:, 0] >= 0) & (mid_px[:, 0] < w) & (mid_px[:, 1] >= 0) & (mid_px[:, 1] < h)
    )
    seen = np.zeros(len(edges), bool)
    near = depth[iv[inside], iu[inside]]
    # A midpoint is seen if the cast's hit along its pixel is no nearer than it
    # (a tolerance of 1% of the distance covers the pixel's footprint).
    seen[inside] = np.isfinite(near) & (mid_z[inside] <= near * 1.01 + 1e-12)
    lines = np.round(np.concatenate([px[edges[seen, 0]], px[edges[seen, 1]]], axis=1) * 16).astype(
        np.int32
    )
    for x0, y0, x1, y1 in lines:
        cv2.line(wire, (x0, y0), (x1, y1), (60, 230, 60), 1, cv2.LINE_AA, shift=4)
    return np.hstack([small, np.clip(solid, 0, 255).astype(np.uint8), wire])


def run(
    mesh_sfm: Path | str,
    sfm_dir: Path | str,
    frames_dir: Path | str,
    poses_json: Path | str,
    out_dir: Path | str,
    max_side: int = 960,
    threads: int = 1,
) -> list[str]:
    """`overlays/NNNN.jpg` for every sampled frame of `poses.json`."""
    verts, faces = read_mesh(mesh_sfm)
    views = load_cameras(sfm_dir)
    poses = atomic.read_json(poses_json)
    names = sorted(n for n, p in poses["frames"].items() if p.get("sampled"))
    if not names:
        raise InputError(poses_json, "no sampled frame to draw")
    scene = make_scene(verts, faces, threads)
    written = []
    with atomic.atomic_dir(out_dir) as tmp:
        for name in names:
            img = cv2.imread(str(Path(frames_dir) / name), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(Path(frames_dir) / name, "frame missing or unreadable")
            strip = overlay(img, scene, views[name], verts, faces, max_side)
            out = tmp / (Path(name).stem + ".jpg")
            if not cv2.imwrite(str(out), strip, [cv2.IMWRITE_JPEG_QUALITY, 90]):
                raise HeadfitError(f"could not write {out}")
            written.append(out.name)
    log.info("overlays: %d frames", len(written))
    return written
