"""Heads with hair: the synthetic subject of seed 1 (250 frames at 1080p, the
real-capture defaults) with hair of four styles (`synth --hair`: close crop,
short, voluminous, a bun at the back) against its bald twin (the same skin, camera
path and light).

Figures per style, in the truth's frame (mm, after the similarity of the cameras):
the hair's thickness (mean and largest over the covered scalp); G's mean distance
to the true outer surface (skin where no hair grows, hair elsewhere) and to the
true skin, over G's points within 20 mm of the outer surface; S_final's mean
distance over the scalp to the true skin and to the true outer surface, and over
the face to the true skin; Table 1's ratio errors on S_final against the true
head's; QC's g_scale and S_final's scalp Chamfer to G; the hair layer S_outer's
scalp against the true outer surface and its thickness error per vertex; S_final's
skin head where hair covers it against the true skin (the skin under the hair, which
only the face and the model's prior decide); the share of the scalp stage 2 took as
covered by hair, and whether stage 2 converged and in how many iterations. Each
haired style is also compared with the bald twin: its face error over the twin's,
and its ratio errors minus the twin's (points).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, ratio_figures, reconstruct  # noqa: E402
from common import parser, run_cases, write  # noqa: E402

STYLES = {
    "bald": (),
    "crop": ("--hair", "crop", "--hair-colour", "black"),
    "short": ("--hair", "short", "--hair-colour", "dark"),
    "voluminous": ("--hair", "voluminous", "--hair-colour", "fair"),
    "bun": ("--hair", "bun", "--hair-colour", "dark"),
}


def hair_figures(work: Path, video: Path, fit_name: str = "fit") -> dict:
    import pycolmap

    from headfit.core.atomic import read_json
    from headfit.core.meshio import read_mesh
    from headfit.evaluate.distances import point_to_surface
    from headfit.evaluate.qc import g_scale
    from headfit.models.model import load_model
    from headfit.recon.truth import reconstruction_poses, truth_similarity

    model = load_model("open")
    rec = pycolmap.Reconstruction(str(work / "sfm" / "model"))
    sim = truth_similarity(reconstruction_poses(rec), read_json(work / "frames.json"), video)
    skin, faces = read_mesh(video / "truth" / "mesh.ply")
    outer_path = video / "truth" / "outer.ply"
    outer = read_mesh(outer_path)[0] if outer_path.is_file() else skin
    gv, gf = read_mesh(work / "mesh" / "G.ply")
    g_true = sim.apply(gv)
    near = point_to_surface(g_true, outer, faces) < 20.0
    s_final, _ = read_mesh(work / fit_name / "S_final_sfm.ply")
    s_true = sim.apply(s_final)
    top = model.regions["scalp_top"]
    face = model.regions["face"]
    head = top | face
    gs = g_scale(s_final[head], s_final.mean(axis=0), gv, gf)
    metrics = read_json(work / fit_name / "metrics.json")["meshes"]["S_final"]
    out = {
        "g_to_outer_mm": round(float(point_to_surface(g_true[near], outer, faces).mean()), 4),
        "g_to_skin_mm": round(float(point_to_surface(g_true[near], skin, faces).mean()), 4),
        "s_final_scalp_to_skin_mm": round(
            float(point_to_surface(s_true[top], skin, faces).mean()), 4
        ),
        "s_final_scalp_to_outer_mm": round(
            float(point_to_surface(s_true[top], outer, faces).mean()), 4
        ),
        "s_final_face_to_skin_mm": round(
            float(point_to_surface(s_true[face], skin, faces).mean()), 4
        ),
        "g_scale": None if gs is None else round(gs, 4),
        "chamfer_G_mm": round(float(metrics["chamfer_G_mm"]), 3),
    }
    layer = read_json(work / fit_name / "metrics.json").get("hair_layer") or {}
    if layer:
        out["s_outer_chamfer_G_mm"] = round(float(layer["chamfer_G_mm"]), 3)
        out["s_outer_thickness_mean_mm"] = layer.get("thickness_mean_mm")
        truth = layer.get("truth") or {}
        if "outer_surface_mm" in truth:
            out["s_outer_to_outer_mm"] = round(truth["outer_surface_mm"], 4)
        if "thickness_error_mm" in truth:
            out["thickness_error_mm"] = round(truth["thickness_error_mm"], 4)
        if "skin_under_hair_mm" in truth:
            out["skin_under_hair_mm"] = round(truth["skin_under_hair_mm"], 4)
    s2 = read_json(work / fit_name / "stage2.json")
    out["hair_cover_share"] = (s2.get("hair_cover") or {}).get("share_covered")
    out["stage2_converged"] = bool((s2.get("stopped") or {}).get("converged"))
    out["stage2_iterations"] = len(s2["residuals"]) - 1
    out["stage2_last_step_mm"] = (s2.get("stopped") or {}).get("last_shape_step_mm")
    hair = video / "truth" / "hair.npz"
    if hair.is_file():
        h = np.load(hair)
        t = h["thickness_mm"][h["covered"]]
        out["thickness_mean_mm"] = round(float(t.mean()), 3)
        out["thickness_max_mm"] = round(float(t.max()), 3)
    return out


def case(cache: Path, name: str, synth_args: tuple[str, ...]) -> dict:
    folder = cache / f"hair_{name}"
    work, video = reconstruct(folder, 1, 1, synth_args)
    fit = fit_subject(work, video, [])
    return {**hair_figures(work, video), **ratio_figures(fit)}


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    rec = run_cases(STYLES, lambda name, synth_args: case(args.cache, name, synth_args))
    bald = rec["bald"]
    for name in STYLES:
        if name == "bald":
            continue
        r = rec[name]
        r["face_error_over_bald"] = round(
            r["s_final_face_to_skin_mm"] / bald["s_final_face_to_skin_mm"], 3
        )
        for k in ("height_width_error_pct", "height_length_error_pct"):
            r[f"{k.removesuffix('_pct')}_minus_bald_points"] = round(r[k] - bald[k], 3)
    write(args.out, "hair", rec)


if __name__ == "__main__":
    main()
