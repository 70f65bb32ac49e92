"""Texture and visit comparison after the real SfM and fit, on
synthetic subjects (250 frames at 1080p). Targets: scalp_top coverage >= 95%;
mean absolute error against the true albedo <= 8/255 per channel on covered
texels (after one gain per channel: absolute albedo needs a colour chart);
<= 30 s per video; at most 0.5% of the crown painted with the room's colour on the
scalp map (more than 60 levels off the truth). Visits: seed 1's second session
carries a painted 12 mm lesion; the difference outside it <= 6/255 (mean absolute,
scalp map) and the change found within 5 mm of the true lesion centre.

Reconstructions and fits are cached under --cache (bench_fit.py's layout); the
texture, its evaluation and the comparison are always run again.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, reconstruct  # noqa: E402
from common import headfit, parser, paths, run_timed, write  # noqa: E402


def texture(work: Path, video: Path) -> dict:
    if not (work / "fit" / "poses.json").exists():
        fit_subject(work, video, [])
    fit = paths(work, mesh="fit/S_outer.ply", poses="fit/poses.json")
    t = run_timed(
        headfit(
            "texture",
            *fit,
            *paths(work, skin_mesh="fit/S_final.ply"),
            *paths(work, frames="frames", g_mesh="mesh/G.ply", out_dir="texture"),
            "--threads",
            "2",
        )
    )
    run_timed(
        headfit(
            "texture-truth",
            *paths(work, mesh="texture/surface.ply", poses="fit/poses.json"),
            *paths(work, texture_dir="texture", sfm="sfm", frames_meta="frames.json"),
            *paths(work, out="texture_truth.json"),
            *paths(video, ground_truth="."),
        )
    )
    ev = json.loads((work / "texture_truth.json").read_text())
    return {
        **t,
        "scalp_top_coverage": ev["coverage_by_region"]["scalp_top"],
        "mae_rgb": ev["texture"]["mae"],
        "mae_raw_rgb": ev["texture"]["mae_raw"],
        "mae_shaded_rgb": ev["texture_raw"]["mae"],
        "mae_scalp_top_rgb": ev["texture"]["mae_by_region"].get("scalp_top"),
        "seam_step": ev["seam_step"],
        "edge_step": ev["edge_step"],
        # the crown's pixels the scalp map shows painted more than 60 levels off the
        # true albedo (the room's colour): target at most 0.5% of the crown
        "crown_room_coloured_fraction": (ev.get("scalp_map_crown") or {}).get(
            "room_coloured_fraction"
        ),
    }


def compare_visits(cache: Path, works: list[Path], videos: list[Path]) -> dict:
    from headfit.core import atomic
    from headfit.core.meshio import read_mesh
    from headfit.models.model import load_model
    from headfit.texture import scalpmap
    from headfit.texture.truth import model_to_truth

    out = cache / "compare_seed1"
    args = []
    for w, label in zip(works, ("s1", "s2"), strict=True):
        args += ["--texture", str(w / "texture"), "--mesh", str(w / "texture" / "surface.ply")]
        args += ["--metrics", str(w / "fit" / "metrics.json"), "--label", label]
    t = run_timed(headfit("compare", *args, "--out-dir", str(out)))
    rec = json.loads((out / "summary.json").read_text())["visits"][0]
    w2 = works[1]
    sim = model_to_truth(w2 / "fit" / "poses.json", w2 / "sfm", w2 / "frames.json", videos[1])
    lesion = atomic.read_json(videos[1] / "truth" / "truth.json")["lesion"]
    centre = np.array(lesion["centre_mm"])
    errs = [
        float(np.linalg.norm(sim.apply(np.array([c["centroid_mm"]["s2"]]))[0] - centre))
        for c in rec["changes"]
    ]
    # the difference away from the lesion: the skin did not change there
    d = np.load(out / "diff_s2.npz")
    model = load_model("open")
    grid = scalpmap.map_grid(model, d["valid"].shape[0], 90.0)
    v, f = read_mesh(w2 / "texture" / "surface.ply")
    pts = sim.apply(scalpmap.points(grid, v, f).reshape(-1, 3)).reshape(d["valid"].shape + (3,))
    far = np.linalg.norm(pts - centre, axis=2) > lesion["radius_mm"] + 8
    sel = d["valid"] & far
    return {
        **t,
        "n_changes": len(rec["changes"]),
        "lesion_centroid_error_mm": round(min(errs), 3) if errs else None,
        "lesion_is_largest_change": bool(errs) and int(np.argmin(errs)) == 0,
        "lesion_area_mm2": rec["changes"][int(np.argmin(errs))]["area_mm2"] if errs else None,
        "lesion_true_area_mm2": round(float(np.pi * lesion["radius_mm"] ** 2), 2),
        "unchanged_mean_abs_diff_rgb": np.round(np.abs(d["diff_rgb"][sel]).mean(0), 3).tolist(),
        "mean_abs_diff_rgb_with_lesion": rec["mean_abs_difference_rgb"],
        "registration_residual_mm": rec["registration_residual_mm"],
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    args = p.parse_args()
    videos = {}
    for seed in args.seeds:
        work, video = reconstruct(args.cache, seed)
        videos[seed] = texture(work, video)
        print(f"seed {seed}: {json.dumps(videos[seed])}")
    w2, v2 = reconstruct(args.cache, 1, 2, ("--lesion", "12"))
    second = texture(w2, v2)
    print(f"seed 1 session 2: {json.dumps(second)}")
    w1, v1 = reconstruct(args.cache, 1)
    visits = compare_visits(args.cache, [w1, w2], [v1, v2])
    allv = [*videos.values(), second]
    rec = {
        "n_videos": len(allv),
        "seconds": max(v["seconds"] for v in allv),
        "peak_mb": max(v["peak_mb"] for v in allv),
        "scalp_top_coverage_min": min(v["scalp_top_coverage"] for v in allv),
        "crown_room_coloured_fraction_max": max(
            v["crown_room_coloured_fraction"] or 0.0 for v in allv
        ),
        "mae_rgb_max": [round(max(v["mae_rgb"][c] for v in allv), 3) for c in range(3)],
        "mae_rgb_mean": [
            round(float(np.mean([v["mae_rgb"][c] for v in allv])), 3) for c in range(3)
        ],
        "videos": {**{f"seed{s}": v for s, v in videos.items()}, "seed1_session2": second},
        "visits": visits,
    }
    rec["meets_target"] = bool(
        len(videos) >= 5
        and rec["scalp_top_coverage_min"] >= 0.95
        and max(rec["mae_rgb_max"]) <= 8.0
        and rec["seconds"] <= 30.0
        and rec["crown_room_coloured_fraction_max"] <= 0.005
        and max(visits["unchanged_mean_abs_diff_rgb"]) <= 6.0
        and visits["lesion_centroid_error_mm"] is not None
        and visits["lesion_centroid_error_mm"] <= 5.0
    )
    write(args.out, "texture", rec)


if __name__ == "__main__":
    main()
