"""A sitter who sways: one synthetic subject (seed 1, 250 frames at 1080p, the
real-capture defaults) filmed on the same camera path while the head and torso
drift relative to the room by 0, 3, 5 and 15 mm with 0, 1, 2 and 5 degrees
(`synth --sway-mm --sway-deg`; the truth's cameras are the head's).

Figures per case: the sway as it happened (95th percentile of the head centre's
distance from its mean position, mm, and of its turn, degrees); SfM's camera
centres against the true ones relative to the head (median, mm, after a similarity);
G's accuracy and top-of-head completeness (5 mm) against the true head; S_final's
scalp to the true surface; Table 1's ratio errors on S_final; each against the still
twin. headfit registers the cameras against the room: these figures measure what a
sitter's motion costs today.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, ratio_figures, reconstruct  # noqa: E402
from common import parser, run_cases, write  # noqa: E402

CASES = {
    "still": (0.0, 0.0),
    "sway_3mm": (3.0, 1.0),
    "sway_5mm": (5.0, 2.0),
    "sway_15mm": (15.0, 5.0),
}


def recon_figures(work: Path, video: Path) -> dict:
    """SfM's cameras and G against the truth (head frame)."""
    import pycolmap

    from headfit.core.atomic import read_json
    from headfit.core.meshio import read_mesh
    from headfit.recon.truth import (
        camera_errors,
        reconstruction_poses,
        surface_errors,
        truth_similarity,
    )

    rec = pycolmap.Reconstruction(str(work / "sfm" / "model"))
    meta = read_json(work / "frames.json")
    cams = camera_errors(rec, meta, video)
    sim = truth_similarity(reconstruction_poses(rec), meta, video)
    gv, gf = read_mesh(work / "mesh" / "G.ply")
    surf = surface_errors(gv, gf, sim, video)
    return {
        "camera_centre_error_median_mm": cams["centre_error_median_mm"],
        "camera_rotation_error_median_deg": cams["rotation_error_median_deg"],
        "g_accuracy_mm": surf["mean_error_mm"],
        "g_completeness_top": surf["completeness_top_5mm"],
    }


def case(cache: Path, mm: float, deg: float) -> dict:
    args = ("--sway-mm", str(mm), "--sway-deg", str(deg)) if mm or deg else ()
    folder = cache / (f"sway_{mm:g}mm_{deg:g}deg" if args else "sway_still")
    work, video = reconstruct(folder, 1, 1, args)
    fit = fit_subject(work, video, [])
    truth = json.loads((video / "truth" / "truth.json").read_text())
    sway = truth.get("sway") or {"p95_mm": 0.0, "p95_deg": 0.0}
    return {
        "sway_p95_mm": round(sway["p95_mm"], 3),
        "sway_p95_deg": round(sway["p95_deg"], 3),
        **recon_figures(work, video),
        "scalp_surface_mm": fit["scalp_surface_mm"]["S_final"],
        **ratio_figures(fit),
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    rec = run_cases(CASES, lambda name, motion: case(args.cache, *motion))
    still = rec["still"]
    for name in CASES:
        if name == "still":
            continue
        r = rec[name]
        r["vs_still"] = {
            k: round(r[k] / still[k], 3) if still[k] else None
            for k in ("camera_centre_error_median_mm", "g_accuracy_mm", "scalp_surface_mm")
        }
    write(args.out, "sway", rec)


if __name__ == "__main__":
    main()
