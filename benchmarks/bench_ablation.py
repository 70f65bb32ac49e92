"""The fit's design choices, one switch at a time, on the five synthetic subjects
of bench_fit.py (its cached reconstructions): each departure from the paper that
docs/method.md describes, set back to the paper's choice (or to the alternative the
config offers), against the default. No target: a comparison that says why each
default is what it is.

Per variant and subject: S_final's scalp error to the true surface (mm), its
portrait height/width and lateral height/length ratio errors (%), and whether
S_final beats both S_mean and S_front. Each variant's fit goes into its own
`fit_<name>/` beside the cached reconstruction; the default fit (`fit/`) is not
touched.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, reconstruct  # noqa: E402
from common import parser, write  # noqa: E402

# (name, the fit options that make it, what it is)
VARIANTS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("default", (), "the config's defaults"),
    ("scalp_points_3", ("--scalp-points=3",), "the paper's 3 scalp points (left, top, right)"),
    (
        "scalp_match_extreme",
        ("--scalp-match=extreme",),
        "the silhouette's own extreme per direction (the paper)",
    ),
    ("scalp_weight_1", ("--scalp-weight=1",), "scalp term weighted 1 (default 6)"),
    (
        "scalp_outlier_3",
        ("--scalp-outlier-factor=3",),
        "scalp features beyond 3 times their median dropped (default 10)",
    ),
    ("stage2_iterations_9", ("--stage2-iterations=9",), "stage 2 with stage 1's 9 iterations"),
    ("jawline_contour", ("--jawline=contour",), "jawline matched to the occluding contour"),
    ("jawline_none", ("--jawline=none",), "no jawline points"),
    ("lam_30", ("--lam=30",), "shape regulariser lambda 30 (default 100)"),
    ("rigid_t_opt", ("--pose-scale=false",), "T_opt without scale (rigid)"),
    ("stage2_from_mean", ("--stage2-start=mean",), "stage 2 started from the mean shape"),
    (
        "surface_none",
        ("--stage2-surface-weight=0",),
        "no surface term: G read through its silhouettes only (the paper)",
    ),
    (
        "surface_head",
        ("--surface-region=head",),
        "the surface term moves the face too (default: the cranium only)",
    ),
    (
        "surface_no_ear_margin",
        ("--surface-ear-margin-mm=0",),
        "the surface term up to the ears (default: 15 mm from them left out)",
    ),
    (
        "consensus_12pct_only",
        ("--frame-rms-iod-steps=0.12",),
        "stage 1's frame consensus at 12% of the IOD only (default: 6%, then 8%, then 12%)",
    ),
)


def summarise(per_seed: dict[int, dict]) -> dict:
    scalp = [s["scalp_surface_mm"]["S_final"] for s in per_seed.values()]
    better = [
        s["scalp_surface_mm"]["S_final"]
        < min(s["scalp_surface_mm"]["S_mean"], s["scalp_surface_mm"]["S_front"])
        for s in per_seed.values()
    ]
    ratio = [s["ratio_error_pct"]["S_final"] for s in per_seed.values()]
    return {
        "scalp_surface_mm": round(float(np.mean(scalp)), 3),
        "height_width_error_pct": round(
            float(np.mean([r["portrait_height_width"] for r in ratio])), 3
        ),
        "height_length_error_pct": round(
            float(np.mean([r["lateral_height_length"] for r in ratio])), 3
        ),
        "final_better_fraction": float(np.mean(better)),
        "scalp_surface_mm_by_seed": [round(float(v), 3) for v in scalp],
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--variants", nargs="+", help="names from VARIANTS (default: all)")
    p.add_argument("--jobs", type=int, default=2, help="fits run side by side (1 thread each)")
    args = p.parse_args()
    chosen = [v for v in VARIANTS if not args.variants or v[0] in args.variants]
    unknown = set(args.variants or ()) - {v[0] for v in VARIANTS}
    if unknown:
        raise SystemExit(f"unknown variants: {', '.join(sorted(unknown))}")
    # the reconstructions first, one at a time (each uses both cores)
    inputs = {seed: reconstruct(args.cache, seed) for seed in args.seeds}

    def one(job: tuple[str, tuple[str, ...], int]) -> tuple[str, int, dict]:
        name, options, seed = job
        work, video = inputs[seed]
        return name, seed, fit_subject(work, video, list(options), f"fit_{name}")

    jobs = [(name, opts, seed) for name, opts, _ in chosen for seed in args.seeds]
    results: dict[str, dict[int, dict]] = {name: {} for name, _, _ in chosen}
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for name, seed, res in pool.map(one, jobs):
            results[name][seed] = res
            print(f"{name} seed {seed}: S_final {res['scalp_surface_mm']['S_final']} mm")
    variants = {
        name: {"what": what, "fit_options": list(opts), **summarise(results[name])}
        for name, opts, what in chosen
    }
    columns = [
        "variant",
        "fit options",
        "S_final scalp (mm)",
        "height/width error (%)",
        "height/length error (%)",
        "S_final best of three",
    ]
    rows = [
        [
            name,
            " ".join(v["fit_options"]) or "(defaults)",
            v["scalp_surface_mm"],
            v["height_width_error_pct"],
            v["height_length_error_pct"],
            v["final_better_fraction"],
        ]
        for name, v in variants.items()
    ]
    rec = {
        "n_subjects": len(args.seeds),
        "seeds": args.seeds,
        "table": {"columns": columns, "rows": rows},
        "variants": variants,
        "meets_target": None,
    }
    write(args.out, "ablation", rec)


if __name__ == "__main__":
    main()
