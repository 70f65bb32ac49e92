"""Small geometric helpers shared by the stages: similarity alignment, rotations.

Every function states the frames of its inputs; none assumes a unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.core.errors import HeadfitError


@dataclass(frozen=True)
class Similarity:
    """x_dst = s * R @ x_src + t."""

    s: float
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.s * points @ self.R.T + self.t

    @property
    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.s * self.R
        m[:3, 3] = self.t
        return m

    def inverse(self) -> Similarity:
        Ri = self.R.T
        return Similarity(1.0 / self.s, Ri, -(Ri @ self.t) / self.s)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Similarity:
    """Least-squares similarity mapping `src` (N, 3) onto `dst` (N, 3) (Umeyama 1991).

    Raises when the points are too few or degenerate (collinear), rather than
    returning a transform full of NaN.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise HeadfitError(f"similarity: point sets of shapes {src.shape} and {dst.shape}")
    if len(src) < 3 or not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise HeadfitError(f"similarity: needs at least 3 finite point pairs, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    # Rank check: collinear (or coincident) points leave the rotation about their line free.
    sv_src = np.linalg.svd(xs, compute_uv=False)
    sv_dst = np.linalg.svd(xd, compute_uv=False)
    if var_s <= 0 or any(sv[1] <= 1e-9 * max(sv[0], 1e-300) for sv in (sv_src, sv_dst)):
        raise HeadfitError("similarity: the points are collinear or coincident")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return Similarity(s, R, t)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, in degrees."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def camera_centres(cam_from_world: np.ndarray) -> np.ndarray:
    """World-frame centres (N, 3) of cameras given as (N, 3|4, 4) cam_from_world."""
    R = cam_from_world[:, :3, :3]
    t = cam_from_world[:, :3, 3]
    return -np.einsum("nji,nj->ni", R, t)


def axes_convergence(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point closest (least squares) to all lines centre + s * direction (world frame).

    For a capture orbiting a head, the optical axes meet near the head.
    """
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # projectors orthogonal to each axis
    A = P.sum(0)
    b = np.einsum("nij,nj->i", P, centres)
    if np.linalg.cond(A) > 1e8:
        raise HeadfitError("camera axes are (nearly) parallel: they converge nowhere")
    return np.linalg.solve(A, b)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals of a triangle mesh (the vertices'
    frame; outward for the model's winding); a vertex of no face gets (0, 0, 0)."""
    v = np.asarray(vertices, dtype=np.float64)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)
