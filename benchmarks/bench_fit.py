"""The two-stage fit on synthetic subjects (out-of-span deformation, 250 frames at
1080p), against the truth. Targets ([fit]): S_final's scalp distance to the true
surface <= 2.0 mm mean and S_final better than S_front and S_mean on >= 90% of
subjects; ratio errors <= 2% (height/width) and <= 3% (height/length) mean;
withheld-landmark RMS <= 10 px; a pose for every registered frame; stage 1 +
sampling + stage 2 <= 20 s per video and <= 2 GB.

Each subject's reconstruction (synth, frames, sfm, dense, mesh, silhouettes,
landmarks: about 13 minutes on 2 cores) is cached under --cache and reused; the fit
and the evaluation are always run again. `--seeds 1 2 3 4 5` is the benchmark;
fewer seeds give a quicker, partial figure (the JSON says how many).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import frames_cmd, headfit, parser, paths, run_timed, write  # noqa: E402


def reconstruct(
    cache: Path, seed: int, session: int = 1, synth_args: tuple[str, ...] = ()
) -> tuple[Path, Path]:
    """The cached inputs of the fit for one capture: (work folder, synth folder).
    The first capture without extra synth flags keeps the original cache names."""
    tag = f"recon_seed{seed}" + (f"_s{session}" if session != 1 or synth_args else "")
    video = cache / tag
    work = cache / f"{tag}_run"
    if not (video / "truth" / "truth.json").exists():
        run_timed(
            headfit(
                "synth",
                "--seed",
                str(seed),
                "--session",
                str(session),
                "--out",
                str(video),
                *synth_args,
            )
        )
    steps = [
        ("frames.json", frames_cmd(video / "video.mp4", work, 250)),
        (
            "sfm/summary.json",
            headfit("sfm", *paths(work, frames="frames", out_dir="sfm"), "--threads", "2"),
        ),
        (
            "dense/mesh_raw.ply",
            headfit(
                "dense", *paths(work, frames="frames", sfm="sfm", out_dir="dense"), "--threads", "2"
            ),
        ),
        (
            "mesh/G.ply",
            headfit("mesh", *paths(work, mesh_raw="dense/mesh_raw.ply", out="mesh/G.ply")),
        ),
        (
            "silhouettes/silhouettes.json",
            headfit(
                "silhouettes",
                *paths(work, mesh="mesh/G.ply", sfm="sfm", out_dir="silhouettes"),
                "--threads",
                "2",
            ),
        ),
        (
            "landmarks.json",
            headfit("landmarks", *paths(work, frames="frames", out="landmarks.json")),
        ),
    ]
    for marker, cmd in steps:
        if not (work / marker).exists():
            run_timed(cmd)
    return work, video


def fit_subject(work: Path, video: Path, options: list[str], fit_name: str = "fit") -> dict:
    """Stage 1, sampling, stage 2 and the evaluation over one cached reconstruction,
    into `work/fit_name` (another name keeps a variant beside the default fit)."""
    fit_dir = work / fit_name
    common = ["--sfm", str(work / "sfm"), "--threads", "1", *options]
    g = paths(work, mesh="mesh/G.ply")
    t1 = run_timed(
        headfit(
            "stage1",
            *g,
            *paths(work, landmarks="landmarks.json", out_dir=fit_name),
            *common,
        )
    )
    ta = run_timed(
        headfit("allpose", *paths(fit_dir, stage1="stage1.json", out="allpose.json"), *common)
    )
    t2 = run_timed(
        headfit(
            "stage2",
            *g,
            *paths(fit_dir, out_dir=".", stage1="stage1.json", allpose="allpose.json"),
            *paths(work, silhouettes="silhouettes", frames="frames"),
            *common,
        )
    )
    run_timed(
        headfit(
            "evaluate",
            *paths(fit_dir, fit_dir=".", out="metrics.json"),
            *g,
            *paths(work, sfm="sfm", landmarks="landmarks.json", frames_meta="frames.json"),
            *paths(video, annotations="truth/annotations.json", ground_truth="."),
        )
    )
    m = json.loads((fit_dir / "metrics.json").read_text())["meshes"]
    poses = json.loads((fit_dir / "poses.json").read_text())["frames"]
    registered = json.loads((work / "sfm" / "summary.json").read_text())["registered"]

    def t(mesh: str, *path: str) -> float:
        v = m[mesh]["truth"]
        for k in path:
            v = v[k]
        return round(float(v), 4)

    return {
        "seconds": round(t1["seconds"] + ta["seconds"] + t2["seconds"], 3),
        "peak_mb": max(t1["peak_mb"], ta["peak_mb"], t2["peak_mb"]),
        "scalp_surface_mm": {k: t(k, "scalp_surface_mm") for k in m},
        "ratio_error_pct": {k: m[k]["truth"]["ratio_error_pct"] for k in m},
        "landmarks_withheld_rms_px": t("S_final", "landmarks_withheld_rms_px", "all"),
        "pose_fraction": len(poses) / registered,
    }


def ratio_figures(fit: dict) -> dict:
    """S_final's Table 1 ratio errors and the fit's seconds of a `fit_subject` result."""
    ratios = fit["ratio_error_pct"]["S_final"]
    return {
        "height_width_error_pct": ratios["portrait_height_width"],
        "height_length_error_pct": ratios["lateral_height_length"],
        "seconds": fit["seconds"],
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--fit-option", action="append", default=[], help="e.g. --scalp-points=3")
    args = p.parse_args()
    subjects = {}
    for seed in args.seeds:
        work, video = reconstruct(args.cache, seed)
        subjects[seed] = fit_subject(work, video, args.fit_option)
        print(f"seed {seed}: {json.dumps(subjects[seed])}")
    scalp = {
        k: [s["scalp_surface_mm"][k] for s in subjects.values()]
        for k in ("S_mean", "S_front", "S_final")
    }
    better = [
        s["scalp_surface_mm"]["S_final"]
        < min(s["scalp_surface_mm"]["S_mean"], s["scalp_surface_mm"]["S_front"])
        for s in subjects.values()
    ]
    hw = [s["ratio_error_pct"]["S_final"]["portrait_height_width"] for s in subjects.values()]
    hl = [s["ratio_error_pct"]["S_final"]["lateral_height_length"] for s in subjects.values()]
    rec = {
        "n_subjects": len(subjects),
        "fit_options": args.fit_option,
        "seconds": max(s["seconds"] for s in subjects.values()),
        "peak_mb": max(s["peak_mb"] for s in subjects.values()),
        "scalp_surface_mm_mean": {k: round(float(np.mean(v)), 4) for k, v in scalp.items()},
        "chamfer_final_mm": round(float(np.mean(scalp["S_final"])), 4),
        "final_better_fraction": float(np.mean(better)),
        "height_width_error_pct": round(float(np.mean(hw)), 3),
        "height_length_error_pct": round(float(np.mean(hl)), 3),
        "landmarks_withheld_rms_px": round(
            float(np.mean([s["landmarks_withheld_rms_px"] for s in subjects.values()])), 3
        ),
        "pose_fraction": min(s["pose_fraction"] for s in subjects.values()),
        "subjects": subjects,
    }
    rec["meets_target"] = bool(
        len(subjects) >= 5
        and rec["chamfer_final_mm"] <= 2.0
        and rec["final_better_fraction"] >= 0.9
        and rec["height_width_error_pct"] <= 2.0
        and rec["height_length_error_pct"] <= 3.0
        and rec["landmarks_withheld_rms_px"] <= 10.0
        and rec["pose_fraction"] == 1.0
        and rec["seconds"] <= 20.0
        and rec["peak_mb"] <= 2048
    )
    write(args.out, "fit", rec)


if __name__ == "__main__":
    main()
