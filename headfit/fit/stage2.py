"""Stage 2 (paper section 3.3): the head refitted on the all-pose frames, with
S_front's projected landmarks, the scalp features of `headfit.fit.scalp` matched on
G's silhouettes and the surface term of `headfit.fit.surface`; and the reuse of a
head fitted on another video. Model space in mm, SfM space the COLMAP world frame."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, load_cameras
from headfit.core.errors import HeadfitError, InputError
from headfit.core.geometry import Similarity, vertex_normals
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh
from headfit.fit.config import SCHEMA_VERSION, FitConfig
from headfit.fit.hair_cover import covered_vertices
from headfit.fit.observations import (
    landmark_vertices,
    observations_of,
    stage1_observations,
)
from headfit.fit.records import (
    poses_record,
    sim_from_record,
    sim_record,
    write_final,
)
from headfit.fit.sampling import camera_angles, sample_frames
from headfit.fit.scalp import RIM, filled, normal_features
from headfit.fit.scalp import features as scalp_features
from headfit.fit.solve import (
    Observations,
)
from headfit.fit.stage1 import (
    align_and_fit,
    frames_on_g,
    load_inputs,
    subject_faces,
)
from headfit.fit.surface import SurfaceTerm
from headfit.models.model import MorphableModel, load_model

log = get_logger()


def read_mask(path: Path) -> np.ndarray:
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise InputError(path, "silhouette missing or unreadable")
    return mask


def stage2_observations(
    model: MorphableModel,
    cfg: FitConfig,
    views: list[Camera],
    mask_paths: list[Path],
    S_front: np.ndarray,
    T_front: Similarity,
    covered: np.ndarray | None = None,
) -> Callable[[np.ndarray, Similarity], Observations]:
    """Builder of stage 2's observations: S_front's projected landmarks (fixed) and the
    scalp features, recomputed from the current (alpha, T). The masks (G's silhouettes
    in `views`, `mask_paths`) are read one at a time and only what the features read
    is kept: a photo set's 60 full-size masks would otherwise be held twice. On the
    vertices hair covers (`covered`, V bool) a feature whose silhouette lies outside
    the model's outline is the hair's and is left out; one inside it is kept."""
    valid = np.nonzero(model.landmark_valid)[0]
    vids, bary = landmark_vertices(model, valid)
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
        fixed.append(observations_of(v, i, vids[front], bary[front], xy, 1.0, 0))
    base = Observations.concat(fixed)
    scalp = np.nonzero(model.regions["scalp_top"])[0]
    # Scalp features come only from views where G's silhouette holds S_front's upper
    # head (G has no hole there and is not a fragment). Decided once, on stage 1's
    # fit: a model shrinking into a fragment would otherwise come to pass the test.
    eligible = []
    masks = []  # per view: G's silhouette, or (normal matching) its filled outline
    for v, path in zip(views, mask_paths, strict=True):
        mask = read_mask(path)
        px = v.project(T_front.apply(S_front[scalp]))[0]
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
            px = v.project(T.apply(verts[scalp]))[0]
            o_up = v.project(up_pts)[0]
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
            if len(sf.vertex) and covered is not None:
                off_px = ((sf.image_px - sf.model_px) * sf.direction).sum(1)
                # the offset in model mm at the vertex's depth: beyond hair_min_mm
                # outside the outline it is hair wherever it is
                z = v.to_camera(T.apply(verts[sf.vertex]))[:, 2]
                off_mm = off_px * z / (v.K[0, 0] * T.s)
                keep = ~(covered[sf.vertex] & (off_px > 0)) & (off_mm <= cfg.hair_min_mm)
                sf.vertex, sf.model_px = sf.vertex[keep], sf.model_px[keep]
                sf.image_px, sf.direction = sf.image_px[keep], sf.direction[keep]
            if len(sf.vertex) and cfg.scalp_residual == "normal":
                # An extreme point is only defined across the contour: keep the
                # silhouette's offset along the direction, none along the tangent.
                off = ((sf.image_px - sf.model_px) * sf.direction).sum(1, keepdims=True)
                sf.image_px = sf.model_px + off * sf.direction
            if len(sf.vertex):
                vv = np.repeat(sf.vertex[:, None], 3, axis=1)
                b = np.tile([1.0, 0.0, 0.0], (len(sf.vertex), 1))
                parts.append(
                    observations_of(v, i, vv, b, v.normalized(sf.image_px), cfg.scalp_weight, 1)
                )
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


def stop_reason(history: list[dict[str, Any]], converged: bool, cfg: FitConfig) -> dict[str, Any]:
    """Why the alternation stopped and how far its last shape solve still moved the
    head (RMS over vertices, mm). Unconverged, it keeps the iterate with the lowest
    reprojection RMS, and a last step well above the tolerance says that iterate
    depends on where it stopped."""
    steps = [r["shape_step_mm"] for r in history if "shape_step_mm" in r]
    if converged:
        reason = (
            f"converged: a shape solve moved the head by < fit.stage2_tol_mm={cfg.stage2_tol_mm}"
        )
    else:
        reason = f"the iteration limit (fit.stage2_iterations={cfg.stage2_iterations})"
    return {
        "converged": converged,
        "tol_mm": cfg.stage2_tol_mm,
        "reason": reason,
        "last_shape_step_mm": steps[-1] if steps else None,
        "max_shape_step_mm": max(steps) if steps else None,
    }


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
    frames_dir: Path | str | None = None,
) -> dict[str, Any]:
    """All-pose fit with adaptive scalp features: `fit/stage2.json`, `fit/S_final.ply`
    (model space, mm), `fit/S_final_sfm.ply` and `fit/poses.json`. With `frames_dir`
    (the frames the cameras took) hair is also told from skin by its colour."""
    cfg = cfg or FitConfig()
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model = load_model(cfg.model)
    views = load_cameras(sfm_dir)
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
    g_sfm, g_faces = read_mesh(g_path)
    frames = None
    if frames_dir is not None:
        frames = ([views[n] for n in names], [Path(frames_dir) / n for n in names])
        missing = [p for p in frames[1] if not p.is_file()]
        if missing:
            raise InputError(missing[0], "frame missing: stage 2 reads the hair's colour there")
    covered, cover = covered_vertices(
        model, S_front, T_front, g_sfm, g_faces, cfg.hair_min_mm, frames, cfg.hair_colour_k
    )
    hair = covered if covered.any() else None
    build = stage2_observations(
        model, cfg, [views[n] for n in names], masks, S_front, T_front, hair
    )
    alpha0 = alpha_front if cfg.stage2_start == "front" else np.zeros(model.n_components)
    cfg2 = dataclasses.replace(cfg, iterations=cfg.stage2_iterations)
    face = np.nonzero(model.regions["face"])[0]
    anchor = (face, S_front[face], cfg.stage2_face_weight)
    surface = None
    if cfg.stage2_surface_weight > 0:
        surface = SurfaceTerm(
            model,
            g_sfm,
            cfg.stage2_surface_weight,
            cfg.surface_max_dist,
            region=cfg.surface_region,
            ear_margin_mm=cfg.surface_ear_margin_mm,
            covered=hair,
            hair_min_mm=cfg.hair_min_mm,
        )
    res = align_and_fit(
        model,
        cfg2,
        g_lm,
        build,
        alpha0,
        anchor=anchor,
        keep_best=True,
        surface=surface,
        pose_iterations=cfg.stage2_pose_iterations,
        tol_mm=cfg.stage2_tol_mm,
    )
    T = res["T"]
    layer = write_final(out_dir, model, res["alpha"], T, g_path, cfg)
    angles = camera_angles(T, views)
    atomic.write_json(out_dir / "poses.json", poses_record(T, views, angles, set(names)))
    obs = res["observations"]
    record = {
        "schema_version": SCHEMA_VERSION,
        "stage": 2,
        "model": model.name,
        "alpha_final": res["alpha"].tolist(),
        "alpha_front": alpha_front.tolist(),
        "T_sim": sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": sim_record(T),
        "residuals": res["history"],
        "chosen_iteration": res["chosen_iteration"],
        "stopped": stop_reason(res["history"], res["converged"], cfg),
        "frames": names,
        "n_scalp_features": int((obs.kind == 1).sum()),
        "hair_cover": cover,
        "hair_layer": layer,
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
    model, views, lm, scene = load_inputs(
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
    frames, g_lm, _ = frames_on_g(faces, views, scene, faces["frontal"], cfg, name)
    res = align_and_fit(
        model, cfg, g_lm, stage1_observations(model, cfg, frames), alpha, fit_shape=False
    )
    T = res["T"]
    out_dir.mkdir(parents=True, exist_ok=True)
    hair = write_final(out_dir, model, alpha, T, g_path, cfg)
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
        "T_sim": sim_record(res["T_sim"]),
        "T_opt": res["T_opt"].tolist(),
        "T": sim_record(T),
        "residuals": res["history"],
        "frames": [f.view.name for f in frames],
        "sampled": sampled,
        "hair_layer": hair,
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
