"""`headfit evaluate`: the paper's metrics for one video, for S_mean, S_front and S_final.

- Chamfer of the upper scalp (`scalp_top`) to G, as in the paper: each fitted
  scalp vertex to its closest G vertex, mean, in mm after scaling SfM space so that
  S_final's head breadth is 160 mm (the paper's normalisation); and the
  point-to-surface version (closest point on G's triangles).
- Anthropometric ratios in the annotated portrait and lateral frames: the fitted
  mesh's points as a clinician marks them (`annotations.image_points`) in the
  frame's image, against the clinician's points; percent error.
- Withheld-landmark RMS (px): the fitted landmarks projected into the withheld
  frontal frames against the detected ones: all 68, without the jawline, jawline.
- With reference masks of the head (`headfit.masks`): each fitted mesh's silhouette
  IoU against them, cut below S_final's chin, mean over the registered frames.
- With a LiDAR recording (`headfit.lidar`): each fitted mesh registered to G_lidar
  (landmarks, then ICP with scale) and its scalp's Chamfer distance to G_lidar,
  normalised the same way (Table 4).
- With a synthetic ground truth: the fitted meshes mapped into the truth frame by
  the similarity that aligns the SfM cameras to the true cameras; scalp distance to
  the true surface and per-vertex error (true mm), ratio errors against the true
  ratios, and landmark RMS against the true projections.

Every function over arrays states its frame; the metric functions are plain
enough to check by hand (tests: concentric spheres, boxes).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, load_cameras
from headfit.core.errors import InputError
from headfit.core.geometry import Similarity
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh
from headfit.evaluate.distances import HEAD_WIDTH_MM, chamfer_to_vertices, point_to_surface
from headfit.fit.records import sim_from_record
from headfit.models.annotations import image_points, ratios, read_annotations
from headfit.models.measures import head_measures
from headfit.models.model import JAWLINE, NON_JAWLINE, MorphableModel, load_model

log = get_logger()
SCHEMA_VERSION = 1
MESHES = ("S_mean", "S_front", "S_final")


# -- metric functions ----------------------------------------------------------------------
def percent_error(value: float, reference: float) -> float:
    return float(100.0 * abs(value - reference) / abs(reference))


def rms(errors: np.ndarray) -> float | None:
    e = errors[np.isfinite(errors)]
    return float(np.sqrt((e**2).mean())) if len(e) else None


def projected_ratios(
    model: MorphableModel,
    vertices: np.ndarray,
    T: Similarity,
    views: dict[str, dict[str, Any]],
) -> dict[str, float]:
    """The annotation ratios measured on a fitted mesh (model space, mm) projected into
    the annotated frames. `views`: view name -> {"view": Camera, ...}."""
    ms = []
    for kind, rec in views.items():
        view: Camera = rec["view"]
        px = image_points(model, vertices, lambda p, v=view: v.project(T.apply(p))[0], kind)
        ms.append({"view": kind, "points": px})
    return ratios(ms)


def landmark_rms(
    model: MorphableModel,
    vertices: np.ndarray,
    T: Similarity,
    frames: list[tuple[Camera, np.ndarray]],
) -> dict[str, float | None]:
    """RMS (px) of projected model landmarks against 2D landmarks (68, 2) per frame."""
    lm = model.landmarks(vertices)
    err, iod = [], []
    for view, pts in frames:
        px = view.project(T.apply(lm))[0]
        err.append(np.linalg.norm(px - pts, axis=1))
        iod.append(max(float(np.linalg.norm(pts[36] - pts[45])), 1.0))
    if not err:
        return {"all": None, "no_jawline": None, "jawline": None, "no_jawline_iod": None}
    E = np.array(err)  # (frames, 68)
    valid = model.landmark_valid
    inner = NON_JAWLINE[valid[NON_JAWLINE]]
    jaw = JAWLINE[valid[JAWLINE]]
    return {
        "all": rms(E[:, valid].ravel()),
        "no_jawline": rms(E[:, inner].ravel()),
        "jawline": rms(E[:, jaw].ravel()),
        # each frame's errors in units of its inter-ocular distance (points 36, 45)
        "no_jawline_iod": rms((E[:, inner] / np.array(iod)[:, None]).ravel()),
    }


def truth_ratios(
    model: MorphableModel, true_vertices: np.ndarray, truth: dict, measurements: list[dict]
) -> dict[str, float]:
    """The ratios measured the same way on the true head (truth frame, mm) with the true
    cameras of the annotated frames: the reference the fitted ratios are held to."""
    intr = truth["intrinsics"]
    K = np.asarray(intr["K"], dtype=float)
    by_index = {int(f["index"]): np.asarray(f["cam_from_world"]) for f in truth["frames"]}
    ms = []
    for m in measurements:
        cw = by_index[int(m["source_index"])]
        cam = Camera.pinhole(K, intr["width"], intr["height"], cw[:3, :3], cw[:3, 3])
        pts = image_points(model, true_vertices, lambda p, c=cam: c.project(p)[0], m["view"])
        ms.append({"view": m["view"], "points": pts})
    return ratios(ms)


# -- one video ----------------------------------------------------------------------------------
def fitted_mesh(fit_dir: Path, name: str, model: MorphableModel) -> np.ndarray:
    """(V, 3) vertices of a mesh the fit wrote (`fit/NAME.ply`, model space, mm),
    checked to be of the model's topology."""
    path = fit_dir / f"{name}.ply"
    if not path.is_file():
        raise InputError(path, "not found: the fit did not write it (rerun the fit)")
    verts, faces = read_mesh(path)
    if len(verts) != model.n_vertices or not np.array_equal(faces, model.faces):
        raise InputError(path, f"not a mesh of model {model.name!r}'s topology")
    return verts.astype(np.float64)


def check_model(fit_dir: Path, record: dict, model: MorphableModel) -> None:
    """The evaluation's model must be the one the fit recorded."""
    fitted = record.get("model")
    if fitted is not None and fitted != model.name:
        raise InputError(
            fit_dir / "stage2.json",
            f"fitted with model {fitted!r}, evaluated with {model.name!r} (fit.model)",
        )


def _fitted(model: MorphableModel, stage1: dict, stage2: dict, fit_dir: Path) -> dict[str, tuple]:
    """name -> (vertices in model space (mm), model-to-SfM similarity): the meshes the
    fit wrote (the mean shape is the model's own) and the transforms it recorded."""
    return {
        "S_mean": (model.mean.copy(), sim_from_record(stage1["T_mean"])),
        "S_front": (fitted_mesh(fit_dir, "S_front", model), sim_from_record(stage1["T"])),
        "S_final": (fitted_mesh(fit_dir, "S_final", model), sim_from_record(stage2["T"])),
    }


def check_annotation_frames(path: Path | str, ann: dict[str, Any], meta: dict[str, Any]) -> None:
    """An annotated frame must exist in the video (a frame that exists but was not
    sampled or not registered is skipped with a warning)."""
    total = int(meta.get("total_frames") or 0)
    for i, m in enumerate(ann["measurements"]):
        if total and int(m["source_index"]) >= total:
            raise InputError(
                path,
                f"measurement {i} ({m['view']}): frame {m['source_index']} is not in the "
                f"video, which has {total} frames (numbered from 0)",
            )


def _frames_by_source(frames_meta: dict) -> dict[int, str]:
    return {int(f["source_index"]): f["file"] for f in frames_meta["frames"]}


def evaluate(
    fit_dir: Path | str,
    g_path: Path | str,
    sfm_dir: Path | str,
    landmarks_path: Path | str,
    frames_meta_path: Path | str,
    out_path: Path | str,
    annotations: Path | str | None = None,
    ground_truth: Path | str | None = None,
    model_spec: str = "open",
    video: str = "",
    lidar: Path | str | None = None,
    masks: Path | str | None = None,
    masks_orientation: str = "auto",
) -> dict[str, Any]:
    """Write `eval/metrics.json` for one video (see the module docstring); with a LiDAR
    recording also `eval/G_lidar.ply` (metres, the recording's first camera)."""
    from headfit.core.cameras import load_model as load_sfm
    from headfit.recon.truth import reconstruction_poses, truth_dir, truth_similarity

    t0 = time.perf_counter()
    fit_dir = Path(fit_dir)
    model = load_model(model_spec)
    stage1 = (
        atomic.read_json(fit_dir / "stage1.json") if (fit_dir / "stage1.json").is_file() else None
    )
    stage2 = atomic.read_json(fit_dir / "stage2.json")
    views = load_cameras(sfm_dir)
    meta = atomic.read_json(frames_meta_path)
    # the subject's faces as the fit checked them against G (older results: as detected)
    faces_path = fit_dir / "faces.json"
    lm = atomic.read_json(faces_path if faces_path.is_file() else landmarks_path)
    gv, gf = read_mesh(g_path)
    check_model(fit_dir, stage2, model)
    if stage1 is None:  # a reused reference head: only S_final exists
        fitted = {"S_final": (fitted_mesh(fit_dir, "S_final", model), sim_from_record(stage2["T"]))}
    else:
        fitted = _fitted(model, stage1, stage2, fit_dir)
    scalp = model.regions["scalp_top"]
    face = model.regions["face"]
    # One normalisation per video: S_final's breadth scaled to 160 mm.
    v_final, T_final = fitted["S_final"]
    norm = HEAD_WIDTH_MM / (T_final.s * head_measures(model, v_final)["breadth_mm"])
    by_source = _frames_by_source(meta)
    by_name = {r["file"]: r for r in lm["frames"]}
    withheld = [
        (views[n], np.asarray(by_name[n]["face"]["points"], float))
        for n in lm.get("withheld", [])
        if n in views and by_name.get(n, {}).get("face")
    ]
    ann_views: dict[str, dict[str, Any]] = {}
    ann_ratios: dict[str, float] = {}
    if annotations:
        ann = read_annotations(annotations)
        check_annotation_frames(annotations, ann, meta)
        for m in ann["measurements"]:
            name = by_source.get(int(m["source_index"]))
            if name is None or name not in views:
                log.warning(
                    "%s: annotated frame %s is not registered", annotations, m["source_index"]
                )
                continue
            ann_views[m["view"]] = {"view": views[name], "file": name}
        ann_ratios = ratios([m for m in ann["measurements"] if m["view"] in ann_views])
    truth = None
    if ground_truth:
        tdir = truth_dir(ground_truth)
        truth = atomic.read_json(tdir / "truth.json")
        sim = truth_similarity(reconstruction_poses(load_sfm(sfm_dir)), meta, tdir)
        tv, tf = read_mesh(tdir / "mesh.ply")
        true_lm = {int(i): rec for i, rec in enumerate(truth["landmarks"])}
        name_to_source = {f["file"]: int(f["source_index"]) for f in meta["frames"]}
        true_ratios = truth_ratios(model, tv, truth, ann["measurements"]) if ann_views else {}
    surface = lidar_lm = None
    if lidar:
        from headfit.core.meshio import write_ply
        from headfit.evaluate.lidar import lidar_landmarks, lidar_surface

        surface = lidar_surface(lidar)
        lidar_lm = lidar_landmarks(surface)
        write_ply(Path(out_path).parent / "G_lidar.ply", surface.vertices, surface.faces)
    mask_frames = _reference_masks(Path(masks), meta, views, masks_orientation) if masks else []
    chin_up = None
    if mask_frames:  # every silhouette is cut below S_final's chin
        chin = T_final.apply(model.landmarks(v_final)[8][None])[0]
        chin_up = (chin, chin + T_final.s * 50.0 * T_final.R[:, 1])
    out: dict[str, Any] = {}
    for name, (verts, T) in fitted.items():
        sfm_v = T.apply(verts)
        rec: dict[str, Any] = {
            "chamfer_G_mm": chamfer_to_vertices(sfm_v[scalp], gv) * norm,
            "chamfer_G_surface_mm": float(point_to_surface(sfm_v[scalp], gv, gf).mean()) * norm,
            "landmarks_withheld_rms_px": landmark_rms(model, verts, T, withheld),
        }
        if ann_views:
            r = projected_ratios(model, verts, T, ann_views)
            rec["ratios"] = r
            rec["ratio_error_pct"] = {k: percent_error(r[k], ann_ratios[k]) for k in r}
        if truth is not None:
            true_v = sim.apply(sfm_v)
            d_surf = point_to_surface(true_v[scalp], tv, tf)
            tr: dict[str, Any] = {
                "scalp_surface_mm": float(d_surf.mean()),
                "face_surface_mm": float(point_to_surface(true_v[face], tv, tf).mean()),
                "scalp_chamfer_vertices_mm": chamfer_to_vertices(true_v[scalp], tv),
            }
            if len(tv) == model.n_vertices:
                tr["scalp_vertex_error_mm"] = float(
                    np.linalg.norm(true_v[scalp] - tv[scalp], axis=1).mean()
                )
                tr["head_vertex_error_mm"] = float(np.linalg.norm(true_v - tv, axis=1).mean())
            if ann_views:
                tr["ratio_error_pct"] = {
                    k: percent_error(v, true_ratios[k]) for k, v in rec["ratios"].items()
                }
            true_frames = []
            for view, _ in withheld:
                t_rec = true_lm.get(name_to_source.get(view.name, -1))
                if t_rec is not None:
                    true_frames.append((view, np.asarray(t_rec["points"], float)))
            tr["landmarks_withheld_rms_px"] = landmark_rms(model, verts, T, true_frames)
            rec["truth"] = tr
        if chin_up is not None:
            rec["mask_iou"] = mask_iou(sfm_v, model.faces, mask_frames, chin_up)
        if surface is not None:
            from headfit.evaluate.lidar import lidar_metrics, register

            rec["lidar"] = lidar_metrics(
                model, verts, register(model, verts, surface, lidar_lm), surface
            )
        out[name] = rec
    record = {
        "schema_version": SCHEMA_VERSION,
        "video": video,
        "status": "ok",
        "model": model.name,
        "model_spec": str(model_spec),
        "normalisation": {"head_width_mm": HEAD_WIDTH_MM, "sfm_to_mm": norm},
        "n_withheld": len(withheld),
        "annotations": str(annotations) if annotations else None,
        "annotation_ratios": ann_ratios or None,
        "ground_truth": str(ground_truth) if ground_truth else None,
        "lidar": str(lidar) if lidar else None,
        "meshes": out,
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if truth is not None:
        record["truth_ratios"] = true_ratios or None
    if (fit_dir / "S_outer.ply").is_file():
        record["hair_layer"] = hair_layer_metrics(
            fit_dir,
            stage2,
            model,
            T_final,
            (gv, gf),
            norm,
            scalp,
            sim if truth else None,
            ground_truth,
        )
        if chin_up is not None:
            outer = T_final.apply(fitted_mesh(fit_dir, "S_outer", model))
            record["hair_layer"]["mask_iou"] = mask_iou(outer, model.faces, mask_frames, chin_up)
    if masks:
        record["masks"] = {
            "folder": str(masks),
            "n_frames": len(mask_frames),
            "G_iou": mask_iou(gv, gf, mask_frames, chin_up) if chin_up is not None else None,
            "cut": "below S_final's chin (the line through its projected menton, across "
            "its projected up axis)",
        }
    atomic.write_json(out_path, record)
    return record


def hair_layer_metrics(
    fit_dir: Path,
    stage2: dict,
    model: MorphableModel,
    T: Similarity,
    g: tuple[np.ndarray, np.ndarray],
    norm: float,
    scalp: np.ndarray,
    sim: Similarity | None,
    ground_truth: Path | str | None,
) -> dict[str, Any]:
    """The hair layer S_outer against G (`g`: vertices and faces, SfM space; its
    scalp's Chamfer and point-to-surface distance, as Table 3 measures S_final's: the
    latter is how well the textured surface is registered, which the visit comparison
    reads) with the thickness stage 2 recorded; against a synthetic truth with
    hair: S_outer's scalp to the true outer surface, and the thickness error per
    vertex over the hair the truth has."""
    from headfit.recon.truth import truth_dir

    gv, gf = g
    outer = fitted_mesh(fit_dir, "S_outer", model)
    s_final = fitted_mesh(fit_dir, "S_final", model)
    outer_scalp = T.apply(outer)[scalp]
    rec: dict[str, Any] = {
        **{k: v for k, v in (stage2.get("hair_layer") or {}).items() if k != "reason"},
        "chamfer_G_mm": chamfer_to_vertices(outer_scalp, gv) * norm,
        "chamfer_G_surface_mm": float(point_to_surface(outer_scalp, gv, gf).mean()) * norm,
    }
    if sim is None:
        return rec
    tdir = truth_dir(ground_truth)
    if not (tdir / "outer.ply").is_file():
        return rec
    tv, tf = read_mesh(tdir / "outer.ply")
    true_outer = sim.apply(T.apply(outer))
    rec["truth"] = {"outer_surface_mm": float(point_to_surface(true_outer[scalp], tv, tf).mean())}
    hair = np.load(tdir / "hair.npz")
    on = hair["covered"]
    if len(on) == model.n_vertices and on.any():
        thickness = np.linalg.norm(outer - s_final, axis=1)
        rec["truth"]["thickness_error_mm"] = float(
            np.abs(thickness[on] - hair["thickness_mm"][on]).mean()
        )
        # S_final's skin head where hair covers it, against the true skin
        sv, sf = read_mesh(tdir / "mesh.ply")
        true_final = sim.apply(T.apply(s_final))
        rec["truth"]["skin_under_hair_mm"] = float(point_to_surface(true_final[on], sv, sf).mean())
    return rec


def _reference_masks(
    folder: Path, meta: dict, views: dict[str, Camera], orientation: str = "auto"
) -> list[tuple]:
    """(view, mask) of every registered frame that has a reference mask."""
    from headfit.capture.masks import find_mask, load_mask

    if not folder.is_dir():
        raise InputError(folder, "masks folder not found")
    out = []
    for f in meta["frames"]:
        if f["file"] not in views:
            continue
        path = find_mask(folder, f.get("source_file") or f["file"])
        if path is not None:
            out.append((views[f["file"]], load_mask(path, f, orientation)))
    if not out:
        raise InputError(folder, "no mask matches a registered frame (NAME_mask.png or NAME.png)")
    return out


def mask_iou(vertices: np.ndarray, faces: np.ndarray, frames: list[tuple], chin_up) -> float:
    """Mean silhouette IoU of a mesh (SfM space) against the reference masks."""
    from headfit.capture.masks import silhouette_iou
    from headfit.core.render import make_scene

    scene = make_scene(vertices, faces, threads=1)
    ious = [silhouette_iou(scene, view, mask, *chin_up) for view, mask in frames]
    return float(np.nanmean(ious))


def load_metrics(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "metrics.json not found")
    return atomic.read_json(path)
