"""What the fit measures: the landmarks cast onto G, the model points they belong
to, and the observations of stage 1 (landmarks, and the jaw's occluding contour).

Frames and units: model space in mm; SfM space the COLMAP world frame; observations
in each frame's undistorted normalised image coordinates (`headfit.core.cameras`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.geometry import Similarity, vertex_normals
from headfit.fit.config import FitConfig
from headfit.fit.solve import (
    Observations,
)
from headfit.fit.subject import cast_on_g
from headfit.models.model import JAWLINE, NON_JAWLINE, MorphableModel


def landmarks_on_g(
    scene, views: list[Camera], points_px: list[np.ndarray], min_share: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """The 68 landmarks cast into G (SfM space), combined over frames.

    Each frame's landmark rays are cast into G; per landmark, hits further than
    3 median absolute deviations from the coordinate-wise median are dropped and the
    rest averaged. Returns (68, 3) points (NaN where fewer than `min_share` of the
    frames hit) and (68,) hit counts.
    """
    H = np.stack(
        [cast_on_g(scene, v, pts) for v, pts in zip(views, points_px, strict=True)], axis=1
    )  # (68, n_frames, 3)
    out = np.full((H.shape[0], 3), np.nan)
    count = np.zeros(H.shape[0], dtype=int)
    need = max(2, math.ceil(min_share * len(views)))
    for k in range(H.shape[0]):
        h = H[k][np.isfinite(H[k]).all(axis=1)]
        if len(h) < need:
            continue
        med = np.median(h, axis=0)
        d = np.linalg.norm(h - med, axis=1)
        mad = np.median(d)
        keep = d <= 3.0 * max(mad, 1e-12) if mad > 0 else np.ones(len(h), bool)
        out[k] = h[keep].mean(axis=0)
        count[k] = int(keep.sum())
    return out, count


def landmark_vertices(model: MorphableModel, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return model.faces[model.landmark_faces[idx]], model.landmark_bary[idx]


def observations_of(
    view: Camera,
    frame: int,
    vids: np.ndarray,
    bary: np.ndarray,
    xy: np.ndarray,
    w: float,
    kind: int,
) -> Observations:
    m = len(xy)
    return Observations(
        vids=np.asarray(vids, np.int64).reshape(m, 3),
        bary=np.asarray(bary, np.float64).reshape(m, 3),
        R=np.broadcast_to(view.R, (m, 3, 3)).copy(),
        t=np.broadcast_to(view.t, (m, 3)).copy(),
        focal=np.full(m, view.focal),
        xy=np.asarray(xy, np.float64).reshape(m, 2),
        w=np.full(m, float(w)),
        kind=np.full(m, kind, dtype=np.int64),
        frame=np.full(m, frame, dtype=np.int64),
    )


def jaw_candidates(model: MorphableModel) -> np.ndarray:
    """Model vertices that can lie on the jaw's occluding contour: face region, between
    the menton and the eyes (model y), in front of the ears."""
    lm = model.landmarks()
    y = model.mean[:, 1]
    z = model.mean[:, 2]
    ok = model.regions["face"] & (y >= lm[8, 1] - 5.0) & (y <= lm[36, 1]) & (z > lm[0, 2] - 30.0)
    return np.nonzero(ok)[0]


def contour_correspondences(
    view: Camera,
    T: Similarity,
    vertices: np.ndarray,
    normals: np.ndarray,
    cand: np.ndarray,
    jaw_px: np.ndarray,
    grazing: float = 0.3,
) -> np.ndarray:
    """For each detected jaw point, the candidate vertex on the model's occluding contour
    nearest to it in the image (as eos does); -1 where there is none."""
    P = T.apply(vertices[cand])
    Pc = view.to_camera(P)
    n_c = normals[cand] @ T.R.T @ view.R.T
    vdir = Pc / np.linalg.norm(Pc, axis=1, keepdims=True)
    on = np.abs((n_c * vdir).sum(1)) < grazing
    if not on.any():
        return -np.ones(len(jaw_px), dtype=np.int64)
    px = view.project(P[on])[0]
    d = np.linalg.norm(px[None] - jaw_px[:, None], axis=2)
    return cand[on][np.nanargmin(d, axis=1)]


@dataclass
class FrameLandmarks:
    view: Camera
    index: int  # position in the stage's frame list
    points_px: np.ndarray  # (68, 2)
    yaw_deg: float | None


def stage1_observations(
    model: MorphableModel, cfg: FitConfig, frames: list[FrameLandmarks]
) -> Callable[[np.ndarray, Similarity], Observations]:
    """A builder of stage 1's observations for the current (alpha, T)."""
    valid = model.landmark_valid
    inner = NON_JAWLINE[valid[NON_JAWLINE]]
    jaw = JAWLINE[valid[JAWLINE]]
    fixed = []
    for fr in frames:
        vids, bary = landmark_vertices(model, inner)
        xy = fr.view.normalized(fr.points_px[inner])
        fixed.append(observations_of(fr.view, fr.index, vids, bary, xy, 1.0, 0))
        near_frontal = fr.yaw_deg is not None and abs(fr.yaw_deg) <= cfg.jaw_max_yaw_deg
        if cfg.jawline == "frontal" and near_frontal and len(jaw):
            vids, bary = landmark_vertices(model, jaw)
            fixed.append(
                observations_of(
                    fr.view, fr.index, vids, bary, fr.view.normalized(fr.points_px[jaw]), 1.0, 0
                )
            )
    base = Observations.concat(fixed)
    if cfg.jawline != "contour" or not len(jaw):
        return lambda alpha, T: base
    cand = jaw_candidates(model)

    def build(alpha: np.ndarray, T: Similarity) -> Observations:
        verts = model.shape(alpha)
        normals = vertex_normals(verts, model.faces)
        parts = [base]
        for fr in frames:
            v = contour_correspondences(fr.view, T, verts, normals, cand, fr.points_px[jaw])
            ok = v >= 0
            if ok.any():
                vv = np.repeat(v[ok][:, None], 3, axis=1)
                bary = np.tile([1.0, 0.0, 0.0], (int(ok.sum()), 1))
                parts.append(
                    observations_of(
                        fr.view,
                        fr.index,
                        vv,
                        bary,
                        fr.view.normalized(fr.points_px[jaw][ok]),
                        1.0,
                        0,
                    )
                )
        return Observations.concat(parts)

    return build
