"""UV layouts on a model's fixed topology, and the texel grid they define.

A layout is (F, 3, 2) texture coordinates per face corner, in [0, 1], with v up
(OBJ's convention). The open model keeps MakeHuman's own UVs restricted to the head;
a loaded model without UVs gets one from xatlas, computed on its mean shape and
cached beside the model file (`<model>.uv.npz`, keyed by a hash of the faces), so
every fit of that model shares it.

Texel (row r, column c) of an S x S image has its centre at
u = (c + 0.5) / S, v = 1 - (r + 0.5) / S.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from headfit.core.errors import HeadfitError
from headfit.core.geometry import vertex_normals
from headfit.core.log import get_logger
from headfit.models.model import MorphableModel

log = get_logger()


def _faces_key(faces: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(faces, dtype=np.int64).tobytes()).hexdigest()[:16]


def xatlas_layout(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 2) corner UVs from xatlas (charts packed into the unit square)."""
    import xatlas

    vmap, idx, uvs = xatlas.parametrize(
        np.asarray(vertices, np.float32), np.asarray(faces, np.uint32)
    )
    if idx.shape != faces.shape or not np.array_equal(vmap[idx], faces):
        raise HeadfitError("xatlas changed the face order; cannot map its UVs to the model")
    return uvs[idx].astype(np.float32)


def uv_layout(model: MorphableModel, model_path: Path | str | None = None) -> np.ndarray:
    """The model's corner UVs: its own, else xatlas' (cached beside `model_path`)."""
    if model.uv_corner is not None:
        return np.asarray(model.uv_corner, np.float32)
    key = _faces_key(model.faces)
    cache = Path(model_path).with_suffix(".uv.npz") if model_path else None
    if cache is not None and cache.is_file():
        data = np.load(cache)
        if str(data["faces_key"]) == key:
            return data["uv_corner"].astype(np.float32)
        log.warning("%s: UV cache is for other faces; recomputing", cache)
    uv = xatlas_layout(model.mean, model.faces)
    if cache is not None:
        from headfit.core import atomic

        try:
            with atomic.atomic_file(cache, ".npz", shared=True) as tmp:
                np.savez(tmp, uv_corner=uv, faces_key=np.array(key))
        except OSError as exc:  # a read-only model folder: use it uncached
            log.warning("could not cache the UV layout beside %s (%s)", model_path, exc)
    return uv


@dataclass
class TexelGrid:
    """Which face covers each texel of an S x S texture, and where in it."""

    size: int
    face: np.ndarray  # (S, S) int32, -1 where no face
    bary: np.ndarray  # (S, S, 3) float32 barycentric weights in that face

    @property
    def index(self) -> np.ndarray:
        """Flat indices of the covered texels."""
        return np.flatnonzero(self.face.ravel() >= 0)


def texel_grid(uv_corner: np.ndarray, size: int) -> TexelGrid:
    """Rasterise the layout: each face's UV triangle painted with its index, then
    the barycentric weights of every covered texel centre."""
    S = int(size)
    face = np.full((S, S), -1, np.int32)
    # Image coordinates of corners (x right, y down), 4 fractional bits for cv2.
    xy = np.empty_like(uv_corner, dtype=np.float64)
    xy[..., 0] = uv_corner[..., 0] * S - 0.5
    xy[..., 1] = (1 - uv_corner[..., 1]) * S - 0.5
    pts = np.round(xy * 16).astype(np.int32)
    for f in range(len(pts)):
        cv2.fillConvexPoly(face, pts[f], int(f), lineType=cv2.LINE_8, shift=4)
    rows, cols = np.nonzero(face >= 0)
    fid = face[rows, cols]
    p = np.c_[cols, rows].astype(np.float64)
    a, b, c = xy[fid, 0], xy[fid, 1], xy[fid, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    w = np.c_[1 - w1 - w2, w1, w2]
    # Texels on an edge may fall a hair outside their face: clamp into it.
    w = np.clip(w, 0, None)
    w /= w.sum(axis=1, keepdims=True) + 1e-12
    bary = np.zeros((S, S, 3), np.float32)
    bary[rows, cols] = w
    return TexelGrid(S, face, bary)


def surface_points(
    grid: TexelGrid, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and unit normals (N, 3) of the covered texels on a mesh of the
    model's topology (the mesh's frame and unit), in `grid.index` order."""
    idx = grid.index
    f = faces[grid.face.ravel()[idx]]
    w = grid.bary.reshape(-1, 3)[idx].astype(np.float64)
    p = np.einsum("nk,nkc->nc", w, vertices[f])
    vn = vertex_normals(vertices, faces)
    n = np.einsum("nk,nkc->nc", w, vn[f])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return p, n


def pad_index(covered: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows, cols) of the covered texel nearest to every texel (None if all or
    none are covered): `image[pad_index(c)]` copies each covered texel's colour into
    the empty texels around it, so filtering across a UV seam or island edge does
    not blend in black."""
    from scipy.ndimage import distance_transform_edt

    if covered.all() or not covered.any():
        return None
    _, (ri, ci) = distance_transform_edt(~covered, return_indices=True)
    return ri, ci
