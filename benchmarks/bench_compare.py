"""Today's code against a baseline revision, on the same inputs (default: seeds 1-3
of the fit benchmark, against commit 8f5be11, where [bald] was filed).

A record of another day is not a baseline: the synthetic inputs are rendered again
when the cache is rebuilt, and a new rendering of the same seed moves the figures
by more than a code change does (seed 1's cameras: 0.086% of the orbit radius in
the record of 2026-12-16, 0.102% today, from the same SfM code). So this script
runs the baseline's own `bench_fit.py` (from `git archive`, in the cache) over the
video the current cache holds, measures both G's with today's truth metric, and
writes every figure side by side with how much worse today's is, in percent.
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
BASELINE = "8f5be11"  # [bald]'s filing: "no figure worse by more than 5%" of it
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
    # S_final's own height, breadth and length against the true head's, and the two
    # ends of the height (a ratio or a length can get better while both of its ends
    # get worse, and the other way: their errors cancel or stop cancelling)
    "height_error_mm": False,
    "breadth_error_mm": False,
    "length_error_mm": False,
    "vertex_error_mm": False,
    "menton_error_mm": False,
}


def worse_pct(old: float, new: float, higher_is_better: bool) -> float | None:
    """How much worse `new` is than `old`, in percent of `old` (negative: better)."""
    if old == 0:
        return None if new == old else (float("inf") if (new < old) == higher_is_better else 0.0)
    change = (new - old) / abs(old) * 100.0
    return round(-change if higher_is_better else change, 2)


def compare(old: dict[str, float], new: dict[str, float]) -> dict[str, Any]:
    """Per figure: the baseline, today's value and today's `worse_pct`; the worst."""
    rows = {}
    for name, higher in FIGURES.items():
        if name in old and name in new:
            rows[name] = {
                "baseline": old[name],
                "today": new[name],
                "worse_pct": worse_pct(old[name], new[name], higher),
            }
    known = [r["worse_pct"] for r in rows.values() if r["worse_pct"] is not None]
    return {"figures": rows, "worst_pct": max(known) if known else None}


def figures(work: Path, video: Path, fit: dict[str, Any]) -> dict[str, float]:
    """The compared figures of one run: G, the cameras and S_final's dimensions by
    today's truth metrics, the fit's from its benchmark record."""
    import numpy as np

    from headfit.core.atomic import read_json
    from headfit.core.cameras import load_model
    from headfit.core.meshio import read_mesh
    from headfit.fit.stages import sim_from_record
    from headfit.models.measures import head_measures
    from headfit.models.model import load_model as load_head_model
    from headfit.recon.truth import (
        camera_errors,
        read_truth,
        reconstruction_poses,
        surface_errors,
        truth_similarity,
    )

    rec, meta = load_model(work / "sfm"), read_json(work / "frames.json")
    sim = truth_similarity(reconstruction_poses(rec), meta, video)
    g = surface_errors(*read_mesh(work / "mesh" / "G.ply"), sim, video)
    ratios = fit["ratio_error_pct"]["S_final"]
    truth = read_truth(video)
    model = load_head_model(truth.get("config", {}).get("model", "open"))
    s2 = read_json(work / "fit" / "stage2.json")
    # S_final in the truth frame (mm): model -> SfM (its T) -> truth (the cameras')
    final = sim.apply(sim_from_record(s2["T"]).apply(model.shape(np.asarray(s2["alpha_final"]))))
    measured = head_measures(model, final)
    dims = {
        f"{k}_error_mm": round(abs(measured[f"{k}_mm"] - truth["measures"][f"{k}_mm"]), 2)
        for k in ("height", "breadth", "length")
    }
    tm = truth["measures"]
    dims["vertex_error_mm"] = round(abs(measured["vertex"][1] - tm["vertex"][1]), 2)  # height
    dims["menton_error_mm"] = round(
        float(np.linalg.norm(np.subtract(measured["menton"], tm["menton"]))), 2
    )
    return {
        **dims,
        "g_mean_error_mm": g["mean_error_mm"],
        "g_completeness_5mm": g["completeness_5mm"],
        "g_completeness_top_5mm": g["completeness_top_5mm"],
        "scalp_surface_mm_final": fit["scalp_surface_mm"]["S_final"],
        "ratio_error_pct_height_width": round(ratios["portrait_height_width"], 4),
        "ratio_error_pct_height_length": round(ratios["lateral_height_length"], 4),
        "landmarks_withheld_rms_px": fit["landmarks_withheld_rms_px"],
        "camera_centre_error_median_rel": camera_errors(rec, meta, video)[
            "centre_error_median_rel"
        ],
    }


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


def run_baseline(rev: str, seed: int, cache: Path, video: Path) -> tuple[Path, dict]:
    """The baseline's bench_fit over today's input of `seed`: (its work folder, its
    subject record). Its reconstruction is kept beside its tree and reused."""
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
    record = json.loads((out / "fit.json").read_text())
    return its_cache / f"{video.name}_run", record["subjects"][str(seed)]


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--rev", default=BASELINE, help="the baseline revision (git)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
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
    subjects, rows = {}, []
    for seed in args.seeds:
        work, video = reconstruct(args.cache, seed)
        today = figures(work, video, fit_subject(work, video, []))
        old_work, old_fit = run_baseline(rev, seed, args.cache, video)
        base = figures(old_work, video, old_fit)
        subjects[seed] = compare(base, today)
        for name, r in subjects[seed]["figures"].items():
            rows.append([seed, name, r["baseline"], r["today"], r["worse_pct"]])
        print(f"seed {seed}: {json.dumps(subjects[seed])}", flush=True)
    worst = [s["worst_pct"] for s in subjects.values() if s["worst_pct"] is not None]
    record = {
        "baseline": rev,
        "seeds": args.seeds,
        "subjects": subjects,
        "worst_pct": max(worst) if worst else None,
        "table": {
            "columns": ["seed", "figure", f"baseline {rev}", "today", "today worse by (%)"],
            "rows": rows,
        },
    }
    record["meets_target"] = bool(worst) and max(worst) <= 5.0
    write(args.out, "compare", record)


if __name__ == "__main__":
    main()
