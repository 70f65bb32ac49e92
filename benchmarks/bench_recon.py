"""Reconstruction on a 250-frame 1080p synthetic video (sfm + dense + mesh: target
4 minutes, 4 GB; >= 95% registered; median camera-centre error <= 1% of the orbit
radius; G mean error <= 1.5 mm, completeness >= 95% at 5 mm) and on the 67 Buddha
photos in ../shared/data/buddha (all registered; camera centres within 2% of the
scene size of the reference cameras after a Sim3)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import frames_cmd, headfit, parser, paths, run_timed, write  # noqa: E402

BUDDHA = Path(__file__).resolve().parents[2] / "shared" / "data" / "buddha"


def synthetic(cache: Path) -> dict:
    video = cache / "recon_seed1"
    if not (video / "video.mp4").exists():
        run_timed(headfit("synth", "--seed", "1", "--out", str(video)))
    work = cache / "recon_seed1_run"
    shutil.rmtree(work, ignore_errors=True)
    run_timed(frames_cmd(video / "video.mp4", work, 250))
    truth = paths(video, ground_truth=".")
    steps = {}
    steps["sfm"] = run_timed(
        headfit("sfm", *paths(work, frames="frames", out_dir="sfm"), *truth, "--threads", "2")
    )
    steps["dense"] = run_timed(
        headfit(
            "dense",
            *paths(work, frames="frames", sfm="sfm", out_dir="dense"),
            *truth,
            "--threads",
            "2",
        )
    )
    steps["mesh"] = run_timed(
        headfit(
            "mesh",
            *paths(
                work,
                mesh_raw="dense/mesh_raw.ply",
                out="mesh/G.ply",
                sfm="sfm",
                frames_meta="frames.json",
            ),
            *truth,
        )
    )
    steps["silhouettes"] = run_timed(
        headfit(
            "silhouettes",
            *paths(work, mesh="mesh/G.ply", sfm="sfm", out_dir="silhouettes"),
            "--threads",
            "2",
        )
    )
    s_sfm = json.loads((work / "sfm" / "summary.json").read_text())
    s_dense = json.loads((work / "dense" / "summary.json").read_text())
    s_mesh = json.loads((work / "mesh" / "summary.json").read_text())
    recon_s = sum(steps[k]["seconds"] for k in ("sfm", "dense", "mesh"))
    return {
        "seconds": round(recon_s, 2),
        "target_seconds": 240.0,
        "peak_mb": max(steps[k]["peak_mb"] for k in ("sfm", "dense", "mesh")),
        "steps": steps,
        "sfm_timings": s_sfm["timings"],
        "dense_timings": s_dense["timings"],
        "registered_fraction": s_sfm["registered_fraction"],
        "reprojection_error_px": s_sfm["reprojection_error_px"],
        "camera_centre_error_median_rel": s_sfm["truth"]["centre_error_median_rel"],
        "camera_rotation_error_median_deg": s_sfm["truth"]["rotation_error_median_deg"],
        "mesh_raw_mean_error_mm": s_dense["truth_mesh_raw"]["mean_error_mm"],
        "g_mean_error_mm": s_mesh["truth"]["mean_error_mm"],
        "g_median_error_mm": s_mesh["truth"]["median_error_mm"],
        "g_completeness_5mm": s_mesh["truth"]["completeness_5mm"],
        "g_completeness_top_5mm": s_mesh["truth"].get("completeness_top_5mm"),
        "g_faces": s_mesh["faces"],
    }


def buddha(cache: Path) -> dict:
    from headfit.core.cameras import load_model
    from headfit.core.geometry import umeyama
    from headfit.recon.truth import reconstruction_poses

    if not BUDDHA.is_dir():
        return {"skipped": f"{BUDDHA} not found"}
    work = cache / "buddha_run"
    shutil.rmtree(work, ignore_errors=True)
    run_timed(frames_cmd(BUDDHA / "images", work, 67) + ["--min-frames", "10"])
    timing = run_timed(
        headfit(
            "sfm",
            *paths(work, frames="frames", out_dir="sfm"),
            "--threads",
            "2",
            "--max-image-size",
            "1368",
            "--max-num-features",
            "4096",
            # photos: few and far apart, so features from the doubled frame (the
            # finest octave) pay off; with first_octave 0, 66 of 67 registered
            "--first-octave",
            "-1",
        )
    )
    meta = json.loads((work / "frames.json").read_text())
    poses = reconstruction_poses(load_model(work / "sfm"))
    est, ref = [], []
    for f in meta["frames"]:
        if f["file"] not in poses:
            continue
        P = np.loadtxt(BUDDHA / "cameras" / (Path(f["source_file"]).stem + "_P.txt"))
        ref.append(-np.linalg.solve(P[:, :3], P[:, 3]))
        m = poses[f["file"]]
        est.append(-m[:3, :3].T @ m[:3, 3])
    est, ref = np.array(est), np.array(ref)
    sim = umeyama(est, ref)
    err = np.linalg.norm(sim.apply(est) - ref, axis=1)
    size = float(np.max(np.linalg.norm(ref[:, None] - ref[None], axis=2)))
    return {
        **timing,
        "images": len(meta["frames"]),
        "registered": len(est),
        "centre_error_median_rel": round(float(np.median(err)) / size, 5),
        "centre_error_max_rel": round(float(err.max()) / size, 5),
        "scene_size": "largest distance between reference camera centres",
        "target_rel": 0.02,
    }


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--only-buddha", action="store_true", help="rerun the Buddha part only")
    args = p.parse_args()
    if args.only_buddha:
        record = json.loads((args.out / "recon.json").read_text())
        record.pop("stage", None)
        record.pop("machine", None)
        record["buddha"] = buddha(args.cache)
    else:
        record = {"synthetic_250_1080p": synthetic(args.cache), "buddha": buddha(args.cache)}
    syn = record["synthetic_250_1080p"]
    record.update({k: syn[k] for k in ("seconds", "peak_mb", "registered_fraction")})
    record["chamfer_g_mm"] = syn["g_mean_error_mm"]
    path = write(args.out, "recon", record)
    print(json.dumps(record, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
