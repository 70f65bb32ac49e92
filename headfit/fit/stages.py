"""The two-stage fit (paper section 3.3): stage 1, all-pose sampling, stage 2, reuse.

Frames and units:
- model space: mm (the morphable model's frame); SfM space: the COLMAP world frame.
- `T` (a `Similarity`, model to SfM) = `T_opt * T_sim`: `T_sim` from Umeyama on
  landmarks (model landmarks on S(alpha) to the landmarks cast onto G), `T_opt` the
  rigid refinement found by Levenberg-Marquardt (`fit_solve.solve_pose`).
- Model-to-camera for frame n: `cam_from_world_n @ T.matrix` (4x4, with scale).

Stage 1 fits on the detected landmarks of the fit half of the frontal frames.
Stage 2 refits on frames sampled every 15 degrees of azimuth around the head,
with S_front's projected landmarks and the scalp features of `headfit.scalp`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.cameras import View, load_views
from headfit.core.errors import HeadfitError, InputError
from headfit.core.geometry import Similarity, umeyama
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh, write_ply
from headfit.fit.scalp import RIM, filled, normal_features
from headfit.fit.scalp import features as scalp_features
from headfit.fit.solve import (
    Observations,
    keypoints,
    reprojection_px,
    solve_pose,
    solve_shape,
)
from headfit.fit.subject import SubjectConfig, cast_on_g, verify
from headfit.fit.surface import SURFACE_REGIONS, SurfaceTerm
from headfit.models.model import JAWLINE, NON_JAWLINE, MorphableModel, load_model

log = get_logger()
SCHEMA_VERSION = 1
JAWLINES = ("none", "frontal", "contour")
ALLPOSE_SAMPLES = ("auto", "bins", "all")


@dataclass
class FitConfig:
    """Options of the fitting stages (config section `fit`); defaults from the paper."""

    model: str = "open"  # `open` or a model NPZ
    iterations: int = 9  # stage 1
    # Stage 2: with features matched across the outline it keeps converging past 9
    # (benchmark scalp error, mean of six videos: 9 / 15 / 25 iterations 0.947 /
    # 0.886 / 0.862 mm, docs/limits.md)
    stage2_iterations: int = 15
    # Stage 2 holds S_front's face (model space) with this weight, counted in
    # landmarks. On Livia 1600 made the passes agree better (head 2.19 -> 1.69% of
    # the head's width) and S_final's scalp further from G (Table 3 2.3 / 4.1 ->
    # 3.5 / 6.8 mm; stage 2's last iterate); on the benchmark the scalp got worse
    # (docs/limits.md).
    stage2_face_weight: float = 0.0
    # Stage 2's surface term (`headfit.fit.surface`): G's points as 3D targets of the
    # cranium (face, ears and neck left out, and vertices within
    # `surface_ear_margin_mm` of an ear), with this total weight counted in landmarks
    # (0: G's silhouettes only, the paper); pairs further apart than
    # `surface_max_dist` x the head width are left out. On Livia the silhouette IoU
    # rose from 0.886 / 0.894 to 0.910 / 0.905 (the bun, which no outline feature
    # reached); on the fit benchmark the scalp error fell from 0.924 to 0.870 mm
    # (mean of five, docs/limits.md).
    stage2_surface_weight: float = 3000.0
    surface_max_dist: float = 0.14
    surface_region: str = "cranium"  # cranium | head (all but the neck)
    surface_ear_margin_mm: float = 15.0
    lam: float = 100.0  # the prior's weight (lambda), residuals in model mm
    n_components: int = 0  # 0: all of the model's components
    jawline: str = "frontal"  # none | frontal (|yaw| <= jaw_max_yaw_deg) | contour
    jaw_max_yaw_deg: float = 15.0
    # The all-pose sample, the frames stage 2 fits: `bins` (the paper) takes per
    # `azimuth_step_deg` the frame nearest in azimuth within `max_elevation_deg`; `all`
    # takes every registered frame, at any elevation, thinned to `max_sampled_frames`;
    # `auto`: `all` for a photo set (each photo is its own view), `bins` for a video.
    # On Livia `all` made the passes agree (reproducibility 2.22 -> 1.01% of the head's
    # width, docs/limits.md).
    allpose_sample: str = "auto"
    max_sampled_frames: int = 60
    azimuth_step_deg: float = 15.0
    max_elevation_deg: float = 30.0
    scalp_points: int = 13  # 3: the paper's left, top, right; odd n > 3: denser contour
    # weight of a scalp feature against a landmark: 13 scalp features per frame hold
    # the whole upper head against 68 landmarks that hold the face
    scalp_weight: float = 6.0
    scalp_residual: str = "point"  # point: 2D offset; normal: across the contour only
    # normal: where the model outline's normal through its extreme point crosses G's
    # silhouette; extreme: the silhouette's own furthest point (the paper), which
    # slides along a flat contour to its highest bump
    scalp_match: str = "normal"
    scalp_max_offset: float = 0.15  # ignore features further apart than this x head width
    # A frame's scalp features are used only where G's silhouette (grown by 10% of the
    # head's width) holds this share of the projected upper head (else G has a hole
    # there, or is a fragment).
    scalp_min_coverage: float = 0.6
    # skip: no scalp feature where G's silhouette is the rim of a hole in G (its
    # silhouettes mark those pixels); use: every extreme, as the paper. Skipping
    # left the top to the prior and raised a bald-skin subject's scalp error from
    # 2.01 to 2.48 mm (docs/benchmarks.md, "bald"): the rims of G's holes lie near
    # the true outline there.
    scalp_rims: str = "use"
    stage2_start: str = "front"  # front (alpha_front) or mean (the paper's figure 5)
    # S_front's projected landmarks in stage 2: in every sampled frame (the paper) or
    # only where they face the camera
    stage2_landmarks: str = "all"
    # T_opt refines the scale too: Umeyama's scale from landmarks cast onto a jagged
    # G is biased, and the cameras see the true size (the paper's T_opt is rigid).
    pose_scale: bool = True
    min_fit_frames: int = 2
    outlier_factor: float = 3.0  # drop keypoints beyond this times the median error
    # the same for stage 2's scalp features: matched across the outline their errors
    # are small, and 3 times their median dropped the head's sides (docs/limits.md)
    scalp_outlier_factor: float = 10.0
    # The subject's faces, checked against G and the cameras (`headfit.subject`): a
    # face is the subject's when its landmarks lie within `subject_tau` (RMS / the
    # inter-ocular distance) of the consensus of the frames, which must hold at least
    # `subject_min_share` of the frames with a near-frontal face.
    subject_tau: float = 0.15
    subject_min_share: float = 0.5
    # Stage 1 fits on the largest set of fit frames that one head explains within a
    # bound (landmark RMS / IOD, no jawline; RANSAC over pairs of frames): the first
    # of `frame_rms_iod_steps` at which that set is a majority of the fit frames,
    # else `max_frame_rms_iod`, where it must be one. The others are dropped. The
    # tighter bounds leave out dlib's worse faces (turned, seen from above): on the
    # benchmark S_front's face came closer to the truth (docs/limits.md).
    frame_rms_iod_steps: tuple[float, ...] = (0.06, 0.08)
    max_frame_rms_iod: float = 0.12
    # A stage 1 whose fit frames' landmark RMS (no jawline) stays above this share of
    # the inter-ocular distance stops the video: its head would be wrong.
    max_landmark_rms_iod: float = 0.1
    overlay_max_side: int = 960  # overlays are written at this long side (px)

    def __post_init__(self) -> None:
        if self.jawline not in JAWLINES:
            raise HeadfitError(f"fit: jawline must be one of {JAWLINES}, not {self.jawline!r}")
        if self.scalp_residual not in ("normal", "point"):
            raise HeadfitError("fit: scalp_residual must be 'normal' or 'point'")
        if self.stage2_landmarks not in ("all", "visible"):
            raise HeadfitError("fit: stage2_landmarks must be 'all' or 'visible'")
        if self.scalp_match not in ("extreme", "normal"):
            raise HeadfitError("fit: scalp_match must be 'extreme' or 'normal'")
        if self.scalp_rims not in ("skip", "use"):
            raise HeadfitError("fit: scalp_rims must be 'skip' or 'use'")
        if self.allpose_sample not in ALLPOSE_SAMPLES:
            raise HeadfitError(f"fit: allpose_sample must be one of {ALLPOSE_SAMPLES}")
        if self.max_sampled_frames < 2:
            raise HeadfitError("fit: max_sampled_frames must be at least 2")
        if self.stage2_start not in ("front", "mean"):
            raise HeadfitError("fit: stage2_start must be 'front' or 'mean'")
        if self.scalp_points < 3 or self.scalp_points % 2 == 0:
            raise HeadfitError("fit: scalp_points must be odd and at least 3")
        if min(self.iterations, self.stage2_iterations) < 1 or self.lam < 0:
            raise HeadfitError("fit: iterations and stage2_iterations >= 1, lam >= 0")
        if self.stage2_face_weight < 0 or self.stage2_surface_weight < 0:
            raise HeadfitError("fit: stage2_face_weight and stage2_surface_weight must be >= 0")
        if self.surface_max_dist <= 0 or self.surface_ear_margin_mm < 0:
            raise HeadfitError("fit: surface_max_dist must be > 0, surface_ear_margin_mm >= 0")
        if self.surface_region not in SURFACE_REGIONS:
            raise HeadfitError(f"fit: surface_region must be one of {SURFACE_REGIONS}")
        if self.azimuth_step_deg <= 0 or self.scalp_outlier_factor <= 0:
            raise HeadfitError("fit: azimuth_step_deg and scalp_outlier_factor must be > 0")
        if self.min_fit_frames < 2:
            raise HeadfitError("fit: min_fit_frames must be at least 2 (one view has no depth)")
        if min(self.subject_tau, self.max_frame_rms_iod, self.max_landmark_rms_iod) <= 0:
            raise HeadfitError(
                "fit: subject_tau, max_frame_rms_iod and max_landmark_rms_iod must be > 0"
            )
        if any(not 0 < b <= self.max_frame_rms_iod for b in self.frame_rms_iod_steps):
            raise HeadfitError(
                "fit: every frame_rms_iod_steps bound must be > 0 and <= max_frame_rms_iod"
            )
        if not 0 < self.subject_min_share <= 1:
            raise HeadfitError("fit: subject_min_share must be in (0, 1]")

    def components(self, model: MorphableModel) -> int:
        k = self.n_components or model.n_components
        return min(k, model.n_components)


# -- landmarks on G ----------------------------------------------------------------------
def landmarks_on_g(
    scene, views: list[View], points_px: list[np.ndarray], min_share: float = 0.3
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


# -- observations ------------------------------------------------------------------------
def _landmark_vertices(model: MorphableModel, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return model.faces[model.landmark_faces[idx]], model.landmark_bary[idx]


def _obs(
    view: View, frame: int, vids: np.ndarray, bary: np.ndarray, xy: np.ndarray, w: float, kind: int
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


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(
        vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]
    )
    n = np.zeros_like(vertices)
    for j in range(3):
        np.add.at(n, faces[:, j], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def jaw_candidates(model: MorphableModel) -> np.ndarray:
    """Model vertices that can lie on the jaw's occluding contour: face region, between
    the menton and the eyes (model y), in front of the ears."""
    lm = model.landmarks()
    y = model.mean[:, 1]
    z = model.mean[:, 2]
    ok = model.regions["face"] & (y >= lm[8, 1] - 5.0) & (y <= lm[36, 1]) & (z > lm[0, 2] - 30.0)
    return np.nonzero(ok)[0]


def contour_correspondences(
    view: View,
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
    px = view.project(P[on])
    d = np.linalg.norm(px[None] - jaw_px[:, None], axis=2)
    return cand[on][np.nanargmin(d, axis=1)]


@dataclass
class FrameLandmarks:
    view: View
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
        vids, bary = _landmark_vertices(model, inner)
        xy = fr.view.normalized(fr.points_px[inner])
        fixed.append(_obs(fr.view, fr.index, vids, bary, xy, 1.0, 0))
        near_frontal = fr.yaw_deg is not None and abs(fr.yaw_deg) <= cfg.jaw_max_yaw_deg
        if cfg.jawline == "frontal" and near_frontal and len(jaw):
            vids, bary = _landmark_vertices(model, jaw)
            fixed.append(
                _obs(fr.view, fr.index, vids, bary, fr.view.normalized(fr.points_px[jaw]), 1.0, 0)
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
                    _obs(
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


# -- the alternating solve ---------------------------------------------------------------
def align_and_fit(
    model: MorphableModel,
    cfg: FitConfig,
    g_landmarks: np.ndarray,
    build: Callable[[np.ndarray, Similarity], Observations],
    alpha0: np.ndarray,
    fit_shape: bool = True,
    anchor: tuple[np.ndarray, np.ndarray, float] | None = None,
    keep_best: bool = False,
    surface: SurfaceTerm | None = None,
) -> dict[str, Any]:
    """Alternate Umeyama (T_sim), LM (T_opt) and the linear shape fit, `cfg.iterations`
    times, then align the final shape once more. Returns alpha, the transforms of the
    final shape and of the first iteration (S(alpha0)), and per-iteration residuals.

    With `keep_best`, the result is the iterate whose reprojection RMS (inliers) was
    the lowest, not the last: where the observations cannot pin the head down (a
    partial orbit, a coarse G) the alternation can drift away after converging."""
    k = cfg.components(model)
    ok = np.isfinite(g_landmarks).all(axis=1) & model.landmark_valid
    ok[JAWLINE] = False  # contour points do not lie on fixed vertices, nor on G
    if ok.sum() < 6:
        raise HeadfitError(f"fit: only {int(ok.sum())} landmarks on G (need 6) for T_sim")
    alpha = np.asarray(alpha0, dtype=np.float64).copy()
    history: list[dict[str, Any]] = []
    T_prev: Similarity | None = None
    first: dict[str, Any] | None = None
    best: dict[str, Any] | None = None
    n_iter = cfg.iterations if fit_shape else 1
    for i in range(n_iter + 1):
        verts = model.shape(alpha)
        T_sim = umeyama(model.landmarks(verts)[ok], g_landmarks[ok])
        obs = build(alpha, T_prev or T_sim)
        X = keypoints(verts, obs)
        factors = {0: cfg.outlier_factor, 1: cfg.scalp_outlier_factor}
        T, inlier = solve_pose(T_sim, X, obs, factors, cfg.pose_scale)
        err = reprojection_px(T, X, obs)
        row = {
            "iteration": i,
            "scale": T.s,
            "n_keypoints": len(obs),
            "n_inliers": int(inlier.sum()),
            "reprojection_rms_px": _rms(err[inlier]),
            "landmarks_rms_px": _rms(err[inlier & (obs.kind == 0)]),
            "scalp_rms_px": _rms(err[inlier & (obs.kind == 1)]),
        }
        if first is None:
            first = {"T_sim": T_sim, "T": T}
        # an iterate without inliers has no RMS: it is never the best
        rms_i = row["reprojection_rms_px"]
        rms_i = math.inf if rms_i is None else rms_i
        if best is None or rms_i < best["rms"]:
            best = {"rms": rms_i, "i": i, "alpha": alpha, "T": T, "T_sim": T_sim}
            best.update(obs=obs, inlier=inlier)
        T_prev = T
        if i == n_iter or not fit_shape:
            history.append(row)
            break
        extra = surface.anchors(alpha, T) if surface is not None else None
        alpha, rms_mm = solve_shape(model, T, alpha, obs, cfg.lam, k, inlier, anchor, extra)
        row["shape_rms_mm"] = rms_mm
        history.append(row)
        log.debug("iteration %d: %s", i, row)
    chosen = len(history) - 1
    if keep_best and best is not None:
        alpha, T, T_sim = best["alpha"], best["T"], best["T_sim"]
        obs, inlier, chosen = best["obs"], best["inlier"], best["i"]
    for arr in (alpha, T.R, T.t):
        if not np.isfinite(arr).all():
            raise HeadfitError("fit: non-finite result")
    return {
        "chosen_iteration": chosen,
        "alpha": alpha,
        "T_sim": T_sim,
        "T": T,
        "T_opt": T_opt_of(T, T_sim),
        "first": first,
        "history": history,
        "observations": obs,
        "inlier": inlier,
    }


def T_opt_of(T: Similarity, T_sim: Similarity) -> np.ndarray:
    """T_opt (4x4, SfM space) with T = T_opt * T_sim (rigid unless `pose_scale`)."""
    return T.matrix @ np.linalg.inv(T_sim.matrix)


def _rms(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return round(float(np.sqrt((e**2).mean())), 4) if len(e) else None


def _sim_record(T: Similarity) -> dict[str, Any]:
    return {"matrix": T.matrix.tolist(), "scale": T.s}


def sim_from_record(rec: dict[str, Any]) -> Similarity:
    m = np.asarray(rec["matrix"], dtype=np.float64)
    s = float(rec["scale"])
    return Similarity(s, m[:3, :3] / s, m[:3, 3].copy())


def _fit_frames(
    lm: dict[str, Any], views: dict[str, View], names: list[str]
) -> list[FrameLandmarks]:
    by_name = {r["file"]: r for r in lm["frames"]}
    out = []
    for name in names:
        rec = by_name.get(name)
        if name not in views or rec is None or rec.get("face") is None:
            continue
        face = rec["face"]
        out.append(
            FrameLandmarks(
                views[name], len(out), np.asarray(face["points"], float), face.get("yaw_deg")
            )
        )
    return out


def _load_inputs(g_path: Path, sfm_dir: Path, landmarks_path: Path, cfg: FitConfig, threads: int):
    from headfit.core.render import make_scene
    from headfit.faces.landmarks import load as load_landmarks

    model = load_model(cfg.model)
    views = load_views(sfm_dir)
    lm = load_landmarks(landmarks_path)
    verts, faces = read_mesh(g_path)
    scene = make_scene(verts, faces, threads)
    return model, views, lm, scene


def subject_faces(
    model: MorphableModel,
    lm: dict[str, Any],
    views: dict[str, View],
    scene,
    cfg: FitConfig,
    out_dir: Path,
    name: str,
) -> dict[str, Any]:
    """The subject's faces checked against G and the cameras, written to
    `out_dir/faces.json` (the landmarks the fit and the evaluation use)."""
    sub = SubjectConfig(tau=cfg.subject_tau, min_share=cfg.subject_min_share)
    faces = verify(lm, views, scene, model.landmarks(), sub, name)
    atomic.write_json(out_dir / "faces.json", faces)
    return faces


def _frames_on_g(
    lm: dict[str, Any], views: dict[str, View], scene, names: list[str], cfg: FitConfig, name: str
) -> tuple[list[FrameLandmarks], np.ndarray, np.ndarray]:
    """The registered frames among `names` with their landmarks, checked against
    `min_fit_frames`, and the landmarks cast on G."""
    frames = _fit_frames(lm, views, names)
    if len(frames) < cfg.min_fit_frames:
        raise HeadfitError(
            f"{name}: {len(frames)} registered fit frames with landmarks "
            f"({len(names)} chosen), fewer than fit.min_fit_frames={cfg.min_fit_frames}"
        )
    g_lm, hits = landmarks_on_g(scene, [f.view for f in frames], [f.points_px for f in frames])
    return frames, g_lm, hits


def _frame_rms(model: MorphableModel, verts: np.ndarray, T: Similarity, f: FrameLandmarks):
    """RMS (px) between a head's landmarks (no jawline) projected into a frame and the
    detected ones, and as a share of the frame's inter-ocular distance (points 36, 45)."""
    inner = NON_JAWLINE[model.landmark_valid[NON_JAWLINE]]
    X = T.apply(model.landmarks(verts)[inner])
    e = np.linalg.norm(f.view.project(X) - f.points_px[inner], axis=1)
    e = e[np.isfinite(e)]
    rms = float(np.sqrt((e**2).mean())) if len(e) else float("inf")
    iod = max(float(np.linalg.norm(f.points_px[36] - f.points_px[45])), 1.0)
    return rms, rms / iod


def frame_residuals(
    model: MorphableModel, res: dict[str, Any], frames: list[FrameLandmarks]
) -> list[dict[str, Any]]:
    """Per frame: its landmark RMS (px, and / its IOD) under a fitted head."""
    verts = model.shape(res["alpha"])
    out = []
    for f in frames:
        rms, rel = _frame_rms(model, verts, res["T"], f)
        out.append({"file": f.view.name, "rms_px": round(rms, 3), "rms_iod": round(rel, 4)})
    return out


def frame_consensus(
    model: MorphableModel,
    cfg: FitConfig,
    g_lm: np.ndarray,
    frames: list[FrameLandmarks],
    max_pairs: int = 45,
) -> tuple[list[int], list[float], float | None]:
    """RANSAC over frames: the largest set of frames whose landmarks one head explains.

    Each hypothesis is the head (pose and shape, two iterations) fitted to a pair of
    frames; a frame agrees with it when its landmark RMS under it is at most a bound
    of its IOD. The bound is the first of `cfg.frame_rms_iod_steps` (tightest first)
    at which the agreeing set is a majority of the frames, else
    `cfg.max_frame_rms_iod`. Returns the agreeing frames' positions in `frames` (the
    best hypothesis: most frames, then the smallest truncated sum), every frame's
    residual under it, and the bound (None where no pair of frames could be fitted:
    then every frame is kept)."""
    n = len(frames)
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    if len(pairs) > max_pairs:  # evenly spread, deterministic
        pairs = [pairs[int(i)] for i in np.round(np.linspace(0, len(pairs) - 1, max_pairs))]
    quick = dataclasses.replace(cfg, iterations=2)
    hypotheses = []
    for a, b in pairs:
        sub = [dataclasses.replace(frames[a], index=0), dataclasses.replace(frames[b], index=1)]
        try:
            res = align_and_fit(
                model,
                quick,
                g_lm,
                stage1_observations(model, quick, sub),
                np.zeros(model.n_components),
            )
        except HeadfitError:
            continue
        verts = model.shape(res["alpha"])
        hypotheses.append([_frame_rms(model, verts, res["T"], f)[1] for f in frames])
    if not hypotheses:  # no pair could be fitted: nothing to take a consensus from
        return list(range(n)), [0.0] * n, None
    bounds = sorted(cfg.frame_rms_iod_steps) + [cfg.max_frame_rms_iod]
    for bound in bounds:
        best_key, best = None, (list(range(n)), [0.0] * n)
        for rel in hypotheses:
            inl = [i for i, r in enumerate(rel) if r <= bound]
            key = (len(inl), -float(np.minimum(rel, bound).sum()))
            if best_key is None or key > best_key:
                best_key, best = key, (inl, rel)
        if len(best[0]) > n / 2:
            break
    return best[0], best[1], bound


def _fit_rms_iod(rows: list[dict[str, Any]]) -> float:
    """RMS over the fit frames, each frame's errors in units of its own IOD."""
    return float(np.sqrt(np.mean([r["rms_iod"] ** 2 for r in rows])))


# -- stage 1 -----------------------------------------------------------------------------
def stage1(
    g_path: Path | str,
    sfm_dir: Path | str,
    landmarks_path: Path | str,
    out_dir: Path | str,
    cfg: FitConfig | None = None,
    video: str = "",
    threads: int = 1,
) -> dict[str, Any]:
    """Fit pose and shape to the fit-half frontal landmarks of the subject's checked
    faces: `fit/faces.json`, `fit/stage1.json`, `fit/S_front.ply` (model space, mm),
    `fit/S_front_sfm.ply`, `fit/S_mean_sfm.ply`.

    Frames whose faces disagree with the consensus of the frames on G are left out
    (`faces.json`); of the fit frames, stage 1 fits on the largest set that one head
    explains within the tightest bound of `frame_rms_iod_steps` at which it is a
    majority, else within `max_frame_rms_iod`, where it must be one
    (`frame_consensus`), and lists the others. A fit whose landmark RMS stays above
    `max_landmark_rms_iod` stops the video."""
    cfg = cfg or FitConfig()
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    model, views, lm, scene = _load_inputs(
        Path(g_path), Path(sfm_dir), Path(landmarks_path), cfg, threads
    )
    name = video or str(landmarks_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic.remove(out_dir / "stage1.json")  # a stopped fit leaves no result behind
    faces = subject_faces(model, lm, views, scene, cfg, out_dir, name)
    frames, g_lm, hits = _frames_on_g(faces, views, scene, list(faces["fit"]), cfg, name)
    dropped: list[dict[str, Any]] = []
    bound: float | None = None  # two frames: no consensus to take
    if len(frames) >= 3:
        agree, rel, bound = frame_consensus(model, cfg, g_lm, frames)
        if len(agree) <= len(frames) / 2:  # never fit on a minority
            raise HeadfitError(
                f"{name}: stage 1's fit frames do not agree: the largest set that one head "
                f"explains holds {len(agree)} of {len(frames)} (fit.max_frame_rms_iod="
                f"{cfg.max_frame_rms_iod}): the landmarks or the cameras are wrong"
            )
        if len(agree) < len(frames):
            for i, f in enumerate(frames):
                if i not in agree:
                    log.info(
                        "%s: stage 1 drops %s: its landmarks are %.1f%% of its IOD from the "
                        "head that the other fit frames agree on (bound %.0f%%)",
                        name,
                        f.view.name,
                        100 * rel[i],
                        100 * bound,
                    )
                    dropped.append(
                        {
                            "file": f.view.name,
                            "rms_iod": round(rel[i], 4),
                            "bound_iod": bound,
                            "reason": "landmarks disagree with the other fit frames' head",
                        }
                    )
            keep = [frames[i].view.name for i in agree]
            frames, g_lm, hits = _frames_on_g(faces, views, scene, keep, cfg, name)
    build = stage1_observations(model, cfg, frames)
    res = align_and_fit(model, cfg, g_lm, build, np.zeros(model.n_components))
    rows = frame_residuals(model, res, frames)
    rms_iod = _fit_rms_iod(rows)
    if rms_iod > cfg.max_landmark_rms_iod:
        raise HeadfitError(
            f"{name}: stage 1's landmark RMS on its {len(rows)} fit frames is "
            f"{100 * rms_iod:.1f}% of the inter-ocular distance, above "
            f"fit.max_landmark_rms_iod={100 * cfg.max_landmark_rms_iod:.0f}%: the landmarks "
            "and the reconstruction disagree, so the fitted head would be wrong"
        )
    S_front = model.shape(res["alpha"])
    write_ply(out_dir / "S_front.ply", S_front, model.faces)
    write_ply(out_dir / "S_front_sfm.ply", res["T"].apply(S_front), model.faces)
    write_ply(out_dir / "S_mean_sfm.ply", res["first"]["T"].apply(model.mean), model.faces)
    record = {
        "schema_version": SCHEMA_VERSION,
        "stage": 1,
        "model": model.name,
        "alpha_front": res["alpha"].tolist(),
        "T_sim": _sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": _sim_record(res["T"]),
        "T_mean": _sim_record(res["first"]["T"]),
        "residuals": res["history"],
        "frames": [f.view.name for f in frames],
        "frame_residuals": rows,
        "landmarks_rms_iod": round(rms_iod, 4),
        "dropped_frames": dropped,
        "frame_rms_iod_bound": bound,
        "rejected_frames": faces["consensus"]["rejected"],
        "consensus": {
            k: faces["consensus"][k] for k in ("frames_with_faces", "frames_agreeing", "changed")
        },
        "landmarks_on_G": [None if not np.isfinite(p).all() else p.tolist() for p in g_lm],
        "landmark_hits": hits.tolist(),
        "config": dataclasses.asdict(cfg),
        "seconds": round(time.perf_counter() - t0, 3),
        "frames_note": "model-to-camera = cam_from_world @ T.matrix; T = T_opt @ T_sim",
    }
    atomic.write_json(out_dir / "stage1.json", record)
    h = res["history"]
    log.info(
        "%s: stage 1 on %d frames, landmark RMS %.2f px -> %.2f px (%.1f%% IOD) in %.1f s",
        name,
        len(frames),
        h[0]["landmarks_rms_px"],
        h[-1]["landmarks_rms_px"],
        100 * rms_iod,
        record["seconds"],
    )
    return record


# -- all-pose sampling -------------------------------------------------------------------
def camera_angles(T: Similarity, views: dict[str, View]) -> dict[str, tuple[float, float]]:
    """Azimuth and elevation (degrees) of every camera around the head, in model space:
    azimuth 0 in front of the face (+z), 90 at the head's left (+x), elevation up (+y)."""
    Ti = T.inverse()
    out = {}
    for name, v in views.items():
        c = Ti.apply(v.centre[None])[0]
        az = math.degrees(math.atan2(c[0], c[2]))
        el = math.degrees(math.atan2(c[1], math.hypot(c[0], c[2])))
        out[name] = (az, el)
    return out


def sample_frames(
    angles: dict[str, tuple[float, float]], step_deg: float, max_elevation_deg: float
) -> list[dict[str, Any]]:
    """Per azimuth target (0, step, 2 step, ...), the registered frame nearest in azimuth
    with |elevation| <= max, if one lies within half a step."""
    out = []
    names = sorted(angles)
    az = np.array([angles[n][0] for n in names])
    el = np.array([angles[n][1] for n in names])
    ok = np.abs(el) <= max_elevation_deg
    n_targets = max(1, int(round(360.0 / step_deg)))
    used: set[str] = set()
    for i in range(n_targets):
        target = i * step_deg
        d = np.abs((az - target + 180.0) % 360.0 - 180.0)
        d[~ok] = np.inf
        j = int(np.argmin(d))
        if d[j] <= step_deg / 2 and names[j] not in used:
            used.add(names[j])
            out.append(
                {
                    "target_deg": target,
                    "file": names[j],
                    "azimuth_deg": round(float(az[j]), 3),
                    "elevation_deg": round(float(el[j]), 3),
                }
            )
    return out


def spread_frames(angles: dict[str, tuple[float, float]], n_max: int) -> list[dict[str, Any]]:
    """Every frame of `angles` (azimuth, elevation in degrees), or `n_max` of them spread
    over the view directions: farthest-point sampling on the unit sphere, from the frame
    nearest the front of the face (a photo set of hundreds need not cost hundreds)."""
    names = sorted(angles)
    az = np.radians([angles[n][0] for n in names])
    el = np.radians([angles[n][1] for n in names])
    dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    chosen = list(range(len(names)))
    if len(names) > n_max:
        chosen = [int(np.argmax(dirs[:, 2]))]
        gap = 1.0 - dirs @ dirs[chosen[0]]  # 1 - cos: angular distance to the nearest chosen
        while len(chosen) < n_max:
            j = int(np.argmax(gap))
            chosen.append(j)
            gap = np.minimum(gap, 1.0 - dirs @ dirs[j])
    return [
        {
            "file": names[j],
            "azimuth_deg": round(float(np.degrees(az[j])), 3),
            "elevation_deg": round(float(np.degrees(el[j])), 3),
        }
        for j in sorted(chosen)
    ]


def sample_mode(cfg: FitConfig, source_type: str | None) -> str:
    """`bins` or `all`: what `allpose_sample: auto` means for this source."""
    if cfg.allpose_sample != "auto":
        return cfg.allpose_sample
    return "all" if source_type == "images" else "bins"


def allpose(
    stage1_json: Path | str,
    sfm_dir: Path | str,
    out_path: Path | str,
    cfg: FitConfig | None = None,
    frames_meta: Path | str | None = None,
) -> dict[str, Any]:
    """`fit/allpose.json`: the frames stage 2 fits (`fit.allpose_sample`; the source type
    comes from `frames_meta`, the frames stage's `frames.json`), and every registered
    frame's angles."""
    cfg = cfg or FitConfig()
    s1 = atomic.read_json(stage1_json)
    views = load_views(sfm_dir)
    angles = camera_angles(sim_from_record(s1["T"]), views)
    source_type = atomic.read_json(frames_meta).get("source_type") if frames_meta else None
    mode = sample_mode(cfg, source_type)
    if mode == "all":
        sampled = spread_frames(angles, cfg.max_sampled_frames)
    else:
        sampled = sample_frames(angles, cfg.azimuth_step_deg, cfg.max_elevation_deg)
    if not sampled:
        raise HeadfitError(
            f"{sfm_dir}: no registered frame within {cfg.max_elevation_deg} degrees of elevation"
        )
    record = {
        "schema_version": SCHEMA_VERSION,
        "sample": mode,
        "source_type": source_type,
        "step_deg": cfg.azimuth_step_deg,
        "max_elevation_deg": cfg.max_elevation_deg,
        "max_sampled_frames": cfg.max_sampled_frames,
        "sampled": sampled,
        "angles": {
            n: {"azimuth_deg": round(a, 3), "elevation_deg": round(e, 3)}
            for n, (a, e) in angles.items()
        },
    }
    atomic.write_json(out_path, record)
    log.info("all-pose (%s): %d frames sampled of %d registered", mode, len(sampled), len(views))
    return record


# -- stage 2 -----------------------------------------------------------------------------
def read_mask(path: Path) -> np.ndarray:
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise InputError(path, "silhouette missing or unreadable")
    return mask


def stage2_observations(
    model: MorphableModel,
    cfg: FitConfig,
    views: list[View],
    mask_paths: list[Path],
    S_front: np.ndarray,
    T_front: Similarity,
) -> Callable[[np.ndarray, Similarity], Observations]:
    """Builder of stage 2's observations: S_front's projected landmarks (fixed) and the
    scalp features, recomputed from the current (alpha, T). The masks (G's silhouettes
    in `views`, `mask_paths`) are read one at a time and only what the features read
    is kept: a photo set's 60 full-size masks would otherwise be held twice."""
    valid = np.nonzero(model.landmark_valid)[0]
    vids, bary = _landmark_vertices(model, valid)
    X_front = model.landmarks(S_front)[valid]
    normals = vertex_normals(S_front, model.faces)
    n_lm = np.einsum("lk,lkc->lc", bary, normals[vids])  # (L, 3) model space
    fixed = []
    for i, v in enumerate(views):
        P = v.to_camera(T_front.apply(X_front))
        front = P[:, 2] > 0
        if cfg.stage2_landmarks == "visible":
            # only where the face turns towards the camera: behind the head, S_front's
            # landmarks say nothing of the image and would only hold the fit to S_front
            n_cam = n_lm @ T_front.R.T @ v.R.T
            front &= (n_cam * P).sum(axis=1) < 0
        xy = P[front, :2] / P[front, 2:3]
        fixed.append(_obs(v, i, vids[front], bary[front], xy, 1.0, 0))
    base = Observations.concat(fixed)
    scalp = np.nonzero(model.regions["scalp_top"])[0]
    # Scalp features come only from views where G's silhouette holds S_front's upper
    # head (G has no hole there and is not a fragment). Decided once, on stage 1's
    # fit: a model shrinking into a fragment would otherwise come to pass the test.
    eligible = []
    masks = []  # per view: G's silhouette, or (normal matching) its filled outline
    for v, path in zip(views, mask_paths, strict=True):
        mask = read_mask(path)
        px = v.project(T_front.apply(S_front[scalp]))
        px = px[np.isfinite(px).all(axis=1)]
        width = float(np.ptp(px[:, 0])) if len(px) else 0.0
        eligible.append(
            len(px) >= 3 and silhouette_covers(mask, px, int(0.1 * width)) >= cfg.scalp_min_coverage
        )
        if cfg.scalp_match == "normal":
            # matched along normals, a hole seen through G is not the outline; the
            # rims of G's holes stay marked (RIM, inside) where the match reads them
            solid = filled(mask)
            solid[mask == RIM] = RIM
            mask = solid
        masks.append(mask)
    if not any(eligible):
        log.warning("stage 2: G's silhouette holds the upper head in none of the sampled frames")
    elif not all(eligible):
        log.info(
            "stage 2: scalp features from %d of %d sampled frames", sum(eligible), len(eligible)
        )

    def build(alpha: np.ndarray, T: Similarity) -> Observations:
        verts = model.shape(alpha)
        up_pts = T.apply(np.array([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0]]))
        parts = [base]
        for i, (v, mask) in enumerate(zip(views, masks, strict=True)):
            px = v.project(T.apply(verts[scalp]))
            o_up = v.project(up_pts)
            up = o_up[1] - o_up[0]  # the head's +y axis, in the image
            if not np.isfinite(up).all() or np.linalg.norm(up) < 1e-6:
                continue
            ok = np.isfinite(px).all(axis=1)
            if ok.sum() < 3:
                continue
            # The head's projected size: offsets beyond a share of it are G's
            # holes or background, not the scalp.
            width = float(np.ptp(px[ok] @ np.array([up[1], -up[0]]) / np.linalg.norm(up)))
            if not eligible[i]:
                continue
            args = (px, scalp, up, mask, cfg.scalp_points, cfg.scalp_max_offset * width)
            skip = cfg.scalp_rims == "skip"
            if cfg.scalp_match == "normal":
                sf = normal_features(*args, skip_rims=skip, solid=mask)
            else:
                sf = scalp_features(*args, skip_rims=skip)
            if len(sf.vertex) and cfg.scalp_residual == "normal":
                # An extreme point is only defined across the contour: keep the
                # silhouette's offset along the direction, none along the tangent.
                off = ((sf.image_px - sf.model_px) * sf.direction).sum(1, keepdims=True)
                sf.image_px = sf.model_px + off * sf.direction
            if len(sf.vertex):
                vv = np.repeat(sf.vertex[:, None], 3, axis=1)
                b = np.tile([1.0, 0.0, 0.0], (len(sf.vertex), 1))
                parts.append(_obs(v, i, vv, b, v.normalized(sf.image_px), cfg.scalp_weight, 1))
        return Observations.concat(parts)

    return build


def silhouette_covers(mask: np.ndarray, px: np.ndarray, margin: int = 5) -> float:
    """Share of the projected points (N, 2) inside the silhouette grown by `margin` px."""
    grown = cv2.dilate((mask > 0).astype(np.uint8), np.ones((2 * margin + 1,) * 2, np.uint8))
    u = np.clip(px[:, 0].astype(int), 0, mask.shape[1] - 1)
    v = np.clip(px[:, 1].astype(int), 0, mask.shape[0] - 1)
    inside = (
        (px[:, 0] >= 0) & (px[:, 0] < mask.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < mask.shape[0])
    )
    return float((inside & (grown[v, u] > 0)).mean())


def poses_record(
    T: Similarity, views: dict[str, View], angles: dict[str, tuple[float, float]], sampled: set[str]
) -> dict[str, Any]:
    frames = {}
    for name, v in views.items():
        cam = v.camera
        frames[name] = {
            "model_to_camera": (v.cam_from_world @ T.matrix).tolist(),
            "cam_from_world": v.cam_from_world.tolist(),
            "azimuth_deg": round(angles[name][0], 3),
            "elevation_deg": round(angles[name][1], 3),
            "sampled": name in sampled,
            "camera": {
                "model": cam.model.name,
                "width": int(cam.width),
                "height": int(cam.height),
                "params": [float(p) for p in cam.params],
            },
        }
    return {
        "schema_version": SCHEMA_VERSION,
        "convention": "x_cam = model_to_camera @ [x_model_mm, 1]; then the COLMAP camera "
        "(pixel centres at +0.5)",
        "model_to_sfm": _sim_record(T),
        "frames": frames,
    }


def _write_final(out_dir: Path, model: MorphableModel, alpha: np.ndarray, T: Similarity) -> None:
    S = model.shape(alpha)
    write_ply(out_dir / "S_final.ply", S, model.faces)
    write_ply(out_dir / "S_final_sfm.ply", T.apply(S), model.faces)


def stage2(
    stage1_json: Path | str,
    allpose_json: Path | str,
    silhouettes_dir: Path | str,
    g_path: Path | str,
    sfm_dir: Path | str,
    out_dir: Path | str,
    cfg: FitConfig | None = None,
    video: str = "",
    threads: int = 1,
) -> dict[str, Any]:
    """All-pose fit with adaptive scalp features: `fit/stage2.json`, `fit/S_final.ply`
    (model space, mm), `fit/S_final_sfm.ply` and `fit/poses.json`."""
    cfg = cfg or FitConfig()
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model = load_model(cfg.model)
    views = load_views(sfm_dir)
    s1 = atomic.read_json(stage1_json)
    ap = atomic.read_json(allpose_json)
    g_lm = np.array([[np.nan] * 3 if p is None else p for p in s1["landmarks_on_G"]], dtype=float)
    alpha_front = np.asarray(s1["alpha_front"], dtype=float)
    T_front = sim_from_record(s1["T"])
    names = [s["file"] for s in ap["sampled"] if s["file"] in views]
    if not names:
        raise HeadfitError(f"{allpose_json}: no sampled frame is registered")
    sil = Path(silhouettes_dir)
    masks = [sil / (Path(n).stem + ".png") for n in names]
    S_front = model.shape(alpha_front)
    build = stage2_observations(model, cfg, [views[n] for n in names], masks, S_front, T_front)
    alpha0 = alpha_front if cfg.stage2_start == "front" else np.zeros(model.n_components)
    cfg2 = dataclasses.replace(cfg, iterations=cfg.stage2_iterations)
    face = np.nonzero(model.regions["face"])[0]
    anchor = (face, S_front[face], cfg.stage2_face_weight)
    surface = None
    if cfg.stage2_surface_weight > 0:
        g_sfm, _ = read_mesh(g_path)
        surface = SurfaceTerm(
            model,
            g_sfm,
            cfg.stage2_surface_weight,
            cfg.surface_max_dist,
            region=cfg.surface_region,
            ear_margin_mm=cfg.surface_ear_margin_mm,
        )
    res = align_and_fit(
        model, cfg2, g_lm, build, alpha0, anchor=anchor, keep_best=True, surface=surface
    )
    T = res["T"]
    _write_final(out_dir, model, res["alpha"], T)
    angles = camera_angles(T, views)
    atomic.write_json(out_dir / "poses.json", poses_record(T, views, angles, set(names)))
    obs = res["observations"]
    record = {
        "schema_version": SCHEMA_VERSION,
        "stage": 2,
        "model": model.name,
        "alpha_final": res["alpha"].tolist(),
        "alpha_front": alpha_front.tolist(),
        "T_sim": _sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": _sim_record(T),
        "residuals": res["history"],
        "chosen_iteration": res["chosen_iteration"],
        "frames": names,
        "n_scalp_features": int((obs.kind == 1).sum()),
        "config": dataclasses.asdict(cfg),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    atomic.write_json(out_dir / "stage2.json", record)
    h = res["history"]
    log.info(
        "%s: stage 2 on %d frames (%d scalp features), RMS %.2f px -> %.2f px "
        "(iterate %d kept) in %.1f s",
        video or stage1_json,
        len(names),
        record["n_scalp_features"],
        h[0]["reprojection_rms_px"],
        h[res["chosen_iteration"]]["reprojection_rms_px"],
        res["chosen_iteration"],
        record["seconds"],
    )
    return record


# -- reuse of a fitted head --------------------------------------------------------------
def reference_alpha(reference: Path | str) -> tuple[np.ndarray, str]:
    """alpha_final of a fitted head: a `fit/` folder or its `stage2.json`."""
    ref = Path(reference)
    path = ref / "stage2.json" if ref.is_dir() else ref
    if not path.is_file():
        raise InputError(ref, "reference fitted head: no stage2.json")
    rec = atomic.read_json(path)
    if "alpha_final" not in rec:
        raise InputError(path, "reference fitted head: no alpha_final")
    return np.asarray(rec["alpha_final"], dtype=float), rec.get("model", "")


def reuse(
    reference: Path | str,
    g_path: Path | str,
    sfm_dir: Path | str,
    landmarks_path: Path | str,
    out_dir: Path | str,
    cfg: FitConfig | None = None,
    video: str = "",
    threads: int = 1,
) -> dict[str, Any]:
    """Map a head fitted on another video onto this one: T_sim and T_opt only (the
    paper's figure 9). Writes the same files as stage 2."""
    cfg = cfg or FitConfig()
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model, views, lm, scene = _load_inputs(
        Path(g_path), Path(sfm_dir), Path(landmarks_path), cfg, threads
    )
    alpha, ref_model = reference_alpha(reference)
    if ref_model and ref_model != model.name:
        raise InputError(
            reference, f"reference was fitted with model {ref_model!r}, not {model.name!r}"
        )
    if alpha.shape != (model.n_components,):
        raise InputError(
            reference, f"alpha has {alpha.shape[0]} entries, the model {model.n_components}"
        )
    name = video or str(landmarks_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    faces = subject_faces(model, lm, views, scene, cfg, out_dir, name)
    frames, g_lm, _ = _frames_on_g(faces, views, scene, faces["frontal"], cfg, name)
    res = align_and_fit(
        model, cfg, g_lm, stage1_observations(model, cfg, frames), alpha, fit_shape=False
    )
    T = res["T"]
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_final(out_dir, model, alpha, T)
    angles = camera_angles(T, views)
    sampled = sample_frames(angles, cfg.azimuth_step_deg, cfg.max_elevation_deg)
    names = {s["file"] for s in sampled}
    atomic.write_json(out_dir / "poses.json", poses_record(T, views, angles, names))
    record = {
        "schema_version": SCHEMA_VERSION,
        "stage": "reuse",
        "reference": str(reference),
        "model": model.name,
        "alpha_final": alpha.tolist(),
        "T_sim": _sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": _sim_record(T),
        "residuals": res["history"],
        "frames": [f.view.name for f in frames],
        "sampled": sampled,
        "config": dataclasses.asdict(cfg),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    atomic.write_json(out_dir / "stage2.json", record)
    log.info(
        "%s: reference head mapped, landmark RMS %.2f px",
        video or reference,
        res["history"][-1]["landmarks_rms_px"],
    )
    return record
