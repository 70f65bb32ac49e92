"""`headfit dense`: the stage. Depth maps from the CPU plane sweep (`headfit.dense`)
or, with CUDA, COLMAP's PatchMatch (`headfit.dense_cuda`), then the consistency
filter, fusion into `fused.ply` and the surface `mesh_raw.ply` (see `headfit.dense`
for the method and its frames and units)."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import read_json, write_json
from headfit.core.errors import HeadfitError
from headfit.core.log import get_logger
from headfit.recon.dense import compute_depth_maps
from headfit.recon.fusion import (
    consistency_filter,
    fuse_poisson,
    fuse_tsdf,
    oriented_samples,
    voxel_average,
)
from headfit.recon.hull import hull_samples
from headfit.recon.views import DenseConfig, backproject

log = get_logger()


def _write_points(
    path: Path, pts: np.ndarray, grey: np.ndarray, normals: np.ndarray | None = None
) -> None:
    from headfit.core.meshio import write_ply

    col = np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[:, None], 3, axis=1)
    write_ply(path, pts, np.zeros((0, 3), np.int32), colors=col, normals=normals)


def run(
    frames_dir: Path | str,
    sfm_dir: Path | str,
    out_dir: Path | str,
    cfg: DenseConfig,
    ground_truth: Path | str | None = None,
) -> dict[str, Any]:
    """Depth maps, `fused.ply` and `mesh_raw.ply` for one video; returns the summary."""
    import pycolmap

    from headfit.core.cameras import load_model
    from headfit.core.meshio import write_ply

    frames_dir, sfm_dir, out_dir = Path(frames_dir), Path(sfm_dir), Path(out_dir)
    rec = load_model(sfm_dir)
    backend = cfg.backend
    if backend == "auto":
        backend = "cuda" if pycolmap.has_cuda else "cpu"
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if backend == "cuda":
        from headfit.recon.dense_cuda import patch_match_depth_maps

        views, roi, depths, images, computed = patch_match_depth_maps(
            frames_dir, sfm_dir, out_dir, cfg
        )
    else:
        views, roi, depths, images, computed = compute_depth_maps(frames_dir, out_dir, rec, cfg)
    t_depth = time.perf_counter() - t0
    t0 = time.perf_counter()
    # PatchMatch's geometric pass has filtered its maps for consistency already
    filtered = depths if backend == "cuda" else consistency_filter(depths, views, roi, cfg)
    t_filter = time.perf_counter() - t0
    n_raw = int(sum((d > 0).sum() for d in depths.values()))
    n_kept = int(sum((d > 0).sum() for d in filtered.values()))
    if n_kept < 1000:
        raise HeadfitError(
            f"{frames_dir}: only {n_kept} consistent depth samples in {len(depths)} depth maps: "
            "the frames lack texture or the camera poses are wrong"
        )
    t0 = time.perf_counter()
    voxel = cfg.voxel_rel * roi.camera_distance
    if cfg.fusion == "poisson":
        pts, nrm, used = oriented_samples(filtered, views)
        grey = np.concatenate([images[r][used[r]] for r in sorted(used)])
        pts, nrm, grey = voxel_average(pts, nrm, grey, voxel)
        _write_points(out_dir / "fused.ply", pts, grey, normals=nrm)
        verts, faces = fuse_poisson(pts, nrm, voxel, cfg)
        t_fuse = time.perf_counter() - t0
        t0 = time.perf_counter()
        h_pts, h_nrm, hull = hull_samples(
            verts,
            faces,
            pts,
            rec,
            frames_dir,
            roi.centre,
            voxel,
            cfg.trim_voxels * voxel,
            cfg.hull,
            threads=cfg.threads,
        )
        _write_points(out_dir / "hull.ply", h_pts, np.zeros(len(h_pts)), normals=h_nrm)
        if len(h_pts):
            # one surface through both: the hull closes the top where no sample is
            verts, faces = fuse_poisson(
                np.vstack([pts, h_pts]), np.vstack([nrm, h_nrm]), voxel, cfg
            )
        hull["seconds"] = round(time.perf_counter() - t0, 2)
    else:
        pts = np.concatenate(
            [backproject(filtered[r], views[r])[filtered[r] > 0] for r in filtered]
        )
        grey = np.concatenate([images[r][filtered[r] > 0] for r in filtered])
        _write_points(out_dir / "fused.ply", pts, grey)
        verts, faces = fuse_tsdf(filtered, images, views, roi, cfg)
        t_fuse = time.perf_counter() - t0
        hull = {"fill": "none", "points": 0}  # the hull fills Poisson surfaces only
        _write_points(out_dir / "hull.ply", np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    if len(faces) == 0:
        raise HeadfitError(f"{frames_dir}: TSDF fusion produced an empty mesh")
    write_ply(out_dir / "mesh_raw.ply", verts, faces)
    summary: dict[str, Any] = {
        "backend": backend,
        "n_depth_maps": len(depths),
        "depth_maps_computed": computed,
        "depth_samples": n_raw,
        "consistent_samples": n_kept,
        "consistent_fraction": round(n_kept / max(n_raw, 1), 4),
        "roi_centre": [round(float(x), 6) for x in roi.centre],
        "roi_radius": round(roi.radius, 6),
        "voxel_size": round(voxel, 8),
        "fusion": cfg.fusion,
        "fused_points": int(len(pts)),
        "hull": hull,
        "mesh_raw_vertices": len(verts),
        "mesh_raw_faces": len(faces),
        "timings": {
            "depth_s": round(t_depth, 2),
            "filter_s": round(t_filter, 2),
            "fusion_s": round(t_fuse, 2),
            "hull_s": hull.get("seconds", 0.0),
        },
        "config": asdict(cfg),
    }
    if ground_truth:
        from headfit.recon.truth import reconstruction_poses, surface_errors, truth_similarity

        meta = read_json(frames_dir.parent / "frames.json")
        sim = truth_similarity(reconstruction_poses(rec), meta, ground_truth)
        summary["truth_mesh_raw"] = surface_errors(verts, faces, sim, ground_truth)
    write_json(out_dir / "summary.json", summary)
    log.info("dense: %d/%d consistent samples, mesh %d faces", n_kept, n_raw, len(faces))
    return summary
