"""Real photographs: both Livia passes (`../shared/data/livia`, two passes of
photos around a marble head, portrait and landscape mixed, other busts in the
background) through the whole workflow with the real-capture defaults and
`frames.max_side: 1920`, as one two-row sample sheet.

Figures per pass: photos registered; stage 1's landmark RMS on its fit frames (% of
the inter-ocular distance); Table 2 without the jawline on the withheld frames (% of
the IOD); S_final's silhouette IoU against the photographer's masks (both cut below
S_final's chin); Table 3 (scalp Chamfer to G, vertex to vertex, head width 160 mm)
for S_mean, S_front and S_final; the hair layer S_outer's silhouette IoU and scalp
Chamfer to G; and the reproducibility of S_final and of S_outer between the two
passes (whole head, face, scalp, % of head width). S_final is the skin head, and
this head's sculpted hair lies outside it, so the targets on the outer surface are
S_outer's: >= 90% registered, <= 6% and <= 8% IOD, S_outer's IoU >= 0.90, its
Chamfer to G <= 4.8 mm, S_final's Table 3 best of the three, S_outer's
reproducibility <= 1.3%.

The workflow runs from nothing into `<cache>/livia` (its results are reused with
`--reuse`); the per-rule wall seconds come from Snakemake's benchmark files.

`--format heic` runs the same passes converted to HEIC first (HEVC at `--quality`,
90 by default as a phone writes them, -1 lossless; the photo's own EXIF,
orientation included; the photographer's masks as they are) and writes
`real_heic.json` (`real_heic_lossless.json` for -1): a photo set's format must not
change its figures. `--format jpeg` re-encodes the JPEGs at `--quality` instead
(`real_jpeg_q{Q}.json`): the pipeline's own answer to a re-encoding's pixel noise,
the control for the lossy HEIC.
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import BIN, commit, parser, run_timed, write  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LIVIA = ROOT.parent / "shared" / "data" / "livia"
PASSES = ("pass1", "pass2")


def convert(src: Path, dst: Path, codec: str, quality: int) -> Path:
    """Every photo of `src` as HEIC or JPEG in `dst` (same stem), its EXIF kept;
    HEIC quality -1 is lossless (4:4:4, RGB kept as it is)."""
    import pillow_heif
    from PIL import Image

    pillow_heif.register_heif_opener()
    dst.mkdir(parents=True, exist_ok=True)
    for photo in sorted(src.iterdir()):
        out = dst / (f"{photo.stem}.HEIC" if codec == "heic" else f"{photo.stem}.JPG")
        if out.is_file() or photo.suffix.lower() not in (".jpg", ".jpeg"):
            continue
        with Image.open(photo) as im:
            im.load()
            exif = im.info.get("exif", b"")
            tmp = out.with_name(f".{out.name}.tmp")
            if codec == "jpeg":
                im.save(tmp, format="JPEG", quality=quality, exif=exif)
            elif quality < 0:
                im.save(
                    tmp, format="HEIF", quality=-1, chroma=444, matrix_coefficients=0, exif=exif
                )
            else:
                im.save(tmp, format="HEIF", quality=quality, exif=exif)
            tmp.replace(out)
    return dst


def workflow(work: Path, reuse: bool, photos: Path = LIVIA) -> dict:
    """Run the workflow on both passes in `work`; its wall seconds and peak memory."""
    if not reuse:
        shutil.rmtree(work, ignore_errors=True)
    (work / "config").mkdir(parents=True, exist_ok=True)
    rows = ["subject\tvideo\tpath\tmasks"]
    rows += [f"livia\t{p}\t{photos / p}\t{LIVIA / 'masks'}" for p in PASSES]
    (work / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    (work / "config" / "config.yaml").write_text(
        "samples: config/samples.tsv\nresults: results\nframes:\n  max_side: 1920\n"
    )
    cmd = [
        str(BIN / "snakemake"),
        "-s",
        str(ROOT / "Snakefile"),
        "-d",
        str(work),
        "--cores",
        "2",
        "--keep-going",
        "--rerun-incomplete",
    ]
    return run_timed(cmd)


def rule_seconds(video_dir: Path) -> dict[str, float]:
    out = {}
    for tsv in sorted((video_dir / "benchmarks").glob("*.tsv")):
        with tsv.open() as fh:
            row = next(csv.DictReader(fh, delimiter="\t"))
        out[tsv.stem] = round(float(row["s"]), 1)
    return out


def pass_figures(video_dir: Path) -> dict:
    sfm = json.loads((video_dir / "sfm" / "summary.json").read_text())
    s1 = json.loads((video_dir / "fit" / "stage1.json").read_text())
    m = json.loads((video_dir / "eval" / "metrics.json").read_text())
    meshes = m["meshes"]
    t3 = {k: round(v["chamfer_G_mm"], 3) for k, v in meshes.items()}
    return {
        "photos": sfm["n_frames"],
        "registered": sfm["registered"],
        "registered_fraction": sfm["registered_fraction"],
        "stage1_fit_frames": len(s1["frames"]),
        "stage1_landmarks_rms_iod": s1["landmarks_rms_iod"],
        "stage1_dropped": [d["file"] for d in s1["dropped_frames"]],
        "faces_rejected": {r["file"]: r["reason"] for r in s1["rejected_frames"]},
        "n_withheld": m["n_withheld"],
        "table2_withheld_no_jawline_iod": {
            k: v["landmarks_withheld_rms_px"]["no_jawline_iod"] for k, v in meshes.items()
        },
        "mask_iou": {k: round(v["mask_iou"], 4) for k, v in meshes.items()},
        "mask_iou_outer": round(m["hair_layer"]["mask_iou"], 4),
        "outer_chamfer_G_mm": round(m["hair_layer"]["chamfer_G_mm"], 3),
        "g_mask_iou": round(m["masks"]["G_iou"], 4),
        "table3_chamfer_G_mm": t3,
        "final_best_table3": t3["S_final"] < min(t3["S_mean"], t3["S_front"]),
        "rule_seconds": rule_seconds(video_dir),
        **qc_figures(video_dir / "qc.json"),
    }


def qc_figures(path: Path) -> dict:
    """The video's QC verdict and its reasons, when the run got that far."""
    if not path.is_file():
        return {"qc_verdict": None}
    qc = json.loads(path.read_text())
    return {
        "qc_verdict": qc["verdict"],
        "qc_reasons": qc.get("reasons", []),
        "qc_figures": qc.get("figures", {}),
    }


def reproducibility(results: Path, mesh: str = "S_final") -> dict[str, float]:
    """A fitted mesh of pass 1 against pass 2 (% of head width: head, face, scalp),
    computed here: the cohort's tables leave out videos whose QC verdict is not `ok`."""
    from headfit.core.meshio import read_mesh
    from headfit.evaluate.tables import reproducibility as repro
    from headfit.models.model import load_model

    plys = {p: results / "livia" / p / "fit" / f"{mesh}.ply" for p in PASSES}
    if not all(ply.is_file() for ply in plys.values()):
        return {}
    return repro(load_model("open"), {p: read_mesh(ply)[0] for p, ply in plys.items()})


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--reuse", action="store_true", help="keep an earlier run's results")
    p.add_argument(
        "--from-run",
        type=Path,
        help="take the figures from a finished run in this project folder (the README's"
        " own-cohort example) instead of running the workflow; seconds are then the sum"
        " of the rules' own",
    )
    p.add_argument(
        "--format",
        choices=("as-shot", "heic", "jpeg"),
        default="as-shot",
        help="heic / jpeg: the passes converted first, at --quality (record real_heic.json)",
    )
    p.add_argument("--quality", type=int, default=90, help="of the conversion (heic: -1 lossless)")
    args = p.parse_args()
    if not LIVIA.is_dir():
        print(f"real: skipped, {LIVIA} is not here (the benchmark needs ../shared/data/livia)")
        return
    if args.from_run:
        results = args.from_run / "results"
        # the figures are the code's that made the run: name that checkout's commit
        timing = {"from_run": str(args.from_run.resolve()), "commit": commit(args.from_run)}
    elif args.format != "as-shot":
        q = "lossless" if args.quality < 0 else f"q{args.quality}"
        tag = f"livia_{args.format}_{q}"
        photos = (args.cache / f"{tag}_photos").resolve()  # the sheet is read from work/
        for name in PASSES:
            convert(LIVIA / name, photos / name, args.format, args.quality)
        work = args.cache / tag
        timing = workflow(work, args.reuse, photos)
        results = work / "results"
    else:
        work = args.cache / "livia"
        timing = workflow(work, args.reuse)
        results = work / "results"
    passes = {}
    for name in PASSES:
        if not (results / "livia" / name / "eval" / "metrics.json").is_file():
            passes[name] = {"failed": (results / "tables" / "failures.csv").read_text()}
            continue
        passes[name] = pass_figures(results / "livia" / name)
    repro = reproducibility(results)
    repro_outer = reproducibility(results, "S_outer")
    ok = [v for v in passes.values() if "failed" not in v]
    if args.from_run:
        timing["stage_seconds_sum"] = round(
            sum(sum(v["rule_seconds"].values()) for v in passes.values() if "failed" not in v), 1
        )
    rec = {
        **timing,
        "passes": passes,
        "reproducibility_head_pct": round(repro["head"], 3) if repro else None,
        "reproducibility_pct": {
            k: round(v, 3) for k, v in repro.items() if isinstance(v, (int, float))
        },
        "registered_fraction": min((v["registered_fraction"] for v in ok), default=0.0),
        "stage1_landmarks_rms_iod": max((v["stage1_landmarks_rms_iod"] for v in ok), default=None),
        "table2_withheld_no_jawline_iod": max(
            (v["table2_withheld_no_jawline_iod"]["S_final"] for v in ok), default=None
        ),
        "reproducibility_outer_pct": {
            k: round(v, 3) for k, v in repro_outer.items() if isinstance(v, (int, float))
        },
        "mask_iou_final": min((v["mask_iou"]["S_final"] for v in ok), default=None),
        "mask_iou_outer": min((v["mask_iou_outer"] for v in ok), default=None),
        "outer_chamfer_G_mm": max((v["outer_chamfer_G_mm"] for v in ok), default=None),
        "chamfer_final_mm": max((v["table3_chamfer_G_mm"]["S_final"] for v in ok), default=None),
    }
    rec["meets_target"] = bool(
        len(ok) == 2
        and rec["registered_fraction"] >= 0.9
        and rec["stage1_landmarks_rms_iod"] <= 0.06
        and rec["table2_withheld_no_jawline_iod"] <= 0.08
        and rec["mask_iou_outer"] >= 0.90
        and rec["outer_chamfer_G_mm"] <= 4.8
        and all(v["final_best_table3"] for v in ok)
        and rec["reproducibility_outer_pct"].get("head") is not None
        and rec["reproducibility_outer_pct"]["head"] <= 1.3
    )
    rec["format"] = args.format
    stage = "real"
    if args.format == "heic":
        stage = "real_heic_lossless" if args.quality < 0 else "real_heic"
        rec["quality"] = args.quality
    elif args.format == "jpeg":
        stage = f"real_jpeg_q{args.quality}"
        rec["quality"] = args.quality
    write(args.out, stage, rec)


if __name__ == "__main__":
    main()
