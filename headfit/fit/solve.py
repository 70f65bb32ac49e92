"""The numerical core of the two-stage fit (paper section 3.3, equations 2 to 5).

Observations are keypoints seen in registered frames: a point on the model
(three vertices and barycentric weights, so landmarks on faces and single vertices
alike) and where it appears in the frame, in undistorted normalised coordinates
(see `headfit.cameras`).

- `solve_pose`: Levenberg-Marquardt over the 6D rigid refinement `T_opt` of a
  similarity (eq. 2), the scale fixed by `T_sim`; residuals in pixels.
- `solve_shape`: the linearised multi-image fit (eqs. 4 and 5). Each keypoint is
  back-projected to the depth of the current model point, mapped into model space
  by the inverse of the current model-to-camera transform, and alpha solved in
  closed form with the prior `lam * diag(1 / eigenvalues)`. The residuals are taken
  in model space (mm) rather than in the camera frame: a rotation does not change
  them, and the data term no longer scales with SfM's arbitrary unit, so `lam` means
  the same on every video.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity
from headfit.models.model import MorphableModel


@dataclass
class Observations:
    """Keypoint observations, one row each (O rows).

    `vids`/`weights`: the model point as barycentric combination of vertices;
    `R`/`t`: cam_from_world of the observing frame (SfM space); `focal`: its focal
    length (px), turning normalised errors into pixels; `xy`: the observed point,
    undistorted normalised coordinates; `w`: weight (0 drops the row); `kind`: 0 for
    a facial landmark, 1 for a scalp feature; `frame`: index of the frame.
    """

    vids: np.ndarray  # (O, 3) int
    bary: np.ndarray  # (O, 3)
    R: np.ndarray  # (O, 3, 3)
    t: np.ndarray  # (O, 3)
    focal: np.ndarray  # (O,)
    xy: np.ndarray  # (O, 2)
    w: np.ndarray  # (O,)
    kind: np.ndarray  # (O,) int
    frame: np.ndarray  # (O,) int

    def __len__(self) -> int:
        return int(len(self.xy))

    @staticmethod
    def concat(parts: list[Observations]) -> Observations:
        if not parts:
            raise HeadfitError("fit: no keypoint observations")
        return Observations(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in Observations.fields())
        )

    @staticmethod
    def fields() -> tuple[str, ...]:
        return ("vids", "bary", "R", "t", "focal", "xy", "w", "kind", "frame")

    def subset(self, keep: np.ndarray) -> Observations:
        return Observations(*(getattr(self, f)[keep] for f in Observations.fields()))


def keypoints(vertices: np.ndarray, obs: Observations) -> np.ndarray:
    """(O, 3) model points of the observations on `vertices` (model space, mm)."""
    return np.einsum("oj,ojc->oc", obs.bary, vertices[obs.vids])


def keypoint_basis(model: MorphableModel, obs: Observations, k: int) -> tuple:
    """Mean (O, 3) and basis (O, 3, k) of the observed model points: X = mean + B @ alpha."""
    U3 = model.U[:, :k].reshape(model.n_vertices, 3, k)
    mean = np.einsum("oj,ojc->oc", obs.bary, model.mean[obs.vids])
    B = np.einsum("oj,ojck->ock", obs.bary, U3[obs.vids])
    return mean, B


def camera_frame(T: Similarity, X: np.ndarray, obs: Observations) -> np.ndarray:
    """(O, 3) camera-frame points of model points X (mm) under model-to-SfM T."""
    Z = T.apply(X)
    return np.einsum("oij,oj->oi", obs.R, Z) + obs.t


def reprojection_px(T: Similarity, X: np.ndarray, obs: Observations) -> np.ndarray:
    """(O,) reprojection errors in pixels (inf for points behind the camera)."""
    P = camera_frame(T, X, obs)
    z = P[:, 2]
    err = np.full(len(P), np.inf)
    ok = z > 1e-12
    err[ok] = obs.focal[ok] * np.linalg.norm(P[ok, :2] / z[ok, None] - obs.xy[ok], axis=1)
    return err


def _compose(T0: Similarity, c: np.ndarray, p: np.ndarray) -> Similarity:
    """T0 followed by a rotation `p[:3]` (rotation vector) and, with a 7th entry, a
    scaling by exp(p[6]), both about c, and a shift `p[3:6]`."""
    dR = Rotation.from_rotvec(p[:3]).as_matrix()
    k = float(np.exp(p[6])) if len(p) > 6 else 1.0
    return Similarity(T0.s * k, dR @ T0.R, k * dR @ (T0.t - c) + c + p[3:6])


def inliers_of(
    err: np.ndarray,
    obs: Observations,
    inlier: np.ndarray,
    outlier_factor: float | dict[int, float] = 3.0,
) -> np.ndarray:
    """(N,) bool: rows whose error (px) is at most `outlier_factor` times the median
    of their kind's current inliers, the limit never below 2 px: landmarks and scalp
    features have errors of different sizes."""
    new = obs.w > 0
    for kind in np.unique(obs.kind):
        of_kind = obs.kind == kind
        base = err[inlier & of_kind]
        if len(base):
            f = (
                outlier_factor.get(int(kind), 3.0)
                if isinstance(outlier_factor, dict)
                else outlier_factor
            )
            limit = max(f * float(np.median(base)), 2.0)
            new &= ~of_kind | (err <= limit)
    return new


def solve_pose(
    T0: Similarity,
    X: np.ndarray,
    obs: Observations,
    outlier_factor: float | dict[int, float] = 3.0,
    with_scale: bool = False,
) -> tuple[Similarity, np.ndarray]:
    """Refinement of T0 (model to SfM) minimising reprojection error (eq. 2).

    Levenberg-Marquardt over a rotation about the points' centroid and a shift
    (the paper's rigid T_opt), and with `with_scale` a scaling about the centroid.
    Rows with an error above `outlier_factor` times the median of their kind (and
    above 2 px) after a first solve are dropped and the pose solved again; a dict
    gives the factor per kind (`Observations.kind`). Returns the pose
    and the inlier mask.
    """
    Z0 = T0.apply(X)
    c = np.average(Z0, axis=0, weights=np.maximum(obs.w, 1e-12))
    inlier = obs.w > 0
    if inlier.sum() < 4:
        raise HeadfitError(f"pose: needs at least 4 keypoint observations, got {inlier.sum()}")

    def residuals(p: np.ndarray, keep: np.ndarray) -> np.ndarray:
        T = _compose(T0, c, p)
        P = camera_frame(T, X[keep], obs.subset(keep))
        z = np.maximum(P[:, 2], 1e-9)  # a point behind the camera: large, finite error
        r = (P[:, :2] / z[:, None] - obs.xy[keep]) * obs.focal[keep, None]
        return (r * np.sqrt(obs.w[keep])[:, None]).ravel()

    p = np.zeros(7 if with_scale else 6)
    for _ in range(2):
        res = least_squares(residuals, p, args=(inlier,), method="lm", x_scale="jac")
        p = res.x
        err = reprojection_px(_compose(T0, c, p), X, obs)
        new = inliers_of(err, obs, inlier, outlier_factor)
        if new.sum() < 4 or np.array_equal(new, inlier):
            break
        inlier = new
    T = _compose(T0, c, p)
    if not (np.isfinite(T.R).all() and np.isfinite(T.t).all()):
        raise HeadfitError("pose: the solver diverged (non-finite pose)")
    return T, inlier


def solve_shape(
    model: MorphableModel,
    T: Similarity,
    alpha: np.ndarray,
    obs: Observations,
    lam: float,
    k: int,
    inlier: np.ndarray | None = None,
    anchor: tuple[np.ndarray, np.ndarray, float] | None = None,
    extra: list[tuple[np.ndarray, np.ndarray, float]] | None = None,
) -> tuple[np.ndarray, float]:
    """alpha (k,) minimising eq. 4 by its linearisation (eq. 5), and the data RMS (mm).

    Each observed keypoint is back-projected along its ray to the depth of the
    current model point, then mapped into model space with T's inverse. `anchor`
    (vertex indices (A,), their targets (A, 3) in model mm, a total weight in
    keypoints) adds a term that holds those vertices where they are asked to be;
    `extra` adds more such terms (the surface term, `headfit.fit.surface`).
    """
    keep = (obs.w > 0) if inlier is None else inlier & (obs.w > 0)
    o = obs.subset(keep)
    mean, B = keypoint_basis(model, o, k)
    X = mean + np.einsum("ock,k->oc", B, alpha[:k])
    P = camera_frame(T, X, o)
    z = P[:, 2:3]
    if np.any(z <= 0):
        raise HeadfitError("shape fit: a keypoint lies behind its camera")
    Y_cam = np.concatenate([o.xy * z, z], axis=1)
    Y_sfm = np.einsum("oji,oj->oi", o.R, Y_cam - o.t)  # R^T (Y - t)
    Y_model = T.inverse().apply(Y_sfm)
    A = np.einsum("o,oik,oil->kl", o.w, B, B) + lam * np.diag(1.0 / model.eigenvalues[:k])
    b = np.einsum("o,oik,oi->k", o.w, B, Y_model - mean)
    U3 = model.U[:, :k].reshape(model.n_vertices, 3, k)
    for idx, target, weight in ([anchor] if anchor is not None else []) + (extra or []):
        if weight <= 0 or len(idx) == 0:
            continue
        Ua = U3[idx].reshape(-1, k)
        wa = weight / len(idx)
        A += wa * Ua.T @ Ua
        b += wa * Ua.T @ (np.asarray(target, float) - model.mean[idx]).ravel()
    new = np.zeros(model.n_components)
    new[:k] = np.linalg.solve(A, b)
    if not np.isfinite(new).all():
        raise HeadfitError("shape fit: non-finite coefficients")
    Xn = mean + np.einsum("ock,k->oc", B, new[:k])
    rms = float(np.sqrt(np.average(((Xn - Y_model) ** 2).sum(1), weights=o.w)))
    return new, rms
