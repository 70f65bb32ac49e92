"""Was the crown filmed? The share of the top of the head seen squarely by the video.

The crown is the part of the head within `CROWN_CAP_DEG` (30 degrees) of its vertex:
on the model's mean shape, the points whose direction from the centre of the head
(the middle of the bounding box of its vertices above the neck: a vertex mean would
lean to the face, which holds most of them) is within 30 degrees of the model's up
axis (+y). It is a fixed set of vertices of the topology, so it is the same
anatomical region on every fitted head; the scalp map outlines it.

A crown vertex is seen by a registered frame when it faces the camera within
`SEEN_WITHIN_DEG` (45 degrees) of its normal, projects inside the frame and nothing
of the fitted head lies between them (a ray cast against S_final). The figure is the
share of crown vertices seen so by at least `MIN_VIEWS` (2) frames: one view gives a
colour, two are the least that confirm it. An orbit at eye level sees the crown
edge on (60-90 degrees from its normal) and scores near 0; a pass over the top of
the head scores near 1 (docs/capturing.md).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.geometry import vertex_normals
from headfit.core.render import make_scene
from headfit.models.model import MorphableModel

CROWN_CAP_DEG = 30.0
SEEN_WITHIN_DEG = 45.0
MIN_VIEWS = 2


def head_centre(model: MorphableModel) -> np.ndarray:
    """The middle of the mean head's bounding box above the neck (model mm)."""
    mean = model.mean
    head = mean[~model.regions["neck"]] if "neck" in model.regions else mean
    return (head.min(axis=0) + head.max(axis=0)) / 2


def in_crown(model: MorphableModel, points_mean: np.ndarray, cap_deg: float = CROWN_CAP_DEG):
    """(N,) bool: points of the mean shape (N, 3, model mm) within `cap_deg` of the
    head's vertex, seen from its centre."""
    d = np.asarray(points_mean, np.float64) - head_centre(model)
    cos = d[..., 1] / np.maximum(np.linalg.norm(d, axis=-1), 1e-9)
    return cos >= np.cos(np.radians(cap_deg))


def crown_region(model: MorphableModel, cap_deg: float = CROWN_CAP_DEG) -> np.ndarray:
    """(V,) bool: the vertices within `cap_deg` of the head's vertex (mean shape)."""
    return in_crown(model, model.mean, cap_deg)


def squarely_seen_counts(
    points: np.ndarray,
    normals: np.ndarray,
    views: Iterable[Camera],
    vertices: np.ndarray,
    faces: np.ndarray,
    max_deg: float = SEEN_WITHIN_DEG,
    threads: int = 1,
) -> np.ndarray:
    """(N,) how many of `views` see each point (N, 3) within `max_deg` of its unit
    normal, inside the frame and unoccluded by the mesh (`vertices`, `faces`). All
    in one frame (SfM space for registered views)."""
    scene = make_scene(vertices, faces, threads)
    scale = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    lift = 1e-3 * scale  # start rays off the surface they leave
    min_cos = np.cos(np.radians(max_deg))
    counts = np.zeros(len(points), np.int32)
    for v in views:
        to_cam = v.centre - points
        dist = np.linalg.norm(to_cam, axis=1)
        u = to_cam / np.maximum(dist, 1e-12)[:, None]
        ok = np.einsum("ij,ij->i", normals, u) >= min_cos
        if not ok.any():
            continue
        px = v.project(points[ok])[0]
        w, h = v.size
        inside = np.isfinite(px).all(1)
        inside[inside] &= (
            (px[inside, 0] >= 0) & (px[inside, 0] < w) & (px[inside, 1] >= 0) & (px[inside, 1] < h)
        )
        idx = np.flatnonzero(ok)[inside]
        if not len(idx):
            continue
        origin = points[idx] + lift * normals[idx]
        rays = np.concatenate([origin, u[idx]], axis=1).astype(np.float32)
        t = scene.cast(rays)["t_hit"]
        clear = ~(t < dist[idx] - 2 * lift)
        counts[idx[clear]] += 1
    return counts


def crown_seen_share(
    model: MorphableModel,
    vertices_sfm: np.ndarray,
    views: Iterable[Camera],
    threads: int = 1,
) -> float:
    """The share of the crown that at least MIN_VIEWS registered frames see squarely
    (S_final's vertices in SfM space, the model's topology)."""
    crown = crown_region(model)
    normals = vertex_normals(vertices_sfm, model.faces)
    counts = squarely_seen_counts(
        vertices_sfm[crown], normals[crown], views, vertices_sfm, model.faces, threads=threads
    )
    return float((counts >= MIN_VIEWS).mean())
