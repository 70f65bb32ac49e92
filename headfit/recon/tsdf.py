"""TSDF fusion of depth maps with Open3D's tensor VoxelBlockGrid (the legacy
ScalableTSDFVolume returns empty meshes in Open3D 0.20)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def fuse(
    frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    voxel: float,
    trunc_voxels: float,
    depth_max: float,
    min_weight: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse (depth (H, W) float32 in world units, grey (H, W) float32 in [0, 1],
    K (3, 3) with Open3D's pixel-centre convention (centres at integers),
    cam_from_world (4, 4)) frames; (vertices, faces) in the world frame."""
    import open3d as o3d
    import open3d.core as o3c

    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),
        voxel_size=voxel,
        block_resolution=8,
        block_count=50000,
        device=o3c.Device("CPU:0"),
    )
    for depth_m, grey, K, cam_from_world in frames:
        if int((depth_m > 0).sum()) < 100:
            continue  # Open3D aborts on a map that touches no block
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth_m, np.float32)))
        g = np.ascontiguousarray(grey, dtype=np.float32)
        colour = o3d.t.geometry.Image(o3c.Tensor(np.repeat(g[..., None], 3, axis=2)))
        intr = o3c.Tensor(np.asarray(K, np.float64), o3c.float64)
        extr = o3c.Tensor(np.asarray(cam_from_world, np.float64), o3c.float64)
        blocks = vbg.compute_unique_block_coordinates(
            depth,
            intr,
            extr,
            depth_scale=1.0,
            depth_max=depth_max,
            trunc_voxel_multiplier=trunc_voxels,
        )
        vbg.integrate(blocks, depth, colour, intr, extr, 1.0, depth_max, trunc_voxels)
    mesh = vbg.extract_triangle_mesh(weight_threshold=min_weight).to_legacy()
    return canonical_order(np.asarray(mesh.vertices), np.asarray(mesh.triangles))


def canonical_order(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with vertices sorted by (x, y, z) and faces by their indices.

    The voxel block grid is a hash map filled by several threads, so the order of
    its extracted vertices (not their values) changes from run to run; sorting
    makes mesh_raw.ply, and everything computed from it, identical across reruns."""
    vertices = np.asarray(vertices)
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0]))
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    faces = rank[np.asarray(faces, dtype=np.int64)]
    # rotate each face to start at its smallest index (keeps the winding), then sort
    first = np.argmin(faces, axis=1)
    rows = np.arange(len(faces))[:, None]
    faces = faces[rows, (first[:, None] + np.arange(3)) % 3]
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return vertices[order], faces.astype(np.int32)
