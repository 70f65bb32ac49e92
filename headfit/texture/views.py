"""What each frame sees of the fitted head: the frames' poses and cameras
(`fit/poses.json`), the texels' points on S_outer or on G along their normals, the
visibility against depth maps of S_outer, and the frames' colours at those points.
Model space in mm; pixels in COLMAP's convention (centres at +0.5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, project
from headfit.core.errors import InputError
from headfit.core.meshio import read_mesh
from headfit.core.render import make_scene
from headfit.texture.config import TextureConfig


def colmap_camera(spec: dict):
    import pycolmap

    return pycolmap.Camera(
        model=spec["model"],
        width=int(spec["width"]),
        height=int(spec["height"]),
        params=[float(x) for x in spec["params"]],
    )


def load_poses(poses_json: Path | str) -> list[Camera]:
    """Every frame of `poses.json` as a `Camera` in model space: `model_to_camera`
    is a rotation times the model-to-SfM scale, so the camera frame is taken in mm
    (divided by that scale), which leaves every pixel where it was."""
    data = atomic.read_json(poses_json)
    frames = data.get("frames")
    if not frames:
        raise InputError(poses_json, "no frame poses")
    cams: dict[str, Any] = {}
    out = []
    for name in sorted(frames):
        rec = frames[name]
        try:
            M = np.asarray(rec["model_to_camera"], np.float64)
            key = repr(rec["camera"])
            if key not in cams:
                cams[key] = colmap_camera(rec["camera"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(poses_json, f"frame {name}: bad pose or camera ({exc})") from exc
        s = float(np.cbrt(abs(np.linalg.det(M[:3, :3]))))
        if not np.isfinite(M).all() or not s > 0:
            raise InputError(poses_json, f"frame {name}: model_to_camera is not a pose")
        out.append(Camera(name, cams[key], M[:3, :3] / s, M[:3, 3] / s))
    return out


@dataclass
class Surface:
    """Points where texels take their colour (model mm, float32: on S_outer, or
    moved along its normal onto G) with S_outer's unit normals there and n . p,
    grouped by the face they lie on (`face` sorted), so a frame can skip whole
    faces; `slack` (mm) is how far each point was moved off S_outer."""

    points: np.ndarray
    normals: np.ndarray
    n_dot_p: np.ndarray
    face: np.ndarray  # (N,) face of each point, ascending
    vertices: np.ndarray  # (V, 3) S_outer
    vertex_normals: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    slack: np.ndarray  # (N,) mm

    @classmethod
    def of(
        cls, points: np.ndarray, normals: np.ndarray, face: np.ndarray, vertices, faces
    ) -> Surface:
        from headfit.core.geometry import vertex_normals

        if np.any(np.diff(face) < 0):
            raise ValueError("Surface points must be sorted by face")
        p = np.ascontiguousarray(points, np.float32)
        n = np.ascontiguousarray(normals, np.float32)
        vn = vertex_normals(vertices, faces)
        slack = np.zeros(len(p), np.float32)
        return cls(p, n, np.einsum("ij,ij->i", n, p), face, vertices, vn, faces, slack)

    def moved(self, points: np.ndarray) -> Surface:
        """The same texels taking their colour at `points` (model mm)."""
        p = np.ascontiguousarray(points, np.float32)
        slack = np.linalg.norm(p - self.points, axis=1).astype(np.float32)
        n_dot_p = np.einsum("ij,ij->i", self.normals, p)
        return Surface(
            p,
            self.normals,
            n_dot_p,
            self.face,
            self.vertices,
            self.vertex_normals,
            self.faces,
            slack,
        )

    def subset(self, idx: np.ndarray) -> Surface:
        return Surface(
            self.points[idx],
            self.normals[idx],
            self.n_dot_p[idx],
            self.face[idx],
            self.vertices,
            self.vertex_normals,
            self.faces,
            self.slack[idx],
        )

    def candidates(self, centre: np.ndarray, min_cos: float) -> np.ndarray:
        """Indices of the points on faces that may face `centre` (model mm) by more
        than `min_cos`: a point's normal interpolates its face's vertex normals, so
        if no vertex faces the camera (with a margin) none of its points does."""
        v = centre - self.vertices
        vc = np.einsum("ij,ij->i", v, self.vertex_normals) / np.linalg.norm(v, axis=1)
        ok_face = vc[self.faces].max(axis=1) > min_cos - 0.05
        ok = ok_face[self.face]
        return np.flatnonzero(ok)


class Projector:
    """Visibility and pixel positions of surface points (model mm) in one frame."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, cfg: TextureConfig):
        from headfit.core.geometry import vertex_normals

        self.cfg = cfg

        def scene_of(v: np.ndarray):
            return make_scene(v, faces, max(1, cfg.threads))

        self.scene = scene_of(vertices)
        self.inset_scene = None
        if cfg.outline_inset_mm > 0:
            inset = vertices - cfg.outline_inset_mm * vertex_normals(vertices, faces)
            self.inset_scene = scene_of(inset)
        self._dirs: dict[int, np.ndarray] = {}

    def _grid_dirs(self, camera) -> tuple[np.ndarray, int, int]:
        """Unit ray directions (h*w, 3) in the camera frame through the depth grid."""
        ds = self.cfg.depth_scale
        w = max(1, round(camera.width * ds))
        h = max(1, round(camera.height * ds))
        key = id(camera)
        if key not in self._dirs:
            uu, vv = np.meshgrid(
                (np.arange(w) + 0.5) * camera.width / w, (np.arange(h) + 0.5) * camera.height / h
            )
            xy = np.asarray(camera.cam_from_img(np.c_[uu.ravel(), vv.ravel()]))
            d = np.c_[xy, np.ones(len(xy))]
            self._dirs[key] = d / np.linalg.norm(d, axis=1, keepdims=True)
        return self._dirs[key], h, w

    def depth(self, fp: Camera) -> np.ndarray:
        """Distance (model mm) from the camera centre to S_outer along each grid ray."""
        return self._cast(self.scene, fp)

    def outline_depth(self, fp: Camera) -> np.ndarray:
        """The depth map whose outline weighs the views: S_outer shrunk by
        `outline_inset_mm`, or S_outer itself when that is 0."""
        return self.depth(fp) if self.inset_scene is None else self._cast(self.inset_scene, fp)

    def _cast(self, scene, fp: Camera) -> np.ndarray:
        d_cam, h, w = self._grid_dirs(fp.intrinsics)
        d = d_cam @ fp.R  # R^T applied to rows: model-space directions
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rays = np.empty((len(d), 6), np.float32)
        rays[:, :3] = fp.centre
        rays[:, 3:] = d
        t = scene.cast(rays)["t_hit"]
        return t.reshape(h, w)

    def observe(
        self, fp: Camera, surf: Surface, D: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`observe` with this frame's depth map cast now unless given."""
        return observe(fp, surf, self.depth(fp) if D is None else D, self.cfg)


def observe(
    fp: Camera, surf: Surface, D: np.ndarray, cfg: TextureConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(indices of visible points, their pixels (M, 2) COLMAP convention, cos of
    the viewing angle, distance in mm) in a frame, against its depth map `D`."""
    c = fp.centre
    cand = surf.candidates(c, cfg.min_cos)
    c32 = c.astype(np.float32)
    pts = surf.points[cand]
    xc = pts @ fp.R.T.astype(np.float32) + fp.t.astype(np.float32)  # camera frame, mm
    dist = np.sqrt(np.einsum("ij,ij->i", xc, xc))
    cos = (surf.normals[cand] @ c32 - surf.n_dot_p[cand]) / np.maximum(dist, 1e-6)
    keep = np.flatnonzero((cos > cfg.min_cos) & (xc[:, 2] > 0))
    if not len(keep):
        return keep, np.zeros((0, 2)), cos[keep], dist[keep]
    px = project(pts[keep], fp)[0]
    W, H = fp.width, fp.height
    h, w = D.shape
    iu = (px[:, 0] * (w / W)).astype(np.int64)
    iv = (px[:, 1] * (h / H)).astype(np.int64)
    inside = (px[:, 0] >= 1) & (px[:, 0] < W - 1) & (px[:, 1] >= 1) & (px[:, 1] < H - 1)
    hit = D[np.clip(iv, 0, h - 1), np.clip(iu, 0, w - 1)]
    d, cs = dist[keep], cos[keep]
    # Tolerance: 1 mm plus the depth change across one depth-grid pixel on a
    # surface this slanted (capped: far behind is hidden however slanted).
    mm_per_px = d * (W / w / fp.focal)  # footprint is angular
    tan = np.sqrt(np.maximum(1 - cs * cs, 0)) / np.maximum(cs, 1e-3)
    # A point moved onto G may lie that much behind S_outer's depth.
    slack = surf.slack[cand[keep]] / np.maximum(cs, 0.3)
    tol = np.minimum(1.0 + 1.5 * mm_per_px * tan + slack, 15.0)
    vis = np.flatnonzero(inside & (~np.isfinite(hit) | (d <= hit + tol)))
    return cand[keep[vis]], px[vis], cs[vis], d[vis]


def g_in_model(g_mesh: Path | str, poses_json: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """G's vertices in S_outer's model space (mm) and its faces, through the fit's
    model-to-SfM similarity in `poses.json`."""
    rec = atomic.read_json(poses_json).get("model_to_sfm")
    if not rec:
        raise InputError(poses_json, "no model_to_sfm transform (needed to place G)")
    M = np.asarray(rec["matrix"], np.float64)
    v, f = read_mesh(g_mesh)
    if not len(f):
        raise InputError(g_mesh, "G has no faces")
    return (v - M[:3, 3]) @ np.linalg.inv(M[:3, :3]).T, f


def onto_g(
    points: np.ndarray,
    normals: np.ndarray,
    g_vertices: np.ndarray,
    g_faces: np.ndarray,
    max_mm: float,
    threads: int = 1,
) -> np.ndarray:
    """`points` (model mm) moved along their unit `normals` to the nearest crossing
    of G (model mm) within `max_mm` either way; points with none stay. The fitted
    head is smooth and a few mm off the real surface, so the views of a texel
    placed on S_outer see slightly different skin (parallax); G is where the
    cameras agree."""

    scene = make_scene(g_vertices, g_faces, max(1, threads))
    p = points.astype(np.float32)
    n = normals.astype(np.float32)
    best = np.full(len(p), np.inf, np.float32)
    for sign in (1.0, -1.0):
        rays = np.concatenate([p, sign * n], axis=1)
        t = scene.cast(rays)["t_hit"]
        t = np.where(t <= max_mm, t, np.inf).astype(np.float32)
        best = np.where(np.abs(t) < np.abs(best), sign * t, best)
    hit = np.isfinite(best)
    out = p.copy()
    out[hit] += best[hit, None] * n[hit]
    return out


def sample(image: np.ndarray, px: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Bilinear RGB (M, 3) float in [0, 1] at COLMAP pixels of a BGR image that is
    `scale` times the camera's size."""
    out = remap_points(image, px * scale - 0.5, cv2.INTER_LINEAR)
    return out[:, ::-1].astype(np.float32) / 255.0


def remap_points(image: np.ndarray, xy: np.ndarray, interpolation: int) -> np.ndarray:
    """`image` sampled at (M, 2) float positions (x, y; pixel centres at integers),
    (M, C). cv2.remap takes maps under 32767 on a side: rows of 4096 points."""
    n = len(xy)
    cols = 4096
    rows = max(1, -(-n // cols))
    m = np.zeros((rows * cols, 2), np.float32)
    m[:n] = xy
    m = m.reshape(rows, cols, 2)
    out = cv2.remap(image, m[..., 0], m[..., 1], interpolation, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n]


def sharpness(image: np.ndarray, px: np.ndarray, scale: float) -> float:
    """Variance of the Laplacian inside the bounding box of the visible head."""
    if len(px) < 10:
        return 0.0
    lo = np.floor(px.min(0) * scale).astype(int)
    hi = np.ceil(px.max(0) * scale).astype(int)
    crop = image[max(lo[1], 0) : hi[1], max(lo[0], 0) : hi[0]]
    if crop.size == 0:
        return 0.0
    g = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
    return float(cv2.Laplacian(g, cv2.CV_32F).var())
