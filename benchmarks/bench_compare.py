"""Today's code against a baseline revision, on the same inputs (default: the five
subjects of the fit benchmark, against commit 8f5be11, before the bald-scalp work).

A record of another day is not a baseline: the synthetic inputs are rendered again
when the cache is rebuilt, and a new rendering of the same seed moves the figures
by more than a code change does (seed 1's cameras: 0.086% of the orbit radius in
the record of 2026-12-16, 0.102% today, from the same SfM code). Nor is a figure
that each revision's own evaluation computed: the ratios' definition changed since
(seed 2's height/width error of the baseline's fit is 1.10% by its own evaluation,
0.06% by today's). So this script runs the baseline's own `bench_fit.py` (from
`git archive`, in the cache) over the video the current cache holds, evaluates both
fits and both G's with today's code, and writes every figure side by side with how
much worse today's is, in percent: per subject, and as the benchmark's figures,
the means over the subjects (which `meets_target` judges).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, reconstruct  # noqa: E402
from common import parser, write  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "8f5be11"  # before the bald-scalp work: "no figure worse by more than 5%" of it
# figure -> True where higher is better
FIGURES = {
    "g_mean_error_mm": False,
    "g_completeness_5mm": True,
    "g_completeness_top_5mm": True,
    "scalp_surface_mm_final": False,
    "ratio_error_pct_height_width": False,
    "ratio_error_pct_height_length": False,
    "landmarks_withheld_rms_px": False,
    "camera_centre_error_median_rel": False,
    # Reported, not judged: S_final's own height, breadth and length against the true
    # head's, and the two ends of the height. They say why a ratio moved (its parts'
    # errors cancel or stop cancelling); only the figures in JUDGED are held to it.
    "height_error_mm": False,
    "breadth_error_mm": False,
    "length_error_mm": False,
    "vertex_error_mm": False,
    "menton_error_mm": False,
}


JUDGED = (
    "g_mean_error_mm",
    "g_completeness_5mm",
    "g_completeness_top_5mm",
    "scalp_surface_mm_final",
    "ratio_error_pct_height_width",
    "ratio_error_pct_height_length",
    "landmarks_withheld_rms_px",
    "camera_centre_error_median_rel",
)


def worse_pct(old: float, new: float, higher_is_better: bool) -> float | None:
    """How much worse `new` is than `old`, in percent of `old` (negative: better)."""
    if old == 0:
        return None if new == old else (float("inf") if (new < old) == higher_is_better else 0.0)
    change = (new - old) / abs(old) * 100.0
    return round(-change if higher_is_better else change, 2)


def compare(old: dict[str, float], new: dict[str, float]) -> dict[str, Any]:
    """Per figure: the baseline, today's value and today's `worse_pct`; the worst of
    the judged figures (`JUDGED`)."""
    rows = {}
    for name, higher in FIGURES.items():
        if name in old and name in new:
            rows[name] = {
                "baseline": old[name],
                "today": new[name],
                "worse_pct": worse_pct(old[name], new[name], higher),
            }
    known = [
        r["worse_pct"] for n, r in rows.items() if n in JUDGED and r["worse_pct"] is not None
    ]
    return {"figures": rows, "worst_pct": max(known) if known else None}


def figures(work: Path, video: Path, fit_name: str = "fit") -> dict[str, float]:
    """The compared figures of one run (`work/fit_name`), all by today's code: G and
    the cameras by the truth metrics, S_final by today's evaluation against the
    truth (scalp, ratios, withheld landmarks) and its dimensions."""
    import numpy as np

    from headfit.core.atomic import read_json
    from headfit.core.cameras import load_model
    from headfit.core.meshio import read_mesh
    from headfit.evaluate.evaluation import evaluate
    from headfit.fit.records import sim_from_record
    from headfit.models.measures import head_measures
    from headfit.models.model import load_model as load_head_model
    from headfit.recon.truth import (
        camera_errors,
        read_truth,
        reconstruction_poses,
        surface_errors,
        truth_similarity,
    )

    fit_dir = work / fit_name
    rec, meta = load_model(work / "sfm"), read_json(work / "frames.json")
    sim = truth_similarity(reconstruction_poses(rec), meta, video)
    g = surface_errors(*read_mesh(work / "mesh" / "G.ply"), sim, video)
    with tempfile.TemporaryDirectory() as tmp:
        final = evaluate(
            fit_dir,
            work / "mesh" / "G.ply",
            work / "sfm",
            work / "landmarks.json",
            work / "frames.json",
            Path(tmp) / "metrics.json",
            annotations=video / "truth" / "annotations.json",
            ground_truth=video,
        )["meshes"]["S_final"]["truth"]
    truth = read_truth(video)
    model = load_head_model(truth.get("config", {}).get("model", "open"))
    s2 = read_json(fit_dir / "stage2.json")
    # S_final in the truth frame (mm): model -> SfM (its T) -> truth (the cameras')
    head = sim.apply(sim_from_record(s2["T"]).apply(model.shape(np.asarray(s2["alpha_final"]))))
    measured = head_measures(model, head)
    dims = {
        f"{k}_error_mm": round(abs(measured[f"{k}_mm"] - truth["measures"][f"{k}_mm"]), 2)
        for k in ("height", "breadth", "length")
    }
    tm = truth["measures"]
    dims["vertex_error_mm"] = round(abs(measured["vertex"][1] - tm["vertex"][1]), 2)  # height
    dims["menton_error_mm"] = round(
        float(np.linalg.norm(np.subtract(measured["menton"], tm["menton"]))), 2
    )
    ratios = final["ratio_error_pct"]
    return {
        **dims,
        "g_mean_error_mm": g["mean_error_mm"],
        "g_completeness_5mm": g["completeness_5mm"],
        "g_completeness_top_5mm": g["completeness_top_5mm"],
        "scalp_surface_mm_final": round(final["scalp_surface_mm"], 4),
        "ratio_error_pct_height_width": round(ratios["portrait_height_width"], 4),
        "ratio_error_pct_height_length": round(ratios["lateral_height_length"], 4),
        "landmarks_withheld_rms_px": round(final["landmarks_withheld_rms_px"]["all"], 4),
        "camera_centre_error_median_rel": camera_errors(rec, meta, video)[
            "centre_error_median_rel"
        ],
    }


def means(per_subject: list[dict[str, float]]) -> dict[str, float]:
    """The mean of each figure that every subject has."""
    names = set.intersection(*(set(f) for f in per_subject)) if per_subject else set()
    return {n: round(sum(f[n] for f in per_subject) / len(per_subject), 4) for n in names}


def baseline_tree(rev: str, root: Path) -> Path:
    """The baseline's files (`git archive`), unpacked once under `root`."""
    tree = root / "tree"
    if not (tree / "benchmarks" / "bench_fit.py").exists():
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=root) as tmp:
            tar = Path(tmp) / "tree.tar"
            subprocess.run(
                ["git", "archive", "--format=tar", "-o", str(tar), rev], cwd=ROOT, check=True
            )
            with tarfile.open(tar) as t:
                t.extractall(Path(tmp) / "tree", filter="data")
            (Path(tmp) / "tree").rename(tree)
    return tree


def run_baseline(rev: str, seed: int, cache: Path, video: Path) -> Path:
    """The baseline's bench_fit over today's input of `seed`: its work folder (its fit
    in `fit/`). Its reconstruction is kept beside its tree and reused."""
    root = (cache / f"baseline_{rev}").resolve()
    tree = baseline_tree(rev, root)
    its_cache = root / "cache"
    its_cache.mkdir(exist_ok=True)
    link = its_cache / video.name
    if not link.exists():
        link.symlink_to(video.resolve(), target_is_directory=True)
    out = root / f"out_seed{seed}"
    # The baseline's package first on the path: its `headfit` command runs its code.
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, str(tree / "benchmarks" / "bench_fit.py"), "--seeds", str(seed)]
    cmd += ["--cache", str(its_cache), "--out", str(out)]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f"the baseline {rev}'s bench_fit failed on seed {seed}")
    return its_cache / f"{video.name}_run"


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--rev", default=BASELINE, help="the baseline revision (git)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    args = p.parse_args()
    found = subprocess.run(
        ["git", "rev-parse", "--short", "--verify", f"{args.rev}^{{commit}}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if found.returncode != 0:
        raise SystemExit(f"compare: {args.rev!r} is not a commit of {ROOT}")
    rev = found.stdout.strip()
    subjects, rows, base_all, today_all = {}, [], [], []
    for seed in args.seeds:
        work, video = reconstruct(args.cache, seed)
        fit_subject(work, video, [])
        today = figures(work, video)
        base = figures(run_baseline(rev, seed, args.cache, video), video)
        base_all.append(base)
        today_all.append(today)
        subjects[seed] = compare(base, today)
        for name, r in subjects[seed]["figures"].items():
            rows.append([seed, name, r["baseline"], r["today"], r["worse_pct"]])
        print(f"seed {seed}: {json.dumps(subjects[seed])}", flush=True)
    benchmark = compare(means(base_all), means(today_all))
    for name, r in benchmark["figures"].items():
        rows.append(["mean", name, r["baseline"], r["today"], r["worse_pct"]])
    worst = [s["worst_pct"] for s in subjects.values() if s["worst_pct"] is not None]
    record = {
        "baseline": rev,
        "seeds": args.seeds,
        "subjects": subjects,
        "means": benchmark,
        "worst_pct": benchmark["worst_pct"],
        "worst_subject_pct": max(worst) if worst else None,
        "table": {
            "columns": ["seed", "figure", f"baseline {rev}", "today", "today worse by (%)"],
            "rows": rows,
        },
    }
    # the benchmark's figures are the means over its subjects (bench_fit.py)
    w = benchmark["worst_pct"]
    record["meets_target"] = w is not None and w <= 5.0
    write(args.out, "compare", record)


if __name__ == "__main__":
    main()
