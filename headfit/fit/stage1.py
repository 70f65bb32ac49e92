"""Stage 1 (paper section 3.3): the head fitted to the detected landmarks of the fit
half of the frontal frames, after the subject's faces are checked against G and the
frames that one head explains are found (`frame_consensus`).

`align_and_fit` is the alternation both stages run: `T_sim` by Umeyama on landmarks
(model landmarks on S(alpha) to those cast onto G), `T_opt` by Levenberg-Marquardt
on the reprojection error (`headfit.fit.solve.solve_pose`), then alpha in closed
form (eq. 5). Model space in mm, SfM space the COLMAP world frame."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, load_cameras
from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity, umeyama
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh, write_ply
from headfit.fit.config import SCHEMA_VERSION, FitConfig
from headfit.fit.observations import (
    FrameLandmarks,
    landmarks_on_g,
    stage1_observations,
)
from headfit.fit.records import (
    T_opt_of,
    rms,
    sim_record,
)
from headfit.fit.solve import (
    Observations,
    keypoints,
    reprojection_px,
    solve_pose,
    solve_shape,
)
from headfit.fit.subject import SubjectConfig, verify
from headfit.fit.surface import SurfaceTerm
from headfit.models.model import JAWLINE, NON_JAWLINE, MorphableModel, load_model

log = get_logger()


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
    pose_iterations: int | None = None,
    tol_mm: float = 0.0,
) -> dict[str, Any]:
    """Alternate Umeyama (T_sim), LM (T_opt) and the linear shape fit, `cfg.iterations`
    times, then align the final shape once more. Returns alpha, the transforms of the
    final shape and of the first iteration (S(alpha0)), and per-iteration residuals.

    With `keep_best`, the result is the iterate whose reprojection RMS (inliers) was
    the lowest, not the last: where the observations cannot pin the head down (a
    partial orbit, a coarse G) the alternation can drift away after converging.

    With `pose_iterations`, T's scale is solved in the first that many iterations
    only and then held, the rigid pose still solved each time from the last, and
    the shape steps halved: with the scale free, the pose's scale and the shape's
    size trade off without end (a gauge only the prior holds), and a match that
    flips between two shapes would keep the loop cycling. With `tol_mm` > 0 the loop
    stops once a shape solve moves the head by less than that (RMS over the
    vertices, mm) and returns that last iterate."""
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
    converged = False
    n_iter = cfg.iterations if fit_shape else 1
    for i in range(n_iter + 1):
        verts = model.shape(alpha)
        T_sim = umeyama(model.landmarks(verts)[ok], g_landmarks[ok])
        obs = build(alpha, T_prev or T_sim)
        X = keypoints(verts, obs)
        factors = {0: cfg.outlier_factor, 1: cfg.scalp_outlier_factor}
        if pose_iterations is not None and i > pose_iterations and T_prev is not None:
            # the scale held from here on: with it free, the pose's scale and the
            # shape's size trade off against each other without end (a gauge only
            # the prior holds); the rigid pose still follows the shape
            T, inlier = solve_pose(T_prev, X, obs, factors, False)
        else:
            T, inlier = solve_pose(T_sim, X, obs, factors, cfg.pose_scale)
        err = reprojection_px(T, X, obs)
        row = {
            "iteration": i,
            "scale": T.s,
            "n_keypoints": len(obs),
            "n_inliers": int(inlier.sum()),
            "reprojection_rms_px": rms(err[inlier]),
            "landmarks_rms_px": rms(err[inlier & (obs.kind == 0)]),
            "scalp_rms_px": rms(err[inlier & (obs.kind == 1)]),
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
        if i == n_iter or not fit_shape or converged:
            history.append(row)
            break
        extra = surface.anchors(alpha, T) if surface is not None else None
        before = alpha
        alpha, rms_mm = solve_shape(model, T, alpha, obs, cfg.lam, k, inlier, anchor, extra)
        if pose_iterations is not None and i >= pose_iterations:
            # half steps once the pose is held: a match or inlier that flips between
            # two shapes would otherwise keep the loop in a cycle between them
            alpha = 0.5 * (before + alpha)
        row["shape_rms_mm"] = rms_mm
        # how far this shape solve moved the head: RMS over vertices (mm; U's columns
        # are orthonormal, so it is |d alpha| / sqrt(V)), the alternation's step
        row["shape_step_mm"] = round(
            float(np.linalg.norm(alpha - before) / math.sqrt(model.n_vertices)), 5
        )
        history.append(row)
        log.debug("iteration %d: %s", i, row)
        # the next pass evaluates this shape and ends the loop
        converged = tol_mm > 0 and row["shape_step_mm"] < tol_mm
        if pose_iterations is not None:
            converged &= i >= pose_iterations
    chosen = len(history) - 1
    if keep_best and best is not None and not converged:
        alpha, T, T_sim = best["alpha"], best["T"], best["T_sim"]
        obs, inlier, chosen = best["obs"], best["inlier"], best["i"]
    for arr in (alpha, T.R, T.t):
        if not np.isfinite(arr).all():
            raise HeadfitError("fit: non-finite result")
    return {
        "converged": converged,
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


def fit_frames(
    lm: dict[str, Any], views: dict[str, Camera], names: list[str]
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


def load_inputs(g_path: Path, sfm_dir: Path, landmarks_path: Path, cfg: FitConfig, threads: int):
    from headfit.core.render import make_scene
    from headfit.faces.landmarks import load as load_landmarks

    model = load_model(cfg.model)
    views = load_cameras(sfm_dir)
    lm = load_landmarks(landmarks_path)
    verts, faces = read_mesh(g_path)
    scene = make_scene(verts, faces, threads)
    return model, views, lm, scene


def subject_faces(
    model: MorphableModel,
    lm: dict[str, Any],
    views: dict[str, Camera],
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


def frames_on_g(
    lm: dict[str, Any], views: dict[str, Camera], scene, names: list[str], cfg: FitConfig, name: str
) -> tuple[list[FrameLandmarks], np.ndarray, np.ndarray]:
    """The registered frames among `names` with their landmarks, checked against
    `min_fit_frames`, and the landmarks cast on G."""
    frames = fit_frames(lm, views, names)
    if len(frames) < cfg.min_fit_frames:
        raise HeadfitError(
            f"{name}: {len(frames)} registered fit frames with landmarks "
            f"({len(names)} chosen), fewer than fit.min_fit_frames={cfg.min_fit_frames}"
        )
    g_lm, hits = landmarks_on_g(scene, [f.view for f in frames], [f.points_px for f in frames])
    return frames, g_lm, hits


def frame_rms(model: MorphableModel, verts: np.ndarray, T: Similarity, f: FrameLandmarks):
    """RMS (px) between a head's landmarks (no jawline) projected into a frame and the
    detected ones, and as a share of the frame's inter-ocular distance (points 36, 45)."""
    inner = NON_JAWLINE[model.landmark_valid[NON_JAWLINE]]
    X = T.apply(model.landmarks(verts)[inner])
    e = np.linalg.norm(f.view.project(X)[0] - f.points_px[inner], axis=1)
    e = e[np.isfinite(e)]
    rms_px = float(np.sqrt((e**2).mean())) if len(e) else float("inf")
    iod = max(float(np.linalg.norm(f.points_px[36] - f.points_px[45])), 1.0)
    return rms_px, rms_px / iod


def frame_residuals(
    model: MorphableModel, res: dict[str, Any], frames: list[FrameLandmarks]
) -> list[dict[str, Any]]:
    """Per frame: its landmark RMS (px, and / its IOD) under a fitted head."""
    verts = model.shape(res["alpha"])
    out = []
    for f in frames:
        rms_px, rel = frame_rms(model, verts, res["T"], f)
        out.append({"file": f.view.name, "rms_px": round(rms_px, 3), "rms_iod": round(rel, 4)})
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
        hypotheses.append([frame_rms(model, verts, res["T"], f)[1] for f in frames])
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


def fit_rms_iod(rows: list[dict[str, Any]]) -> float:
    """RMS over the fit frames, each frame's errors in units of its own IOD."""
    return float(np.sqrt(np.mean([r["rms_iod"] ** 2 for r in rows])))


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
    model, views, lm, scene = load_inputs(
        Path(g_path), Path(sfm_dir), Path(landmarks_path), cfg, threads
    )
    name = video or str(landmarks_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic.remove(out_dir / "stage1.json")  # a stopped fit leaves no result behind
    faces = subject_faces(model, lm, views, scene, cfg, out_dir, name)
    frames, g_lm, hits = frames_on_g(faces, views, scene, list(faces["fit"]), cfg, name)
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
            frames, g_lm, hits = frames_on_g(faces, views, scene, keep, cfg, name)
    build = stage1_observations(model, cfg, frames)
    res = align_and_fit(model, cfg, g_lm, build, np.zeros(model.n_components))
    rows = frame_residuals(model, res, frames)
    rms_iod = fit_rms_iod(rows)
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
        "T_sim": sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": sim_record(res["T"]),
        "T_mean": sim_record(res["first"]["T"]),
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
