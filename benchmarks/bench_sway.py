"""A sitter who sways: one synthetic subject (seed 1, 250 frames at 1080p, the
real-capture defaults) filmed on the same camera path while the head and torso
drift relative to the room by 0, 3, 5 and 15 mm with 0, 1, 2 and 5 degrees
(`synth --sway-mm --sway-deg`; the truth's cameras are the head's).

Figures per case: the sway as it happened (95th percentile of the head centre's
distance from its mean position, mm, and of its turn, degrees) and as QC measures it
(`sitter_motion_mm`, `sitter_turn_deg`, from the SfM stage's head and room models);
which cameras the SfM stage kept (`head_frame_used`); SfM's camera centres against
the true ones relative to the head (median, mm, after a similarity); G's accuracy and
top-of-head completeness (5 mm) against the true head; S_final's scalp to the true
surface; Table 1's ratio errors on S_final; each against the still twin.

Targets: at 5 mm / 2 degrees G's error, S_final's scalp error and the ratio errors
within 15% of the still twin's; at 15 mm / 5 degrees within 30%, or QC's `check`
naming the motion; the motion figure within 30% of the true sway on every swaying
case and below `qc.max_sitter_motion_mm` on the still one.
"""

from __future__ import annotations

import json
import shutil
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
# the figures the targets compare with the still twin's, and how far they may be off
COMPARED = (
    "g_accuracy_mm",
    "scalp_surface_mm",
    "height_width_error_pct",
    "height_length_error_pct",
)
WITHIN = {"sway_5mm": 1.15, "sway_15mm": 1.30}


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


def motion_figures(work: Path) -> dict:
    """QC's motion figures of the case (mm through stage 2's scale) and which
    cameras the SfM stage kept."""
    from headfit.evaluate.qc import QcConfig, motion_figures

    sfm = json.loads((work / "sfm" / "summary.json").read_text())
    stage2 = json.loads((work / "fit" / "stage2.json").read_text())
    figures: dict = {}
    motion_figures(sfm, stage2, lambda name, value, src: figures.__setitem__(name, value))
    mm = figures.get("sitter_motion_mm")
    return {
        **figures,
        "head_frame_used": sfm["head_frame"]["used"],
        "sitter_motion_check": mm is not None and mm > QcConfig().max_sitter_motion_mm,
    }


def stale(work: Path) -> None:
    """A cached reconstruction from before the head's own cameras: its SfM model and
    everything after it are made again (the features and matches are kept)."""
    summary = work / "sfm" / "summary.json"
    if not summary.is_file() or "head_frame" in json.loads(summary.read_text()):
        return
    summary.unlink()
    for d in ("sfm/model", "dense", "mesh", "silhouettes", "fit"):
        shutil.rmtree(work / d, ignore_errors=True)


def case(cache: Path, mm: float, deg: float) -> dict:
    args = ("--sway-mm", str(mm), "--sway-deg", str(deg)) if mm or deg else ()
    folder = cache / (f"sway_{mm:g}mm_{deg:g}deg" if args else "sway_still")
    tag = "recon_seed1" + ("_s1" if args else "")
    stale(folder / f"{tag}_run")
    work, video = reconstruct(folder, 1, 1, args)
    fit = fit_subject(work, video, [])
    truth = json.loads((video / "truth" / "truth.json").read_text())
    sway = truth.get("sway") or {"p95_mm": 0.0, "p95_deg": 0.0}
    return {
        "sway_p95_mm": round(sway["p95_mm"], 3),
        "sway_p95_deg": round(sway["p95_deg"], 3),
        **motion_figures(work),
        **recon_figures(work, video),
        "scalp_surface_mm": fit["scalp_surface_mm"]["S_final"],
        **ratio_figures(fit),
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    rec = run_cases(CASES, lambda name, motion: case(args.cache, *motion))
    still = rec["still"]
    met = still.get("sitter_motion_check") is False
    for name in CASES:
        if name == "still":
            continue
        r = rec[name]
        r["vs_still"] = {
            k: round(r[k] / still[k], 3) if still[k] else None
            for k in ("camera_centre_error_median_mm", *COMPARED)
        }
        m = r.get("sitter_motion_mm")
        r["motion_error_rel"] = round(m / r["sway_p95_mm"] - 1, 3) if m is not None else None
        met &= r["motion_error_rel"] is not None and abs(r["motion_error_rel"]) <= 0.3
        if name in WITHIN:
            r["within_target"] = all(
                r["vs_still"][k] is not None and r["vs_still"][k] <= WITHIN[name] for k in COMPARED
            ) or (name == "sway_15mm" and bool(r["sitter_motion_check"]))
            met &= r["within_target"]
    rec["meets_target"] = bool(met)
    write(args.out, "sway", rec)


if __name__ == "__main__":
    main()
