"""The whole workflow on one synthetic video (250 frames at 1080p, the benchmark
config), as `snakemake --cores 2` runs it: per-stage wall time and peak memory from
the rules' `benchmark:` files, the total against its target (3 minutes, 2 GB),
the same at 500 frames (its cost at most 2.1 times the 250-frame run's),
and the accuracy figures a faster pipeline must hold (S_final's scalp error to the
true surface, G's error and completeness, the cameras' error against the truth).

The synthetic video itself is rendered once and cached (it is the input, not part
of processing a capture); every rule from `frames` on is run again each time.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).parent))
from common import BIN, parser, write  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 180.0
TARGET_PEAK_MB = 2048.0
TARGET_RATIO_500 = 2.1  # 500 frames against 250: cost linear in the video's length
SUBJECT, VIDEO = "pipe01", "session1"


def prepare(work: Path, seed: int, n_frames: int, spec: str = "") -> None:
    """A one-video cohort in `work`: the seed's synthetic video (`spec`: more of the
    sample's synth spec, e.g. ";scalp=bald_skin") under the benchmark config."""
    (work / "config").mkdir(parents=True, exist_ok=True)
    synth = f"results/synth/{SUBJECT}/{VIDEO}"
    rows = [
        "subject\tvideo\tpath\tground_truth\tannotations\tlidar\tsynth",
        f"{SUBJECT}\t{VIDEO}\t{synth}/video.mp4\t{synth}/truth\t{synth}/truth/annotations.json"
        f"\t{synth}/truth/lidar.db3\tseed={seed};session=1{spec}",
    ]
    (work / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    cfg = yaml.safe_load((ROOT / "config" / "bench" / "config.yaml").read_text())
    cfg.update(samples="config/samples.tsv", results="results")
    cfg["frames"]["n_frames"] = cfg["synth"]["n_frames"] = n_frames
    (work / "config" / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))


def override(work: Path, sets: list[str]) -> None:
    """Apply `section.key=value` overrides (values read as YAML) to work's config."""
    path = work / "config" / "config.yaml"
    cfg = yaml.safe_load(path.read_text())
    for item in sets:
        key, sep, value = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot:
            raise SystemExit(f"--set {item!r}: expected section.key=value")
        cfg.setdefault(section, {})[name] = yaml.safe_load(value)
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))


def snakemake(work: Path, *args: str) -> float:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    cmd = [str(BIN / "snakemake"), "-s", str(ROOT / "Snakefile"), "-d", str(work)]
    t0 = time.perf_counter()
    log = work / "snakemake.log"
    with log.open("w") as fh:
        proc = subprocess.run([*cmd, "--cores", "2", *args], stdout=fh, stderr=fh, env=env)
    if proc.returncode != 0:
        sys.stderr.write(log.read_text()[-4000:])
        raise SystemExit(f"the workflow failed (see {log})")
    return time.perf_counter() - t0


def stage_figures(work: Path) -> dict[str, dict[str, float]]:
    """Each rule's wall seconds and peak resident memory from its benchmark file."""
    out = {}
    bench = sorted((work / "results" / SUBJECT / VIDEO / "benchmarks").glob("*.tsv"))
    for path in bench:
        with path.open() as fh:
            row = next(csv.DictReader(fh, delimiter="\t"))
        out[path.stem] = {"seconds": float(row["s"]), "peak_mb": float(row["max_rss"])}
    return out


def run(args, n_frames: int) -> dict:
    """One cold run of the workflow on the seed's video at `n_frames`: its record."""
    name = f"pipeline_seed{args.seed}" + ("" if n_frames == 250 else f"_f{n_frames}")
    work = (args.cache / name).resolve()
    prepare(work, args.seed, n_frames)
    override(work, args.set)
    video = f"results/synth/{SUBJECT}/{VIDEO}/video.mp4"
    if not (work / video).is_file():
        print(f"rendering the synthetic video once into {work} ...")
        snakemake(work, video)
    # a cold run: the last run's checkpoints (SfM database, depth maps, the landmarks
    # cache) would otherwise let this one skip work
    shutil.rmtree(work / "results" / SUBJECT, ignore_errors=True)
    seconds = snakemake(work, "--forcerun", "frames")
    stages = stage_figures(work)
    out = work / "results" / SUBJECT / VIDEO
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    final = metrics["meshes"]["S_final"]
    sfm = json.loads((out / "sfm" / "summary.json").read_text())
    g = json.loads((out / "mesh" / "summary.json").read_text())["truth"]
    peak = max(s["peak_mb"] for s in stages.values())
    record = {
        "video": f"synthetic, {n_frames} frames at 1920x1080",
        "seconds": round(seconds, 1),
        "target_seconds": TARGET_S,
        "target_peak_mb": TARGET_PEAK_MB,
        "meets_target": seconds <= TARGET_S and peak <= TARGET_PEAK_MB,
        "stage_seconds_sum": round(sum(s["seconds"] for s in stages.values()), 1),
        "peak_mb": peak,
        "stages": stages,
        "chamfer_final_mm": final.get("chamfer_G_mm"),
        "scalp_surface_final_mm": final.get("truth", {}).get("scalp_surface_mm"),
        "registered_fraction": sfm["registered_fraction"],
        "camera_centre_error_median_rel": sfm["truth"]["centre_error_median_rel"],
        "camera_rotation_error_median_deg": sfm["truth"]["rotation_error_median_deg"],
        "g_mean_error_mm": g["mean_error_mm"],
        "g_completeness_5mm": g["completeness_5mm"],
        "g_completeness_top_5mm": g.get("completeness_top_5mm"),
        # each head registered to the synthetic LiDAR recording's G_lidar
        "lidar": {k: m["lidar"] for k, m in metrics["meshes"].items() if "lidar" in m},
    }
    for stage, s in sorted(stages.items(), key=lambda kv: -kv[1]["seconds"]):
        print(f"  {stage:12s} {s['seconds']:8.1f} s {s['peak_mb']:8.0f} MB")
    print(f"  {'total':12s} {seconds:8.1f} s at {n_frames} frames (target {TARGET_S:.0f} s)")
    return record


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--lengths",
        type=int,
        nargs="+",
        default=[250, 500],
        help="frame counts to run (250: pipeline.json; 500: pipeline_500.json, whose "
        "ratio is taken against the 250-frame record in --out)",
    )
    p.add_argument("--set", action="append", default=[], help="section.key=value override")
    p.add_argument("--tag", default="", help="names pipeline_<tag>.json (with --set)")
    args = p.parse_args()
    if args.set and not args.tag:
        raise SystemExit("--set needs a --tag for its record")
    for n in args.lengths:
        record = run(args, n)
        if args.set:
            record["overrides"] = args.set
        if n == 250:
            write(args.out, f"pipeline_{args.tag}" if args.tag else "pipeline", record)
            continue
        # the 500-frame run is judged on its cost against the 250-frame one
        ref_path = args.out / "pipeline.json"
        ref = json.loads(ref_path.read_text()) if ref_path.is_file() else None
        record["target_seconds"] = None
        if ref:
            ratio = record["seconds"] / ref["seconds"]
            record["reference_250"] = {
                "commit": ref.get("commit"),
                "seconds": ref["seconds"],
                "reference_seconds": ref.get("machine", {}).get("reference_seconds"),
            }
            record["ratio_to_250"] = round(ratio, 3)
            record["target_ratio_to_250"] = TARGET_RATIO_500
            record["meets_target"] = ratio <= TARGET_RATIO_500
        else:
            record["meets_target"] = None
        write(args.out, f"pipeline_{n}", record)


if __name__ == "__main__":
    main()
