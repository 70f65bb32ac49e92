"""The fit's records: transforms as JSON, residual summaries, every frame's pose
(`fit/poses.json`) and the final meshes.

`T` (a `Similarity`, model mm to SfM space) = `T_opt * T_sim`; model-to-camera for
frame n: `cam_from_world_n @ T.matrix` (4x4, with scale)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.geometry import Similarity
from headfit.core.meshio import read_mesh, write_ply
from headfit.fit.config import SCHEMA_VERSION, FitConfig
from headfit.models.model import MorphableModel


def T_opt_of(T: Similarity, T_sim: Similarity) -> np.ndarray:
    """T_opt (4x4, SfM space) with T = T_opt * T_sim (rigid unless `pose_scale`)."""
    return T.matrix @ np.linalg.inv(T_sim.matrix)


def rms(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return round(float(np.sqrt((e**2).mean())), 4) if len(e) else None


def sim_record(T: Similarity) -> dict[str, Any]:
    return {"matrix": T.matrix.tolist(), "scale": T.s}


def sim_from_record(rec: dict[str, Any]) -> Similarity:
    m = np.asarray(rec["matrix"], dtype=np.float64)
    s = float(rec["scale"])
    return Similarity(s, m[:3, :3] / s, m[:3, 3].copy())


def poses_record(
    T: Similarity,
    views: dict[str, Camera],
    angles: dict[str, tuple[float, float]],
    sampled: set[str],
) -> dict[str, Any]:
    frames = {}
    for name, v in views.items():
        cam = v.intrinsics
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
        "model_to_sfm": sim_record(T),
        "frames": frames,
    }


def write_final(
    out_dir: Path,
    model: MorphableModel,
    alpha: np.ndarray,
    T: Similarity,
    g_path: Path | str,
    cfg: FitConfig,
) -> dict[str, Any]:
    """S_final and the hair layer S_outer over it (`headfit.fit.hair_layer`), each in
    model space (mm) and SfM space; returns the hair layer's record."""
    from headfit.fit.hair_layer import hair_offsets, outer_surface

    S = model.shape(alpha)
    write_ply(out_dir / "S_final.ply", S, model.faces)
    write_ply(out_dir / "S_final_sfm.ply", T.apply(S), model.faces)
    gv, gf = read_mesh(g_path)
    offsets, record = hair_offsets(
        model, S, T, gv, gf, cfg.hair_max_mm, cfg.hair_smooth, cfg.hair_spike
    )
    outer = outer_surface(S, model.faces, offsets)
    write_ply(out_dir / "S_outer.ply", outer, model.faces)
    write_ply(out_dir / "S_outer_sfm.ply", T.apply(outer), model.faces)
    return record
