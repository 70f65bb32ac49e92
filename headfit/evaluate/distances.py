"""Distances between point sets and meshes, shared by the evaluation, the LiDAR
comparison and QC (each function states its frame: the caller's, one frame for all
its arguments)."""

from __future__ import annotations

import numpy as np

# the paper's normalisation: S_final's head breadth scaled to 160 mm
HEAD_WIDTH_MM = 160.0


def chamfer_to_vertices(points: np.ndarray, target: np.ndarray) -> float:
    """Mean distance from each point (N, 3) to its closest target vertex (M, 3)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(target).query(points)
    return float(d.mean())


def point_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the closest point of a triangle mesh."""
    from headfit.core.render import make_scene

    return make_scene(vertices, faces, threads=1).distance(points)
