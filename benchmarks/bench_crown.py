"""The crown: an eye-level orbit against the same orbit followed by a pass over the top
of the head (synthetic seed 1, 250 frames at 1080p, the real-capture defaults;
`synth --top-pass 0.2`: the last 50 frames rise to 60 degrees and circle the head).

Figures per capture: QC's `crown_seen_share` (the crown's share seen within 45
degrees of its normal by two registered frames) and its verdict, the scalp map's
crown against the true albedo (share shown, share painted by another surface: a
colour error above 60 levels), S_final's scalp error to the truth and G's top
completeness. Targets: the orbit alone is `check` for the crown, the orbit with the
top pass is not, and its scalp map paints at most 0.5% of the crown with another
surface's colour.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, reconstruct  # noqa: E402
from bench_texture import texture  # noqa: E402
from common import parser, run_cases, write  # noqa: E402

CASES = {"orbit": (), "orbit_and_top_pass": ("--top-pass", "0.2")}


def crown_figures(work: Path) -> dict:
    from headfit.core.cameras import load_cameras
    from headfit.core.meshio import read_mesh
    from headfit.evaluate.crown import crown_seen_share
    from headfit.evaluate.qc import QcConfig, judge
    from headfit.models.model import load_model

    model = load_model("open")
    verts, _ = read_mesh(work / "fit" / "S_final_sfm.ply")
    views = load_cameras(work / "sfm")
    share = crown_seen_share(model, verts, views.values())
    cfg = QcConfig()
    _, reasons = judge({"crown_seen_share": share}, cfg)
    return {
        "crown_seen_share": round(share, 4),
        "crown_check": any(r["figure"] == "crown_seen_share" for r in reasons),
        "crown_bound": cfg.min_crown_seen,
    }


def case(cache: Path, name: str, synth_args: tuple[str, ...]) -> dict:
    work, video = reconstruct(cache, 1, 1, synth_args)
    fit = fit_subject(work, video, [])
    tex = texture(work, video)
    ev = json.loads((work / "texture_truth.json").read_text())
    sfm = json.loads((work / "sfm" / "summary.json").read_text())
    t = {"texture_seconds": tex["seconds"], "fit_seconds": fit["seconds"]}
    return {
        **crown_figures(work),
        "scalp_map_crown": ev.get("scalp_map_crown"),
        "registered_fraction": sfm.get("registered_fraction"),
        "scalp_surface_mm": fit["scalp_surface_mm"]["S_final"],
        "scalp_top_coverage": tex["scalp_top_coverage"],
        "mae_rgb": tex["mae_rgb"],
        **t,
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    rec: dict = run_cases(CASES, lambda name, synth_args: case(args.cache, name, synth_args))
    top = rec["orbit_and_top_pass"]
    room = (top.get("scalp_map_crown") or {}).get("room_coloured_fraction")
    rec["meets_target"] = bool(
        rec["orbit"]["crown_check"]
        and not top["crown_check"]
        and room is not None
        and room <= 0.005
        and np.isfinite(top["scalp_surface_mm"])
    )
    write(args.out, "crown", rec)


if __name__ == "__main__":
    main()
