"""The bald scalp: the whole workflow on low-texture synthetic subjects
(`scalp=bald_skin`: real bald skin's low contrast and a sheen above the ears; 250
frames at 1080p, the benchmark config), one cold run each.

Per subject: the face's and the scalp's fine-scale contrast in the rendered light,
G's error and completeness over the head and over its top, S_final's, S_front's and
S_mean's scalp error to the true surface and the QC verdict. Targets: G's top
completeness at least 90% at 5 mm, S_final's scalp error at most 2.0 mm and below
S_front's and S_mean's, on every subject. The textured heads' same figures are in
pipeline.json (bench_pipeline.py).

`--set section.key=value` (repeatable) runs the subjects under config overrides
instead (e.g. `--set dense.coarse_levels=1`) and writes `bald_<tag>.json`: how a
choice was measured against the default.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_pipeline import (  # noqa: E402
    SUBJECT,
    VIDEO,
    override,
    prepare,
    snakemake,
    stage_figures,
)
from common import parser, write  # noqa: E402

from headfit.synth.synth import SynthConfig, region_contrast  # noqa: E402

SEEDS = (201, 202, 203)
TARGET_TOP = 0.90
TARGET_SCALP_MM = 2.0


def run_subject(cache: Path, seed: int, sets: list[str] | None = None, reuse: bool = False) -> dict:
    work = (cache / f"bald_seed{seed}").resolve()
    prepare(work, seed, 250, spec=";scalp=bald_skin")
    override(work, sets or [])
    video = f"results/synth/{SUBJECT}/{VIDEO}/video.mp4"
    if not (work / video).is_file():
        print(f"rendering the bald-skin video of seed {seed} once into {work} ...")
        snakemake(work, video)
    if reuse:  # the earlier run's results, with only what changed since rerun
        seconds = snakemake(work, "--rerun-triggers", "mtime", "params", "input")
    else:
        shutil.rmtree(work / "results" / SUBJECT, ignore_errors=True)  # a cold run
        seconds = snakemake(work, "--forcerun", "frames")
    out = work / "results" / SUBJECT / VIDEO
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    g = json.loads((out / "mesh" / "summary.json").read_text())["truth"]
    qc = json.loads((out / "qc.json").read_text())
    scalp = {
        name: m["truth"]["scalp_surface_mm"]
        for name, m in metrics["meshes"].items()
        if "scalp_surface_mm" in m.get("truth", {})
    }
    record = {
        "seed": seed,
        "reused": reuse,
        "contrast_2mm": region_contrast(SynthConfig(seed=seed, scalp="bald_skin")),
        "seconds": round(seconds, 1),
        "stage_seconds": {k: v["seconds"] for k, v in stage_figures(work).items()},
        "g_mean_error_mm": g["mean_error_mm"],
        "g_completeness_5mm": g["completeness_5mm"],
        "g_completeness_top_5mm": g.get("completeness_top_5mm"),
        "scalp_surface_mm": scalp,
        "head_vertex_error_final_mm": metrics["meshes"]["S_final"]["truth"]["head_vertex_error_mm"],
        "chamfer_final_mm": metrics["meshes"]["S_final"].get("chamfer_G_mm"),
        "verdict": qc.get("verdict"),
        "qc_reasons": qc.get("reasons", []),
    }
    final = scalp.get("S_final")
    record["final_best"] = final is not None and all(
        final < v for k, v in scalp.items() if k != "S_final"
    )
    record["meets_target"] = (
        (record["g_completeness_top_5mm"] or 0) >= TARGET_TOP
        and final is not None
        and final <= TARGET_SCALP_MM
        and record["final_best"]
    )
    print(
        f"  seed {seed}: G top {record['g_completeness_top_5mm']}, all "
        f"{record['g_completeness_5mm']}, scalp {scalp} ({seconds:.0f} s)"
    )
    return record


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--set", action="append", default=[], help="section.key=value override")
    p.add_argument("--tag", default="", help="names bald_<tag>.json (with --set)")
    p.add_argument(
        "--reuse",
        action="store_true",
        help="keep each subject's earlier run and rerun only the rules whose inputs or"
        " options changed (seconds are then that rerun's)",
    )
    args = p.parse_args()
    if args.set and not args.tag:
        raise SystemExit("--set needs a --tag for its record")
    subjects = [run_subject(args.cache, s, args.set, args.reuse) for s in args.seeds]

    def mean(key: str) -> float:
        return round(sum(r[key] for r in subjects) / len(subjects), 4)

    record = {
        "video": "synthetic bald-skin subjects, 250 frames at 1920x1080",
        "overrides": args.set,
        "subjects": subjects,
        "g_completeness_top_5mm_min": min(r["g_completeness_top_5mm"] or 0 for r in subjects),
        "g_completeness_5mm_mean": mean("g_completeness_5mm"),
        "g_mean_error_mm_mean": mean("g_mean_error_mm"),
        "scalp_surface_final_mm_max": max(r["scalp_surface_mm"]["S_final"] for r in subjects),
        "target_g_completeness_top_5mm": TARGET_TOP,
        "target_scalp_surface_final_mm": TARGET_SCALP_MM,
        "meets_target": all(r["meets_target"] for r in subjects),
        "table": {
            "columns": [
                "seed",
                "contrast face / scalp",
                "G completeness / top, 5 mm",
                "G error mm",
                "scalp error S_final / S_front / S_mean mm",
                "verdict",
            ],
            "rows": [
                [
                    r["seed"],
                    f"{r['contrast_2mm']['face']} / {r['contrast_2mm']['scalp']}",
                    f"{r['g_completeness_5mm']} / {r['g_completeness_top_5mm']}",
                    r["g_mean_error_mm"],
                    " / ".join(
                        f"{r['scalp_surface_mm'].get(k, float('nan')):.2f}"
                        for k in ("S_final", "S_front", "S_mean")
                    ),
                    r["verdict"],
                ]
                for r in subjects
            ],
        },
    }
    write(args.out, f"bald_{args.tag}" if args.tag else "bald", record)


if __name__ == "__main__":
    main()
