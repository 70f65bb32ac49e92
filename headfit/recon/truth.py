"""Reconstruction accuracy against a synthetic ground truth (the synthesiser's truth folder).

SfM space has an unknown similarity to the truth's world frame (model space, mm):
`sfm_to_truth` estimates it from the camera centres (Umeyama), and every error is
reported in true mm or relative to the orbit radius.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.errors import InputError
from headfit.core.geometry import Similarity, camera_centres, rotation_angle_deg, umeyama


def truth_dir(folder: Path | str) -> Path:
    """The folder holding truth.json and mesh.ply: `folder` itself or `folder/truth`
    (the sample sheet's `ground_truth` column may name either)."""
    folder = Path(folder)
    for cand in (folder, folder / "truth"):
        if (cand / "truth.json").is_file():
            return cand
    raise InputError(folder, "ground_truth folder has no truth.json (nor truth/truth.json)")


def read_truth(folder: Path | str) -> dict[str, Any]:
    from headfit.core.atomic import read_json

    return read_json(truth_dir(folder) / "truth.json")


def matched_cameras(images: dict[str, np.ndarray], meta: dict, truth: dict):
    """(names, sfm cam_from_world (N,4,4), true cam_from_world (N,4,4)) for frames in both.

    `images` maps frame file names to their SfM cam_from_world; frames map to the
    truth through their `source_index` in frames.json.
    """
    by_source = {int(f["index"]): np.asarray(f["cam_from_world"]) for f in truth["frames"]}
    names, est, ref = [], [], []
    for f in meta["frames"]:
        if f["file"] in images and int(f["source_index"]) in by_source:
            names.append(f["file"])
            est.append(images[f["file"]])
            ref.append(by_source[int(f["source_index"])])
    return names, np.array(est), np.array(ref)


def reconstruction_poses(rec) -> dict[str, np.ndarray]:
    """Frame name -> cam_from_world (4, 4), SfM space, for every registered image."""
    out = {}
    for im in rec.images.values():
        if im.has_pose:
            m = np.eye(4)
            m[:3] = im.cam_from_world().matrix()
            out[im.name] = m
    return out


def align_cameras(est: np.ndarray, ref: np.ndarray) -> tuple[Similarity, dict[str, float]]:
    """Similarity SfM -> truth from camera centres, and the pose errors after it."""
    c_est, c_ref = camera_centres(est), camera_centres(ref)
    sim = umeyama(c_est, c_ref)
    err = np.linalg.norm(sim.apply(c_est) - c_ref, axis=1)
    radius = float(np.median(np.linalg.norm(c_ref - c_ref.mean(0), axis=1)))
    # cam_from_world in truth frame: R_est @ sim.R^T (the scale cancels in rotation).
    rot = [
        rotation_angle_deg(e[:3, :3] @ sim.R.T @ r[:3, :3].T)
        for e, r in zip(est, ref, strict=False)
    ]
    return sim, {
        "n_matched": len(est),
        "orbit_radius_mm": round(radius, 3),
        "centre_error_median_mm": round(float(np.median(err)), 4),
        "centre_error_max_mm": round(float(err.max()), 4),
        "centre_error_median_rel": round(float(np.median(err)) / radius, 6),
        "rotation_error_median_deg": round(float(np.median(rot)), 4),
        "rotation_error_max_deg": round(float(np.max(rot)), 4),
        "sim_scale": float(sim.s),
    }


def camera_errors(rec, meta: dict, truth_folder: Path | str) -> dict[str, Any]:
    """The SfM pose errors after a Sim3 alignment to the true cameras."""
    truth = read_truth(truth_folder)
    names, est, ref = matched_cameras(reconstruction_poses(rec), meta, truth)
    if len(names) < 3:
        raise InputError(truth_folder, f"only {len(names)} registered frames match the truth")
    _, errors = align_cameras(est, ref)
    return errors


def surface_errors(
    mesh_vertices_sfm: np.ndarray,
    mesh_faces: np.ndarray,
    sim: Similarity,
    truth_folder: Path | str,
    within_mm: float = 5.0,
) -> dict[str, float]:
    """G's accuracy against the true head surface, in true mm.

    accuracy: mean distance from G's points near the head to the true surface. G
    also holds the torso, which the true head mesh lacks, so only G's points within
    20 mm of the true head count, and not those closest to its neck region (the
    torso joins there); completeness: fraction of true head vertices within
    `within_mm` of G; completeness_top: the same over the top of the head, the true
    vertices within 35% of the head's breadth below its vertex (seen from an orbit
    at head height only at grazing angles: where a bald scalp's G has its holes).
    """
    from scipy.spatial import cKDTree

    from headfit.core.meshio import read_mesh
    from headfit.models.model import load_model

    tv, tf = read_mesh(truth_dir(truth_folder) / "mesh.ply")
    g = sim.apply(np.asarray(mesh_vertices_sfm, np.float64))
    from headfit.core.render import make_scene

    true_scene = make_scene(tv, tf, threads=1)
    closest = true_scene.closest_points(g)["points"]
    d_g = np.linalg.norm(closest - g, axis=1)
    near = d_g < 20.0
    model = load_model(read_truth(truth_folder).get("config", {}).get("model", "open"))
    if model.n_vertices == len(tv):  # the truth head has the model's topology
        _, nearest_vertex = cKDTree(tv).query(closest)
        near &= ~model.regions["neck"][nearest_vertex]

    g_scene = make_scene(g, mesh_faces, threads=1)
    d_t = g_scene.distance(tv)
    # model space: y up, x across the head
    top = tv[:, 1] >= tv[:, 1].max() - 0.35 * np.ptp(tv[:, 0])
    return {
        "mean_error_mm": round(float(d_g[near].mean()), 4) if near.any() else None,
        "median_error_mm": round(float(np.median(d_g[near])), 4) if near.any() else None,
        "completeness_5mm": round(float((d_t < within_mm).mean()), 4),
        "completeness_top_5mm": round(float((d_t[top] < within_mm).mean()), 4),
        "completeness_mm_threshold": within_mm,
        "truth_to_g_mean_mm": round(float(d_t.mean()), 4),
    }


def truth_similarity(rec_poses: dict[str, np.ndarray], meta: dict, truth_folder) -> Similarity:
    """The similarity SfM space -> truth frame (mm) from matched camera centres."""
    truth = read_truth(truth_folder)
    names, est, ref = matched_cameras(rec_poses, meta, truth)
    if len(names) < 3:
        raise InputError(truth_folder, f"only {len(names)} registered frames match the truth")
    return align_cameras(est, ref)[0]
